"""`oxe qa`: episode-level data quality of standardized datasets, as flags per episode.

``run_qa(PATH)`` reads every episode of a dataset (or of every dataset in a data dir) once, in
shard order, runs the checks of ``qa_episode`` / ``qa_checks`` and writes, per dataset,
``oxe_qa.json`` and ``oxe_qa.parquet`` beside the data (under ``OUT/NAME/VERSION/`` with
``out``), plus a run summary ``qa_summary.txt`` / ``qa_summary.png`` and the action-motion plot
``qa_motion.png``. The JSON is the contract
other code reads::

    {"qa_version": 1, "dataset": NAME, "fingerprint": FP, "declared": ["no_language", ...],
     "flag_codes": {flag: {"code": "QA001", "severity": "warning"}}, "thresholds": {...},
     "summary": {"num_episodes": N, "num_steps": S, "flagged": {flag: episodes}, "idle_steps": n,
                 "dataset_flagged": {flag: findings}},
     "dataset_findings": [{"flag", "code", "severity", "field", "dims", "reason", ...}],
     "motion": {per dimension: slope, r2, lag, ...; or "not checkable" and why} (``qa_motion``),
     "episodes": [{"split": "train", "index": i, "num_steps": T, "flags": [...],
                   "idle_steps": [[start, end], ...], "duplicate_of": null | "NAME/split/index",
                   "reasons": [...]}]}

``index`` is the episode's position in its split in shard order (``rlds.iter_episodes``), NAME
the folder name of DATA_DIR/NAME/VERSION, FP ``dataset_fingerprint(path)[0]``. Duplicates are
found within and across the datasets of one run by grouping (``qa_groups``): the first
occurrence in (NAME, split, index) order, splits by name, is kept and the later ones point at
it; near duplicates likewise, verified pairwise. Images are decoded only for the sampled frames
(``qa_frames.sampled_steps``) and runs of repeated frames.

The run's steps (``qa_steps``) run in this process (shards on forked workers with
``workers``), or as an Apache Beam pipeline (``qa_pipeline``) on any runner with ``runner``:
the same bytes either way. A dataset whose stored records (``qa_store``) were checked with the
same fingerprint, QA_VERSION, thresholds and QA code is not read again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import os
import sys
import time
from collections.abc import Sequence

from oxe_pipeline.core import figures, files
from oxe_pipeline.core.errors import OutputError, OxeError, SpecError
from oxe_pipeline.core.local_pool import forked_pool
from oxe_pipeline.stats import qa_groups, qa_motion_flags, qa_pipeline, qa_report
from oxe_pipeline.stats import qa_steps as steps
from oxe_pipeline.stats.dataset import current_fingerprint, find_datasets
from oxe_pipeline.stats.qa_episode import (  # re-exported: the flags are part of qa's contract
    FLAG_CODES,
    FLAGS,
    EpisodeQA,
    check_episode,
)
from oxe_pipeline.stats.qa_steps import (  # re-exported: the files and names of the contract
    QA_FILE,
    QA_TABLE,
    QA_VERSION,
    DatasetQA,
    check_shard,
    dataset_name,
    qa_document,
)

MOTION_PLOT = "qa_motion.png"  # the action-motion fit per dataset and dimension, beside the summary

__all__ = [
    "FLAGS",
    "FLAG_CODES",
    "QA_FILE",
    "QA_TABLE",
    "QA_VERSION",
    "DatasetQA",
    "EpisodeQA",
    "check_episode",
    "check_shard",
    "dataset_name",
    "excluded_episodes",
    "idle_ranges",
    "load_qa",
    "qa_document",
    "qa_fingerprint",
    "run_qa",
]


def qa_fingerprint(path: str) -> str:
    """The dataset's content fingerprint a QA document is keyed by (``current_fingerprint``)."""
    return current_fingerprint(path)


# ------------------------------------------------------------------------- in this process


@contextlib.contextmanager
def _workers(workers: int):
    """None for one worker, else a pool of ``workers`` processes forked from this one."""
    if workers <= 1:
        yield None
        return
    figures.pyplot()  # imported before the fork, so a worker draws the motion plot at once
    # the objects there before the fork are left out of garbage collections until the run
    # ends (as Python's gc docs advise for forked workers): neither this process's collections
    # nor the workers' walk them again (here they cost up to 0.2 s of the run's serial tail)
    gc.freeze()
    try:
        with forked_pool(workers) as pool:
            yield pool
    finally:
        gc.unfreeze()


