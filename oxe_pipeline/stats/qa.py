"""`oxe qa`: episode-level data quality of standardized datasets, as flags per episode.

``run_qa(PATH)`` reads every episode of a dataset (or of every dataset in a data dir) once, in
shard order, runs the checks of ``qa_checks`` and writes, per dataset, ``oxe_qa.json`` and
``oxe_qa.parquet`` beside the data (under ``OUT/NAME/VERSION/`` with ``out``), plus a run summary
``qa_summary.txt`` / ``qa_summary.png``. The JSON is the contract other code reads::

    {"qa_version": 1, "dataset": NAME, "fingerprint": FP, "declared": ["no_language", ...],
     "flag_codes": {flag: {"code": "QA001", "severity": "warning"}}, "thresholds": {...},
     "summary": {"num_episodes": N, "num_steps": S, "flagged": {flag: episodes}, "idle_steps": n},
     "episodes": [{"split": "train", "index": i, "num_steps": T, "flags": [...],
                   "idle_steps": [[start, end], ...], "duplicate_of": null | "NAME/split/index"}]}

``index`` is the episode's position in its split in shard order (``rlds.iter_episodes``), NAME
the folder name of DATA_DIR/NAME/VERSION, FP ``dataset_fingerprint(path)[0]``. Duplicates are
found within and across the datasets of one run: the first occurrence in (NAME, split, index)
order, splits by name, is kept and the later ones point at it. Images are decoded only for the
sampled frames (``qa_checks.sampled_steps``) and runs of repeated frames.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OutputError, OxeError, SpecError
from oxe_pipeline.core.local_pool import forked_pool
from oxe_pipeline.io import rlds
from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.stats import qa_report
from oxe_pipeline.stats.dataset import current_fingerprint, find_datasets
from oxe_pipeline.stats.qa_episode import (  # re-exported: the flags are part of qa's contract
    FLAG_CODES,
    FLAGS,
    EpisodeArrays,
    EpisodeQA,
    check_episode,
    dataset_pass,
    declared_design,
)

QA_VERSION = 1
QA_FILE = "oxe_qa.json"
QA_TABLE = "oxe_qa.parquet"


@dataclasses.dataclass
class DatasetQA:
    """A dataset's findings: its NAME (folder name), path, fingerprint, episodes in (split,
    index) order, where its files go."""

    name: str
    path: str
    fingerprint: str
    episodes: list[EpisodeQA]
    out_dir: str
    declared: list[str] = dataclasses.field(default_factory=list)


def dataset_name(path: str) -> str:
    """NAME of a dataset at DATA_DIR/NAME/VERSION: the folder above the version."""
    return files.basename(files.dirname(path.rstrip("/")))


def qa_fingerprint(path: str) -> str:
    """The dataset's content fingerprint a QA document is keyed by (``current_fingerprint``)."""
    return current_fingerprint(path)


# ------------------------------------------------------------------------------ one dataset


@contextlib.contextmanager
def _workers(workers: int):
    """None for one worker, else a pool of ``workers`` processes forked from this one."""
    if workers <= 1:
        yield None
        return
    with forked_pool(workers) as pool:
        yield pool


def _progress(total: int, enabled: bool):
    """A tqdm bar over episodes on stderr (count, rate, time left); a stub when disabled."""
    from tqdm import tqdm  # lazily: only a run with a bar needs it

    return tqdm(
        total=total, unit="ep", desc="qa", disable=not enabled, file=sys.stderr, dynamic_ncols=True
    )


def scan_dataset(source: rlds.SourceDataset, path: str, out_dir: str, bar, pool=None) -> DatasetQA:
    """Check every episode of a dataset (splits by name, episodes in shard order), then flag
    the steps outside the dataset's action bounds. Out: the DatasetQA without duplicates.
    pool: an executor whose processes check the shards in parallel (the same result)."""
    name = dataset_name(path)
    encoding = _action_encoding(source, path)
    declared = declared_design(rlds.read_conversion(path))
    jobs, start = [], {}
    for split in sorted(source.splits):
        for shard in source.shards[split]:
            at = start.get(split, 0)
            jobs.append((name, source.features, split, shard.path, at, encoding, declared))
            start[split] = start.get(split, 0) + shard.num_episodes
    if pool is None:
        parts = [check_shard(*job, bar=bar) for job in jobs]
    else:
        futures = [pool.submit(check_shard, *job) for job in jobs]
        parts = []
        for job, future in zip(jobs, futures, strict=True):
            parts.append(future.result())
            bar.set_description(f"qa {name}/{job[2]}")
            bar.update(len(parts[-1]))
    episodes = [record for part in parts for record, _ in part]
    dataset_pass(name, encoding, episodes, [arrays for part in parts for _, arrays in part])
    return DatasetQA(name, path, qa_fingerprint(path), episodes, out_dir, declared)


