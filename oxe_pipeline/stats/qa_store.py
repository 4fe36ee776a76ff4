"""What lets a rerun of `oxe qa` skip an unchanged dataset: ``oxe_qa_records.json.gz`` beside
its ``oxe_qa.json``, holding the dataset's checked records (every ``EpisodeQA`` field, the
content and bucket keys included) as they were before the run's duplicate pass, the
dataset-level findings, the shard table its fingerprint was computed from, and the identity of
the check: QA_VERSION, dataset, fingerprint, thresholds, flags, the record's fields, a hash of
the QA code, the action encoding and the declared design.

A rerun whose identity equals the stored one reads these records instead of the shards (the
fingerprint itself is computed from the stored shard table: an unchanged shard, same size and
change token, is not re-hashed), and the duplicates across datasets are found again from their
keys, so the outputs are a fresh run's byte for byte."""

from __future__ import annotations

import base64
import dataclasses
import gzip
import hashlib
import json
from typing import Any

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import StorageError
from oxe_pipeline.stats import qa_checks, qa_episode
from oxe_pipeline.stats.qa_episode import EpisodeQA

RECORDS_FILE = "oxe_qa_records.json.gz"


def identity(
    qa_version: int, name: str, fingerprint: str, encoding: str | None, declared: list[str]
) -> dict[str, Any]:
    """What must be unchanged for a dataset's stored records to stand for a fresh check (as
    JSON gives it back, so that it compares equal to the stored one)."""
    ident = {
        "qa_version": qa_version,
        "dataset": name,
        "fingerprint": fingerprint,
        "thresholds": qa_checks.thresholds(),
        "flag_codes": {f: list(c) for f, c in qa_episode.FLAG_CODES.items()},
        "record_fields": [f.name for f in dataclasses.fields(EpisodeQA)],
        "qa_code": _checks_code(),
        "encoding": encoding,
        "declared": list(declared),
    }
    return json.loads(json.dumps(ident))


def _checks_code() -> str:
    """A hash of the QA code (every qa*.py of the stats package: the checks, the flags, the
    dataset pass, the near-duplicate signature): a changed check is a new check."""
    folder = files.dirname(qa_checks.__file__)
    names = sorted(n for n in files.listdir(folder) if n.startswith("qa") and n.endswith(".py"))
    digest = hashlib.sha256()
    for name in names:
        digest.update(f"{name}:{files.file_sha256(files.join(folder, name))};".encode())
    return digest.hexdigest()[:32]


def _encode(value: Any) -> Any:
    """A record field as JSON that keeps its type (bytes, sets, tuples, dicts tagged)."""
    if isinstance(value, bytes):
        return {"bytes": base64.b64encode(value).decode()}
    if isinstance(value, (set, frozenset)):
        return {"set": sorted((_encode(v) for v in value), key=json.dumps)}
    if isinstance(value, tuple):
        return {"tuple": [_encode(v) for v in value]}
    if isinstance(value, list):
        return [_encode(v) for v in value]
    if isinstance(value, dict):
        return {"dict": {str(k): _encode(v) for k, v in value.items()}}
    if hasattr(value, "item"):  # a numpy scalar
        return value.item()
    return value


def _decode(value: Any) -> Any:
    if isinstance(value, list):
        return [_decode(v) for v in value]
    if not isinstance(value, dict):
        return value
    ((tag, inner),) = value.items()
    if tag == "bytes":
        return base64.b64decode(inner)
    if tag == "set":
        return {_decode(v) for v in inner}
    if tag == "tuple":
        return tuple(_decode(v) for v in inner)
    return {k: _decode(v) for k, v in inner.items()}


def save(
    out_dir: str,
    ident: dict[str, Any],
    shard_table: dict[str, dict],
    records: list[EpisodeQA],
    findings: dict[str, Any],
) -> str:
    """Write a dataset's checked records (before the duplicate pass) and what they were
    checked against, atomically; out: the file's path. Same input, same bytes."""
    doc = {
        "identity": ident,
        "shard_table": shard_table,
        "findings": _encode(findings),
        "episodes": [
            {f.name: _encode(getattr(r, f.name)) for f in dataclasses.fields(EpisodeQA)}
            for r in records
        ],
    }
    path = files.join(out_dir, RECORDS_FILE)
    data = json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()
    files.write_bytes_atomically(path, gzip.compress(data, mtime=0))
    return path


def load(out_dir: str) -> dict[str, Any] | None:
    """The stored document of a dataset's QA folder, or None when there is none or it cannot
    be read (a rerun then checks the dataset afresh)."""
    path = files.join(out_dir, RECORDS_FILE)
    try:
        if not files.exists(path):
            return None
        return json.loads(gzip.decompress(files.read_bytes(path)))
    except (OSError, ValueError, EOFError, StorageError):
        return None


def records(doc: dict[str, Any]) -> tuple[list[EpisodeQA], dict[str, Any]]:
    """A stored document's records (in stored order) and dataset-level findings."""
    eps = [EpisodeQA(**{k: _decode(v) for k, v in e.items()}) for e in doc["episodes"]]
    return eps, _decode(doc["findings"])