def _progress(total: int, initial: int, enabled: bool):
    """A tqdm bar over episodes on stderr (count, rate, time left; ``initial`` of ``total``
    were checked by an earlier run); a stub when disabled."""
    from tqdm import tqdm  # lazily: only a run with a bar needs it

    return tqdm(
        total=total,
        initial=initial,
        unit="ep",
        desc="qa",
        disable=not enabled,
        file=sys.stderr,
        dynamic_ncols=True,
    )


def _members(plan: steps.DatasetPlan, bar, futures=None) -> list[tuple]:
    """One dataset's members for ``dataset_records``: its stored records, else its shards
    checked here, or the results of ``futures`` (its jobs already on the pool, in plan order)."""
    if plan.stored:
        return [steps.stored_member(plan)]
    if futures is None:
        return [m for job in plan.jobs for m in steps.shard_members(plan, job, bar=bar)]
    members = []
    for job, future in zip(plan.jobs, futures, strict=True):
        part = future.result()
        bar.set_description(f"qa {plan.name}/{job[2]}")
        bar.update(sum(m[0] == "episode" for m in part))
        members += part
    return members


def _run_here(plans: Sequence[steps.DatasetPlan], bar, pool, summary_dir: str) -> tuple:
    """The run in this process (its shards on ``pool``'s forked processes when there is one),
    grouping duplicates with dicts; out: each dataset's QA document, in plan order, and the
    plots being drawn ({file name: future}; none without a pool). With a pool every shard is
    queued at once, so the workers check the next datasets while this process runs a finished
    dataset's pass and stores its records; the last dataset's records are stored and the motion
    plot drawn there as soon as the last pass is done, the summary plot as soon as the
    duplicates are known, while this process writes the files."""
    queued = {}
    for p in plans:
        if pool is not None and not p.stored:
            light = dataclasses.replace(p, jobs=())  # what goes with each of its jobs
            queued[p.ds_id] = [pool.submit(steps.shard_members, light, job) for job in p.jobs]
    done, storing, drawings = {}, [], {}
    for plan in plans:
        done[plan.ds_id] = steps.dataset_records(plan, _members(plan, bar, queued.get(plan.ds_id)))
        if plan.stored:  # a reused dataset's records are stored already
            continue
        if pool is not None and plan is plans[-1]:  # the workers are free by now
            storing.append(pool.submit(steps.store_records, plan, *done[plan.ds_id]))
        else:  # here, while the workers check the next shards (a task queued behind them waits)
            steps.store_records(plan, *done[plan.ds_id])
    if pool is not None:
        motion = [done[p.ds_id][1].get("motion") for p in plans]
        path = files.join(summary_dir, MOTION_PLOT)
        drawings[MOTION_PLOT] = pool.submit(qa_motion_flags.plot_motion, motion, path)
    marks = qa_groups.group_marks(
        ((p.ds_id, p.name, p.path, done[p.ds_id][0]) for p in plans), qa_groups.near_verifier()
    )
    documents = [steps.marked_document(p, *done[p.ds_id], marks.get(p.ds_id, [])) for p in plans]
    docs = [doc for doc, _ in documents]
    if pool is not None:
        rows = [_row(p, doc) for p, doc in zip(plans, docs, strict=True)]
        path = files.join(summary_dir, qa_report.SUMMARY_PLOT)
        drawings[qa_report.SUMMARY_PLOT] = pool.submit(qa_report.plot_summary, rows, FLAGS, path)
    # the files here, not on the pool: polars (the parquet writer) does not work in a forked
    # process once this one has used it
    for plan, (doc, marked) in zip(plans, documents, strict=True):
        steps.write_files(plan, doc, marked)
    for future in storing:
        future.result()
    return docs, drawings


