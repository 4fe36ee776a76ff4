"""The steps of an `oxe qa` run, each a function any worker can run: a dataset planned
(fingerprint, shard jobs, or its stored records when they still hold), one shard checked,
one dataset's records put in order and through ``dataset_pass``, and one dataset's files
written once its duplicate marks are known. ``qa`` runs them in this process (or forked
workers), ``qa_pipeline`` on a Beam runner: the same steps, so the same bytes."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from typing import Any

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import EpisodeError, OxeError
from oxe_pipeline.io import rlds, tfrecord
from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.stats import qa_groups, qa_motion, qa_motion_flags, qa_report, qa_store
from oxe_pipeline.stats.dataset import STATS_FILE, dataset_fingerprint
from oxe_pipeline.stats.qa_episode import (
    FINDINGS_KEY,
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
# a shard to check: (NAME, episode parser, split, shard path, index of its first episode in
# the split, action encoding, declared design), the arguments of ``check_shard``
ShardJob = tuple


@dataclasses.dataclass
class DatasetQA:
    """A dataset's findings: its NAME (folder name), path, fingerprint, episodes in (split,
    index) order, where its files go, the declared design and the dataset-level findings."""

    name: str
    path: str
    fingerprint: str
    episodes: list[EpisodeQA]
    out_dir: str
    declared: list[str] = dataclasses.field(default_factory=list)
    findings: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class DatasetPlan:
    """One dataset of a run as the launching process plans it: ds_id (its place in the run),
    NAME, path, where its files go, its fingerprint and the shard table it came from, the
    check's identity (``qa_store.identity``), its encoding and declared design, its episodes;
    ``stored``: its stored records still hold (no shard is read), else ``jobs``, its shards,
    and ``layout``, what the action-motion check knows of it (``qa_motion.motion_layout``)."""

    ds_id: int
    name: str
    path: str
    out_dir: str
    fingerprint: str
    shard_table: dict[str, dict]
    identity: dict[str, Any]
    declared: list[str]
    num_episodes: int
    stored: bool = False
    encoding: str | None = None
    jobs: tuple[ShardJob, ...] = ()
    layout: qa_motion.MotionLayout | None = None


def dataset_name(path: str) -> str:
    """NAME of a dataset at DATA_DIR/NAME/VERSION: the folder above the version."""
    return files.basename(files.dirname(path.rstrip("/")))


def _known_shards(path: str, stored: dict | None) -> dict | None:
    """Shard hashes already known (size, change token, sha256 per shard): the stored QA's,
    else the statistics cache's (dataset_statistics.json), so unchanged shards are not read."""
    if stored and stored.get("shard_table"):
        return stored["shard_table"]
    try:
        cached = files.join(path, STATS_FILE)
        return files.read_json(cached).get("shard_table") if files.exists(cached) else None
    except (OSError, ValueError):
        return None


def plan_dataset(ds_id: int, path: str, out_dir: str) -> DatasetPlan:
    """Plan one dataset: its fingerprint and identity; when the records stored in ``out_dir``
    were checked with the same identity, it is ``stored``; else its shard jobs (splits by
    name, shards in order) and its action encoding."""
    name = dataset_name(path)
    conversion = rlds.read_conversion(path)
    declared = declared_design(conversion)
    stored = qa_store.load(out_dir)
    fingerprint, table = dataset_fingerprint(path, _known_shards(path, stored))
    ident = qa_store.identity(
        QA_VERSION, name, fingerprint, conversion.get("action_encoding"), declared
    )
    plan = DatasetPlan(ds_id, name, path, out_dir, fingerprint, table, ident, declared, 0)
    if stored is not None and stored.get("identity") == ident:
        return dataclasses.replace(plan, stored=True, num_episodes=len(stored["episodes"]))
    source = rlds.open_source(path)
    encoding = _action_encoding(source, conversion)
    parser = rlds.EpisodeParser(source.features, source_path=path)  # a worker needs no TFDS
    jobs = []
    for split in sorted(source.splits):
        at = 0
        for shard in source.shards[split]:
            jobs.append((name, parser, split, shard.path, at, encoding, declared))
            at += shard.num_episodes
    total = sum(source.num_episodes(s) for s in source.splits)
    layout = qa_motion.motion_layout(path)
    return dataclasses.replace(
        plan, num_episodes=total, encoding=encoding, jobs=tuple(jobs), layout=layout
    )