def _action_encoding(source: rlds.SourceDataset, path: str) -> str | None:
    """The dataset's action encoding: its conversion record's, else its first episode's."""
    encoding = rlds.read_conversion(path).get("action_encoding")
    if encoding is None:
        for split in sorted(source.splits):
            for ep in rlds.iter_episodes(source, split, limit=1):
                raw = ep["episode_metadata"].get("episode_metadata/action_encoding")
                return schema.as_text(raw) if raw else None
    return encoding


def check_shard(
    name: str,
    features,
    split: str,
    shard: str,
    start: int,
    encoding: str | None,
    declared: Sequence[str] = (),
    bar=None,
) -> list[tuple[EpisodeQA, EpisodeArrays]]:
    """``check_episode`` over one shard's episodes (numbered from ``start`` in their split) ->
    [(findings, the arrays the dataset-level checks need)] in shard order."""
    parser = rlds.EpisodeParser(features)
    out = []
    if bar is not None:
        bar.set_description(f"qa {name}/{split}")
    for offset, data in enumerate(rlds.read_records(shard)):
        episode = parser.parse(data)
        out.append(check_episode(episode, name, split, start + offset, encoding, declared))
        if bar is not None:
            bar.update(1)
    return out


def mark_duplicates(datasets: list[DatasetQA]) -> None:
    """Flag every episode whose key an earlier one has, in (NAME, path, split, index) order:
    it gets ``duplicate`` and ``duplicate_of = "NAME/split/index"`` of the first occurrence."""
    first: dict[bytes, str] = {}
    for ds in sorted(datasets, key=lambda d: (d.name, d.path)):
        for ep in sorted(ds.episodes, key=lambda e: (e.split, e.index)):
            if ep.key in first:
                ep.duplicate_of = first[ep.key]
                ep.flags.add("duplicate")
            else:
                first[ep.key] = f"{ds.name}/{ep.split}/{ep.index}"


def qa_document(ds: DatasetQA) -> dict[str, Any]:
    """The ``oxe_qa.json`` content of one checked dataset (see the module docstring)."""
    eps = sorted(ds.episodes, key=lambda e: (e.split, e.index))
    return {
        "qa_version": QA_VERSION,
        "dataset": ds.name,
        "fingerprint": ds.fingerprint,
        "declared": list(ds.declared),
        "flag_codes": {f: {"code": c, "severity": v} for f, (c, v) in FLAG_CODES.items()},
        "thresholds": checks.thresholds(),
        "summary": {
            "num_episodes": len(eps),
            "num_steps": sum(e.num_steps for e in eps),
            "flagged": {f: sum(f in e.flags for e in eps) for f in FLAGS},
            "idle_steps": sum(e - s for ep in eps for s, e in ep.idle_steps),
        },
        "episodes": [e.as_json() for e in eps],
    }


# ------------------------------------------------------------------------------------ a run


def _writable(path: str) -> bool:
    return files.is_url(path) or os.access(path, os.W_OK)


def _plan(path_or_data_dir: str, out: str | None) -> tuple[list[tuple[str, str]], str]:
    """The datasets of a run as (dataset path, where its QA files go), and the summary's
    folder. OutputError when a place to write is not writable."""
    found = find_datasets(path_or_data_dir)
    if not found:
        raise OxeError(
            f"{path_or_data_dir}: no standardized dataset (no dataset_info.json) at or below it"
        )
    summary_dir = out or path_or_data_dir
    plan = []
    for path in found:
        if out:
            target = files.join(out, dataset_name(path), files.basename(path.rstrip("/")))
        elif _writable(path):
            target = path
        else:
            raise OutputError(
                f"dataset {dataset_name(path)} at {path} is not writable: give --out DIR to "
                "write its QA files under DIR/NAME/VERSION/"
            )
        plan.append((path, target))
    if not out and not _writable(summary_dir):
        raise OutputError(f"{summary_dir} is not writable for the QA summary: give --out DIR")
    return plan, summary_dir