def _write_summary(summary: dict, rows: list[dict], summary_dir: str, drawings: dict) -> None:
    """qa_summary.txt, qa_summary.png and qa_motion.png into ``summary_dir`` (a plot already
    being drawn is the future under its file name in ``drawings``); their paths added to
    ``summary``."""
    files.makedirs(summary_dir)
    summary["summary_text"] = files.join(summary_dir, qa_report.SUMMARY_TEXT)
    files.write_bytes_atomically(
        summary["summary_text"], qa_report.summary_text(summary, FLAGS).encode()
    )
    if qa_report.SUMMARY_PLOT in drawings:
        summary["summary_plot"] = drawings[qa_report.SUMMARY_PLOT].result()
    else:
        path = files.join(summary_dir, qa_report.SUMMARY_PLOT)
        summary["summary_plot"] = qa_report.plot_summary(rows, FLAGS, path)
    if MOTION_PLOT in drawings:
        summary["motion_plot"] = drawings[MOTION_PLOT].result()
    else:
        motion = [r["motion"] for r in rows]
        path = files.join(summary_dir, MOTION_PLOT)
        summary["motion_plot"] = qa_motion_flags.plot_motion(motion, path)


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


def _row(plan: steps.DatasetPlan, doc: dict) -> dict:
    """A dataset's line of the run summary, from its QA document."""
    return {
        "dataset": plan.name,
        "path": plan.path,
        "qa_json": files.join(plan.out_dir, QA_FILE),
        "qa_parquet": files.join(plan.out_dir, QA_TABLE),
        "fingerprint": doc["fingerprint"],
        "declared": doc["declared"],
        "reused": plan.stored,
        **doc["summary"],
        "dataset_findings": doc["dataset_findings"],
        "motion": doc["motion"],
    }


def run_qa(
    path_or_data_dir: str,
    out: str | None = None,
    progress: bool = True,
    workers: int = 1,
    runner: str | None = None,
    pipeline_args: Sequence[str] = (),
) -> dict:
    """Check a standardized dataset (DATA_DIR/NAME/VERSION) or every dataset of a data dir.

    Writes, per dataset, ``oxe_qa.json`` and ``oxe_qa.parquet`` beside the data, or under
    ``out/NAME/VERSION/`` when ``out`` is given, and ``qa_summary.txt`` / ``qa_summary.png`` into
    ``out`` (default: the PATH given). Out: the run's summary: {"qa_version", "path", "out",
    "summary_text", "summary_plot", "seconds", "runner", "datasets": [{"dataset", "path",
    "qa_json", "qa_parquet", "fingerprint", "declared", "reused", "num_episodes", "num_steps",
    "flagged", "idle_steps"}], "total": {"num_episodes", "num_steps", "flagged", "idle_steps"}}.

    A dataset whose stored records (``qa_store``) were checked with the same fingerprint,
    QA_VERSION, thresholds and checks is not read again ("reused"). runner None: this process
    (workers > 1: the shards on that many processes forked from it); else the Beam pipeline
    (``qa_pipeline``) on that runner with Beam's ``pipeline_args``. The same bytes either way."""
    start = time.monotonic()
    if workers > 1 and runner is not None:
        raise OutputError(
            f"--workers {workers} runs oxe qa on this machine's processes; it does not combine "
            f"with --runner {runner} (give that runner its own worker options)"
        )
    targets, summary_dir = _plan(path_or_data_dir, out)
    plans = [steps.plan_dataset(i, path, target) for i, (path, target) in enumerate(targets)]
    total = sum(p.num_episodes for p in plans)
    already = sum(p.num_episodes for p in plans if p.stored)
    with _progress(total, already, progress) as bar, _workers(workers) as pool:
        drawings: dict = {}
        if runner is None:
            docs, drawings = _run_here(plans, bar, pool, summary_dir)
        else:
            docs = qa_pipeline.run_pipeline(plans, runner, list(pipeline_args), bar)
        rows = [_row(p, doc) for p, doc in zip(plans, docs, strict=True)]
        summary = {
            "qa_version": QA_VERSION,
            "path": path_or_data_dir,
            "out": summary_dir,
            "runner": runner or f"this process ({workers} worker{'s' if workers > 1 else ''})",
            "datasets": rows,
            "total": qa_report.total(rows, FLAGS),
        }
        _write_summary(summary, rows, summary_dir, drawings)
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
