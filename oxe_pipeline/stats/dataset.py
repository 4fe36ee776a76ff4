"""Statistics of a standardized dataset on disk: computed from its shards (no image decoded),
cached next to the data as dataset_statistics.json / .parquet, keyed by content, never by path."""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import time
from typing import Any

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import StorageError
from oxe_pipeline.io import rlds
from oxe_pipeline.stats.accumulator import StatsAccumulator
from standardizers import registry
from standardizers.spec import Standardizer

STATS_FILE = "dataset_statistics.json"
STATS_TABLE = "dataset_statistics.parquet"
STATS_SCHEMA = 1


# ------------------------------------------------------------------ reading standardized data


def accumulate_split(path: str, split: str) -> StatsAccumulator:
    """Read one split of a standardized dataset (images are never decoded) into an accumulator."""
    conversion = rlds.read_conversion(path)
    acc = StatsAccumulator(action_encoding=conversion.get("action_encoding"))
    for ep in rlds.iter_episodes(path, split):
        steps, meta = ep["steps"], ep["episode_metadata"]
        acc.add_episode(
            steps["action"],
            steps[schema.PROPRIO_KEY],
            steps["language_instruction"],
            bool(meta.get(schema.image_flag_path("primary"), True)),
            bool(meta.get(schema.image_flag_path("wrist"), False)),
        )
        enc = meta.get("episode_metadata/action_encoding")
        if enc and not acc.action_encoding:
            acc.action_encoding = schema.as_text(enc)
    bad = files.join(path, schema.BAD_EPISODES_FILE)
    if files.exists(bad):
        acc.num_skipped = sum(
            1 for e in files.read_json(bad)["episodes"] if e.get("split") == split
        )
    acc.num_filtered = int((conversion.get("num_filtered_by_split") or {}).get(split, 0))
    return acc


# ------------------------------------------------------------------------ content fingerprint


_SHARD = re.compile(r".+\.tfrecord-\d{5}-of-\d{5}$")


def shard_files(path: str) -> list[str]:
    """The shard file names of a TFDS dataset directory (``*.tfrecord-00000-of-00004``), sorted."""
    return sorted(f for f in files.listdir(path) if _SHARD.match(f))


def current_standardizer_version(name: str | None) -> str | None:
    """The registry's version of a standardizer now (None for unknown / user specs)."""
    if not name:
        return None
    entry = registry.entries().get(name)
    return entry.version if isinstance(entry, Standardizer) else None


def dataset_fingerprint(
    path: str, known: dict[str, dict] | None = None
) -> tuple[str, dict[str, dict]]:
    """Content fingerprint of a standardized dataset, independent of where it lives.

    Hashes features.json, the split layout of dataset_info.json, every shard's sha256, the
    standardizer and version the data was written with, and the registry's current version of
    that standardizer. ``known`` (name -> {size, mtime, sha256}) lets unchanged shards (same size
    and mtime, as after a move) skip re-hashing. Returns (fingerprint, shard table)."""
    info = files.read_json(files.join(path, "dataset_info.json"))
    features = files.file_sha256(files.join(path, "features.json"))
    splits = [(s["name"], s.get("shardLengths")) for s in info.get("splits", [])]
    table = {}
    listing = files.entries(path)  # size and change token of every file, in one listing
    for name in sorted(n for n in listing if _SHARD.match(n)):
        size, token = listing[name]
        prev = (known or {}).get(name)
        if prev and prev.get("size") == size and prev.get("mtime") == token:
            sha = prev["sha256"]
        else:
            sha = files.file_sha256(files.join(path, name))
        table[name] = {"size": size, "mtime": token, "sha256": sha}
    conv = rlds.read_conversion(path)
    payload = {
        "features": features,
        "splits": splits,
        "shards": {n: t["sha256"] for n, t in table.items()},
        "standardizer": conv.get("standardizer"),
        "standardizer_version": conv.get("standardizer_version"),
        "registry_version": current_standardizer_version(conv.get("standardizer")),
        "stats_schema": STATS_SCHEMA,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20], table


# ----------------------------------------------------------------------- the cached statistics