def run_qa(
    path_or_data_dir: str, out: str | None = None, progress: bool = True, workers: int = 1
) -> dict:
    """Check a standardized dataset (DATA_DIR/NAME/VERSION) or every dataset of a data dir.

    Writes, per dataset, ``oxe_qa.json`` and ``oxe_qa.parquet`` beside the data, or under
    ``out/NAME/VERSION/`` when ``out`` is given, and ``qa_summary.txt`` / ``qa_summary.png`` into
    ``out`` (default: the PATH given). Out: the run's summary: {"qa_version", "path", "out",
    "summary_text", "summary_plot", "seconds", "datasets": [{"dataset", "path", "qa_json",
    "qa_parquet", "fingerprint", "num_episodes", "num_steps", "flagged", "idle_steps"}],
    "total": {"num_episodes", "num_steps", "flagged", "idle_steps"}}. workers > 1: the shards
    are checked on that many processes of this machine (the same output)."""
    start = time.monotonic()
    plan, summary_dir = _plan(path_or_data_dir, out)
    sources = [rlds.open_source(path) for path, _ in plan]
    total = sum(s.num_episodes(split) for s in sources for split in s.splits)
    results = []
    with _progress(total, progress) as bar, _workers(workers) as pool:
        for source, (path, target) in zip(sources, plan, strict=True):
            results.append(scan_dataset(source, path, target, bar, pool))
    mark_duplicates(results)
    rows = []
    for ds in results:
        doc = qa_document(ds)
        files.makedirs(ds.out_dir)
        json_path, table_path = files.join(ds.out_dir, QA_FILE), files.join(ds.out_dir, QA_TABLE)
        files.write_json_atomically(json_path, doc)
        qa_report.write_table(
            table_path, ds.name, [dataclasses.asdict(e) for e in ds.episodes], FLAGS
        )
        rows.append(
            {
                "dataset": ds.name,
                "path": ds.path,
                "qa_json": json_path,
                "qa_parquet": table_path,
                "fingerprint": ds.fingerprint,
                "declared": doc["declared"],
                **doc["summary"],
            }
        )
    summary = {
        "qa_version": QA_VERSION,
        "path": path_or_data_dir,
        "out": summary_dir,
        "datasets": rows,
        "total": qa_report.total(rows, FLAGS),
    }
    files.makedirs(summary_dir)
    summary["summary_text"] = files.join(summary_dir, qa_report.SUMMARY_TEXT)
    summary["summary_plot"] = files.join(summary_dir, qa_report.SUMMARY_PLOT)
    files.write_bytes_atomically(
        summary["summary_text"], qa_report.summary_text(summary, FLAGS).encode()
    )
    qa_report.plot_summary(rows, FLAGS, summary["summary_plot"])
    summary["seconds"] = round(time.monotonic() - start, 2)
    return summary


# ------------------------------------------------------------------------------ reading it


def load_qa(dataset_path: str, *, qa_file: str | None = None) -> dict | None:
    """The ``oxe_qa.json`` of a dataset (``qa_file``: one written elsewhere with --out), or
    None when there is none. Raises OxeError naming the dataset when the document is stale
    (its fingerprint is not the data's now) or not a QA document of this version."""
    path = qa_file or files.join(dataset_path, QA_FILE)
    if not files.exists(path):
        return None
    name = dataset_name(dataset_path)
    try:
        doc = files.read_json(path)
    except ValueError as exc:
        raise OxeError(f"dataset {name}: {path} is not valid JSON ({exc}); rerun oxe qa") from None
    if not isinstance(doc, dict) or doc.get("qa_version") != QA_VERSION:
        raise OxeError(
            f"dataset {name}: {path} is not an oxe qa document of version {QA_VERSION}; "
            f"rerun `oxe qa {dataset_path}`"
        )
    now = qa_fingerprint(dataset_path)
    if doc.get("fingerprint") != now:
        raise OxeError(
            f"dataset {name}: {path} is stale: it describes data {doc.get('fingerprint')}, the "
            f"data at {dataset_path} is now {now}; rerun `oxe qa {dataset_path}`"
        )
    return doc


def _check_flags(flags) -> list[str]:
    flags = [flags] if isinstance(flags, str) else list(flags)
    unknown = sorted(set(flags) - set(FLAGS))
    if unknown:
        raise SpecError(f"unknown QA flag(s) {', '.join(unknown)}; known: {', '.join(FLAGS)}")
    return flags


def excluded_episodes(doc: dict, flags) -> dict[str, list[int]]:
    """Split -> sorted episode indices of a QA document having any of ``flags`` (names from
    FLAGS; a str is one flag). Splits with none are left out. SpecError for an unknown flag."""
    wanted = set(_check_flags(flags))
    out: dict[str, list[int]] = {}
    for e in doc["episodes"]:
        if wanted & set(e["flags"]):
            out.setdefault(e["split"], []).append(int(e["index"]))
    return {s: sorted(ix) for s, ix in out.items()}


def idle_ranges(doc: dict) -> dict[str, dict[int, list[tuple[int, int]]]]:
    """Split -> episode index -> its idle step ranges [start, end), of every episode of a QA
    document that has any (runs shorter than IDLE_MIN_RUN included)."""
    out: dict[str, dict[int, list[tuple[int, int]]]] = {}
    for e in doc["episodes"]:
        if e["idle_steps"]:
            ranges = [(int(s), int(t)) for s, t in e["idle_steps"]]
            out.setdefault(e["split"], {})[int(e["index"])] = ranges
    return out