def _action_encoding(source: rlds.SourceDataset, conversion: dict) -> str | None:
    """The dataset's action encoding: its conversion record's, else its first episode's."""
    encoding = conversion.get("action_encoding")
    if encoding is None:
        for split in sorted(source.splits):
            for ep in rlds.iter_episodes(source, split, limit=1):
                raw = ep["episode_metadata"].get("episode_metadata/action_encoding")
                return schema.as_text(raw) if raw else None
    return encoding


def check_shard(
    name: str,
    parser: rlds.EpisodeParser,
    split: str,
    shard: str,
    start: int,
    encoding: str | None,
    declared: Sequence[str] = (),
    bar=None,
) -> list[tuple[EpisodeQA, EpisodeArrays]]:
    """``check_episode`` over one shard's episodes (numbered from ``start`` in their split) ->
    [(findings, the arrays the dataset-level checks need)] in shard order. A corrupt record is
    an EpisodeError naming the dataset, split, episode and field "record"."""
    out = []
    if bar is not None:
        bar.set_description(f"qa {name}/{split}")
    try:
        for offset, data in enumerate(rlds.read_records(shard)):
            episode = parser.parse(data)
            out.append(check_episode(episode, name, split, start + offset, encoding, declared))
            if bar is not None:
                bar.update(1)
    except tfrecord.CorruptRecordError as exc:
        raise EpisodeError(
            f"shard {shard} is corrupt or truncated at its record {exc.index}: {exc.reason}",
            dataset=name,
            split=split,
            episode=str(start + exc.index),
            field="record",
        ) from None
    return out


def shard_members(plan: DatasetPlan, job: ShardJob, bar=None) -> list[tuple]:
    """One shard of ``plan`` checked (``check_shard``), as members for ``dataset_records``: an
    ("episode", record, arrays) per episode and ("motion", split, first index, accumulator),
    the shard's action-motion statistics (``qa_motion``), which the dataset's pass merges in
    shard order, so every runner and worker count gets the same numbers."""
    pairs = check_shard(*job, bar=bar)
    acc = qa_motion.motion_accumulator(plan.layout)
    acc.add_many([arrays for _, arrays in pairs])
    episodes = [("episode", record, arrays) for record, arrays in pairs]
    return [*episodes, ("motion", job[2], job[4], acc)]


def stored_member(plan: DatasetPlan) -> tuple:
    """A stored dataset's one member for ``dataset_records``: ("stored", records, findings)."""
    doc = qa_store.load(plan.out_dir)
    if doc is None or doc.get("identity") != plan.identity:
        raise OxeError(
            f"dataset {plan.name}: its stored QA records ({qa_store.RECORDS_FILE} in "
            f"{plan.out_dir}) changed during the run; rerun oxe qa"
        )
    return ("stored", *qa_store.records(doc))


def member_records(member: tuple) -> list[EpisodeQA]:
    """The records a member holds: an episode's one, a stored dataset's all, a shard's motion
    statistics none."""
    kind = member[0]
    return [member[1]] if kind == "episode" else member[1] if kind == "stored" else []


def dataset_records(
    plan: DatasetPlan, members: Iterable[tuple]
) -> tuple[list[EpisodeQA], dict[str, Any]]:
    """One dataset's members, in any order -> its records in (split, index) order after
    ``dataset_pass`` (or its stored records as they are), and the dataset-level findings."""
    members = list(members)
    for m in members:
        if m[0] == "stored":
            return m[1], m[2]
    episodes = [m[1:] for m in members if m[0] == "episode"]
    pairs = sorted(episodes, key=lambda p: (p[0].split, p[0].index))
    records, arrays = [record for record, _ in pairs], [a for _, a in pairs]
    statistics = _statistics(plan.path)
    findings = dataset_pass(
        plan.name,
        plan.encoding,
        records,
        arrays,
        statistics,
        plan.declared,
        proprio_bounded=_bounded_columns(plan.layout),
    )
    findings = dict(findings or {})
    shards = sorted((m[1:] for m in members if m[0] == "motion"), key=lambda m: m[:2])
    findings["motion"] = dataset_motion(plan.layout, [acc for _, _, acc in shards])
    findings[FINDINGS_KEY] = [
        *findings.get(FINDINGS_KEY, []),
        *qa_motion_flags.motion_flags(findings["motion"]),
    ]
    return records, findings