def statistics_document(per_split: dict[str, StatsAccumulator], path: str) -> dict[str, Any]:
    """The dataset_statistics.json content: the train split's statistics at the top level (the
    ones training normalizes with; all splits if there is no train split), every split's under
    ``splits``, plus provenance."""
    splits = {s: acc.finalize() for s, acc in per_split.items()}
    if "train" in per_split:
        top = splits["train"]
        basis = "train"
    else:
        merged = StatsAccumulator()
        for acc in per_split.values():
            merged.merge(acc)
        top = merged.finalize()
        basis = "+".join(per_split)
    conv = rlds.read_conversion(path)
    doc = dict(top)
    doc["split_basis"] = basis
    doc["splits"] = {
        s: {k: v for k, v in st.items() if k != "histograms"} for s, st in splits.items()
    }
    doc["dataset"] = conv.get("standardizer") or files.basename(files.dirname(path))
    doc["standardizer"] = conv.get("standardizer")
    doc["standardizer_version"] = conv.get("standardizer_version")
    doc["computed"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return doc


def write_statistics(path: str, doc: dict[str, Any], fingerprint: str, shard_table: dict) -> None:
    """Write dataset_statistics.json (atomically) and the per-dimension parquet table."""
    doc = dict(doc, fingerprint=fingerprint, shard_table=shard_table)
    files.write_json_atomically(files.join(path, STATS_FILE), doc)
    write_table(files.join(path, STATS_TABLE), doc)


def write_table(path: str, doc: dict[str, Any]) -> None:
    """One row per (field, dim): mean, std, min, max, q01, q99, zero_variance, normalized."""
    import polars as pl  # lazily: polars costs ~0.3 s to import and only writing needs it

    rows = []
    for field in ("action", "proprio"):
        st = doc.get(field)
        if not st:
            continue
        for d in range(len(st["mean"])):
            rows.append(
                {
                    "field": field,
                    "dim": d,
                    **{k: float(st[k][d]) for k in ("mean", "std", "min", "max", "q01", "q99")},
                    "zero_variance": d in doc["zero_variance"][field],
                    "normalized": bool(st.get("mask", [True] * (d + 1))[d]),
                }
            )
    buf = io.BytesIO()
    pl.DataFrame(rows).write_parquet(buf)
    files.write_bytes_atomically(path, buf.getvalue())


def current_fingerprint(path: str) -> str:
    """``dataset_fingerprint(path)[0]``, reusing the shard hashes of a cached
    dataset_statistics.json when there is one (unchanged shards are then not re-hashed)."""
    known = None
    cached = files.join(path, STATS_FILE)
    if files.exists(cached):
        try:
            known = files.read_json(cached).get("shard_table")
        except (ValueError, OSError, StorageError):
            known = None
    return dataset_fingerprint(path, known)[0]


def compute_statistics(path: str) -> dict[str, Any]:
    """Statistics of a standardized dataset from its data (no cache)."""
    source = rlds.open_source(path)
    return statistics_document(
        {split: accumulate_split(path, split) for split in source.splits}, path
    )


def load_statistics(path: str, *, recompute: bool = False) -> tuple[dict[str, Any], bool]:
    """The statistics of a standardized dataset, cached by content.

    Returns (statistics, from_cache). The cache (dataset_statistics.json next to the data) is used
    when its fingerprint matches the data's; otherwise the statistics are recomputed and written."""
    cached_path = files.join(path, STATS_FILE)
    cached = None
    if files.exists(cached_path) and not recompute:
        try:
            cached = files.read_json(cached_path)
        except ValueError:
            cached = None
    fingerprint, table = dataset_fingerprint(path, (cached or {}).get("shard_table"))
    if cached is not None and cached.get("fingerprint") == fingerprint:
        if cached.get("shard_table") != table:  # moved or copied: same content, refresh mtimes
            _try_write(path, cached, fingerprint, table)
        return cached, True
    doc = compute_statistics(path)
    _try_write(path, doc, fingerprint, table)
    return dict(doc, fingerprint=fingerprint, shard_table=table), False


def _try_write(path, doc, fingerprint, table) -> None:
    try:
        write_statistics(path, doc, fingerprint, table)
    except (OSError, StorageError):
        pass  # a read-only dataset still gets its statistics, just not cached


def find_datasets(path: str) -> list[str]:
    """Standardized dataset directories at or below ``path`` (a dataset dir or a data dir). On an
    object store only published ones (with their commit marker): a prefix without it is a
    conversion still being published, or a crashed one, and is not a dataset yet."""
    if files.is_url(path):
        return files.walk_datasets(path, schema.COMMIT_FILE)
    if os.path.exists(os.path.join(path, "dataset_info.json")):
        return [path]
    found = []
    for root, dirs, names in os.walk(path):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        if "dataset_info.json" in names and "features.json" in names:
            found.append(root)
            dirs[:] = []
    return found