def _bounded_columns(layout: qa_motion.MotionLayout) -> list[int]:
    """The proprio columns the dataset's motion declaration names as its gripper state or its
    rotation: bounded by what they measure, not clipped when they sit at a bound."""
    pose = layout.pose
    if pose is None:
        return []
    rotation = list(pose.rotation.columns) if pose.rotation is not None else []
    return rotation + ([pose.gripper.column] if pose.gripper is not None else [])


def _statistics(path: str) -> dict | None:
    """The dataset's dataset_statistics.json (None when it has none), for dataset_pass."""
    stats_path = files.join(path, STATS_FILE)
    return files.read_json(stats_path) if files.exists(stats_path) else None


def dataset_motion(
    layout: qa_motion.MotionLayout, shards: Sequence[qa_motion.MotionAccumulator]
) -> dict[str, Any]:
    """The action-motion report of a dataset from its shards' accumulators, merged in the
    order given (``qa_motion``: per dimension the sign, scale, lag and fit of the action
    against the proprio's motion, where its standardizer declares the proprio's end-effector
    pose; "not checkable" with the reason otherwise)."""
    acc = qa_motion.motion_accumulator(layout)
    for part in shards:
        acc.merge(part)
    return qa_motion.motion_report(acc)


def dataset_flagged(findings: dict[str, Any]) -> dict[str, int]:
    """Dataset-level findings per flag (constant_dimension, ..., the motion flags)."""
    out: dict[str, int] = {}
    for f in findings.get(FINDINGS_KEY, []):
        out[f["flag"]] = out.get(f["flag"], 0) + 1
    return dict(sorted(out.items()))


def qa_document(ds: DatasetQA) -> dict[str, Any]:
    """The ``oxe_qa.json`` content of one checked dataset (see ``qa``'s module docstring)."""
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
            "dataset_flagged": dataset_flagged(ds.findings),
        },
        FINDINGS_KEY: list(ds.findings.get(FINDINGS_KEY, [])),
        "motion": ds.findings.get("motion"),
        "episodes": [e.as_json() for e in eps],
    }


def store_records(plan: DatasetPlan, records: list[EpisodeQA], findings: dict[str, Any]) -> None:
    """Store one dataset's records as checked (before duplicate marks), for the next run to
    reuse (``qa_store``), in its out_dir."""
    files.makedirs(plan.out_dir)
    qa_store.save(plan.out_dir, plan.identity, plan.shard_table, records, findings)


def marked_document(
    plan: DatasetPlan,
    records: list[EpisodeQA],
    findings: dict[str, Any],
    marks: Iterable[qa_groups.Mark],
) -> tuple[dict[str, Any], list[EpisodeQA]]:
    """One dataset's QA document with its duplicate marks applied, and its marked records (for
    ``write_files``); nothing is written."""
    marked = qa_groups.apply_marks(records, sorted(marks))
    ds = DatasetQA(
        plan.name, plan.path, plan.fingerprint, marked, plan.out_dir, plan.declared, findings
    )
    return qa_document(ds), marked


def write_files(plan: DatasetPlan, doc: dict[str, Any], marked: list[EpisodeQA]) -> None:
    """``oxe_qa.json`` (the document) and ``oxe_qa.parquet`` (the marked records) of one
    dataset, into its out_dir."""
    files.makedirs(plan.out_dir)
    files.write_json_atomically(files.join(plan.out_dir, QA_FILE), doc)
    qa_report.write_table(
        files.join(plan.out_dir, QA_TABLE),
        plan.name,
        [vars(e) for e in marked],  # read, not changed: no deep copy
        FLAGS,
    )


def write_dataset(
    plan: DatasetPlan,
    records: list[EpisodeQA],
    findings: dict[str, Any],
    marks: Iterable[qa_groups.Mark],
) -> dict[str, Any]:
    """Write one dataset's files into its out_dir: its stored records (``store_records``),
    then, with its duplicate marks applied, ``oxe_qa.json`` and ``oxe_qa.parquet``. Out: the
    QA document."""
    store_records(plan, records, findings)
    doc, marked = marked_document(plan, records, findings, marks)
    write_files(plan, doc, marked)
    return doc
