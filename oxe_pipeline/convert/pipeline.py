"""`oxe convert`: one raw RLDS dataset -> the standard schema, as an Apache Beam pipeline.

The work is planned up front as *units*: a run of at most ``episodes_per_shard`` consecutive
episodes of one source shard, which becomes exactly one output shard. Because the plan is fixed
before anything runs, shard names (``-00003-of-00008``) are known, any runner can execute units
in any order, a rerun skips units already finished, and the result is the same byte for byte.

    plan_units ──> beam.Create ──> Reshuffle ──> ConvertUnit (parse, standardize, images,
                                                 serialize, write shard + done marker)
                                                   └──> CombineGlobally(statistics)
    finalize: dataset_info.json, features.json, reports, statistics ──> rename into place

This module holds the options, the orchestration, the Beam pipeline and the finalize step;
``convert_units`` the units (plan, run one, done markers) and ``episode_converter`` the
per-episode transform a worker applies.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import threading
import time
from typing import Any

from oxe_pipeline import stats
from oxe_pipeline.convert import staging
from oxe_pipeline.convert.episode import EpisodeConverter
from oxe_pipeline.convert.units import (
    FAILURE_FILE,
    convert_unit,
    load_accumulator,
    load_marker,
    plan_units,
    save_accumulator,
    unit_statistics,
)
from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import EpisodeError, OutputError, SourceError, SpecError
from oxe_pipeline.io import rlds
from standardizers.spec import Standardizer

PLAN_FILE = "plan.json"


@dataclasses.dataclass(frozen=True)
class ConvertOptions:
    """How to convert. image_size / wrist_size: (h, w) targets (defaults: 256x256 / 128x128);
    keep_image_size: keep each mapped camera's source size; align_gripper=False keeps the raw
    gripper value (a debugging option); include_secondary: also write a mapped secondary camera;
    on_bad_episode: "fail" or "skip" (skipped episodes are
    reported in bad_episodes.json and counted); episode_filter=False keeps the episodes a
    standardizer's ``keep_episode_if`` would leave out (e.g. kuka's failed grasps)."""

    image_size: tuple[int, int] | None = None
    wrist_size: tuple[int, int] | None = None
    keep_image_size: bool = False
    include_secondary: bool = False
    max_episodes: int | None = None
    episodes_per_shard: int = 256
    overwrite: bool = False
    align_gripper: bool = True
    on_bad_episode: str = "fail"
    episode_filter: bool = True
    runner: str = "DirectRunner"
    pipeline_args: tuple[str, ...] = ()
    progress: bool = True

    def output_affecting(self) -> dict[str, Any]:
        """The options that change the bytes written (part of the run's fingerprint)."""
        return {
            "image_size": self.image_size,
            "wrist_size": self.wrist_size,
            "keep_image_size": self.keep_image_size,
            "include_secondary": self.include_secondary,
            "max_episodes": self.max_episodes,
            "episodes_per_shard": self.episodes_per_shard,
            "align_gripper": self.align_gripper,
            "on_bad_episode": self.on_bad_episode,
            "episode_filter": self.episode_filter,
        }


def output_layout(
    std: Standardizer, source: rlds.SourceDataset, options: ConvertOptions
) -> schema.StandardLayout:
    """Image sizes per role and proprio dim of the output, from the options and the source."""
    step_specs = source.step_specs()
    sizes = {}
    for role in std.camera_roles(options.include_secondary):
        key = getattr(std.cameras, role)
        size = schema.DEFAULT_IMAGE_SIZES[role]
        if role in ("primary", "secondary") and options.image_size:
            size = tuple(options.image_size)
        if role == "wrist" and options.wrist_size:
            size = tuple(options.wrist_size)
        if options.keep_image_size and key is not None:
            shape = step_specs[key].shape
            size = (int(shape[0]), int(shape[1]))
        sizes[role] = size
    proprio_dim = std.proprio_dim(step_specs, source.episode_specs())
    if proprio_dim is None:  # partial spec (unknown shape): read it off the first episode
        proprio_dim = _peek_proprio_dim(std, source)
    return schema.StandardLayout(sizes, int(proprio_dim), std.action.encoding)


def _peek_proprio_dim(std: Standardizer, source: rlds.SourceDataset) -> int:
    for split in source.splits:
        for episode in rlds.iter_episodes(source, split, limit=1):
            return std.standardize(episode)["proprio"].shape[1]
    raise SourceError(f"source {source.path} holds no episode to read the proprio size from")


def run_fingerprint(
    std: Standardizer,
    source: rlds.SourceDataset,
    layout: schema.StandardLayout,
    options: ConvertOptions,
) -> str:
    """A hash of everything that decides the output bytes: the standardizer's declaration, the
    layout, the output-affecting options, and the source's metadata and shard sizes."""
    source_meta = {}
    for name in ("dataset_info.json", "features.json"):
        source_meta[name] = files.file_sha256(os.path.join(source.path, name))
    shards = {
        split: [(os.path.basename(s.path), os.path.getsize(s.path)) for s in refs]
        for split, refs in source.shards.items()
    }
    payload = {
        "standardizer": repr(std),
        "layout": dataclasses.asdict(layout),
        "options": options.output_affecting(),
        "source": source_meta,
        "shards": shards,
        "schema": schema.SCHEMA_VERSION,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[
        :16
    ]


@dataclasses.dataclass
class ConversionResult:
    """What a finished conversion wrote."""

    path: str
    name: str
    version: str
    episodes: dict[str, int]
    steps: dict[str, int]
    skipped: list[dict]
    resumed_units: int
    seconds: float
    layout: schema.StandardLayout
    warnings: list[dict] = dataclasses.field(default_factory=list)
    num_filtered: dict[str, int] = dataclasses.field(default_factory=dict)  # per split
    filter_field: str | None = None


class _Progress:
    """A progress bar fed by the staging folder (works for any runner that shares the disk)."""

    def __init__(self, staging_dir: str, total: int, already: int, enabled: bool, label: str):
        self.staging_dir = staging_dir
        self.total = total
        self.already = already
        self.enabled = enabled
        self.label = label
        self._stop = threading.Event()
        self._thread = None
        self._bar = None

    def _count(self) -> int:
        n = 0
        for name in os.listdir(self.staging_dir):
            path = os.path.join(self.staging_dir, name)
            try:
                if name.endswith(".done.json"):
                    n += files.read_json(path)["episodes_read"]
                elif name.endswith(".progress"):
                    with open(path) as f:
                        n += int(f.read() or 0)
            except (OSError, ValueError, KeyError):
                continue
        return n

    def __enter__(self):
        if self.enabled:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total,
                initial=self.already,
                desc=self.label,
                unit="ep",
                dynamic_ncols=True,
            )
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        return self

    def _run(self):
        while not self._stop.wait(0.5):
            self._update()

    def _update(self):
        n = min(self._count(), self.total)
        self._bar.n = n
        self._bar.refresh()

    def __exit__(self, *exc):
        if self._bar is not None:
            self._stop.set()
            self._thread.join()
            self._update()
            self._bar.close()


def convert(
    std: Standardizer, source_path: str, data_dir: str, options: ConvertOptions | None = None
) -> ConversionResult:
    """Convert the TFDS dataset at ``source_path`` with ``std`` into ``data_dir/NAME/VERSION``.

    Validates the standardizer against the source's features first; refuses an existing output
    unless ``overwrite``; holds a lock for the whole run; resumes a staging folder left by an
    interrupted run of the same command; publishes atomically. Raises OxeError subclasses with
    messages that name the dataset, split, episode and field."""
    options = options or ConvertOptions()
    if not options.episode_filter and std.keep_episode_if:
        std = dataclasses.replace(std, keep_episode_if=None)
    t0 = time.time()
    source = rlds.open_source(source_path)
    try:
        std.validate_source(source.step_specs(), source.episode_specs())
    except SpecError as exc:
        splits = ", ".join(source.splits)
        raise SpecError(
            f"{exc} [in {source.path}/features.json, so every episode of split(s) {splits}; "
            "checked before any episode is read]"
        ) from None
    version = source.version
    where = staging.paths(data_dir, std.name, version)
    if os.path.exists(where["final"]):
        holds = staging.describe_existing(where["final"])
        if not options.overwrite:
            raise OutputError(
                f"output {where['final']} already exists (it holds {holds}); pass --overwrite to replace it"
            )
        if not staging.holds_conversion_of(where["final"], std.name):
            raise OutputError(
                f"output {where['final']} holds {holds}, not an oxe-pipeline conversion of {std.name}; "
                "not replacing it even with --overwrite (move or remove it yourself)"
            )
    with staging.OutputLock(where["lock"]):
        layout = output_layout(std, source, options)
        units = plan_units(
            source, max_episodes=options.max_episodes, episodes_per_shard=options.episodes_per_shard
        )
        fingerprint = run_fingerprint(std, source, layout, options)
        staging_dir = where["staging"]
        _prepare_staging(staging_dir, fingerprint)
        todo = [
            u
            for u in units
            if load_marker(staging_dir, u.shard_name(std.name), fingerprint) is None
        ]
        total = sum(u.num_episodes for u in units)
        already = total - sum(u.num_episodes for u in todo)
        converter = EpisodeConverter(std, source.path, source.name, layout, options)
        label = f"convert {std.name}"
        with _Progress(staging_dir, total, already, options.progress, label):
            # every unit goes through: finished ones only hand their saved statistics on
            _run_pipeline(converter, units, staging_dir, fingerprint, options)
        markers = [load_marker(staging_dir, u.shard_name(std.name), fingerprint) for u in units]
        missing = [u.shard_name(std.name) for u, m in zip(units, markers, strict=True) if m is None]
        if missing:
            raise OutputError(
                f"{std.name}: the pipeline finished but shards are missing: {', '.join(missing[:5])}"
            )
        result = _finalize(
            std, source, layout, options, units, markers, staging_dir, where, fingerprint
        )
    result.resumed_units = len(units) - len(todo)
    result.seconds = time.time() - t0
    return result


def _prepare_staging(staging_dir: str, fingerprint: str) -> None:
    plan_path = os.path.join(staging_dir, PLAN_FILE)
    if os.path.isdir(staging_dir):
        try:
            previous = files.read_json(plan_path).get("fingerprint")
        except (OSError, ValueError):
            previous = None
        if previous != fingerprint:
            shutil.rmtree(staging_dir)  # left by a run with other settings: nothing to reuse
    os.makedirs(staging_dir, exist_ok=True)
    failure = os.path.join(staging_dir, FAILURE_FILE)
    if os.path.exists(failure):
        os.remove(failure)
    for name in os.listdir(staging_dir):
        if ".tmp-" in name:  # a write cut off by a killed run (we hold the lock: nobody else's)
            os.remove(os.path.join(staging_dir, name))
    files.write_json_atomically(plan_path, {"fingerprint": fingerprint})


def _make_dofn(converter: EpisodeConverter, staging_dir: str, fingerprint: str):
    """The Beam DoFn that runs ``convert_unit`` (built lazily: importing this module does not
    import Beam)."""
    import apache_beam as beam

    class ConvertUnit(beam.DoFn):
        def __init__(self):
            self.converter = converter
            self.staging_dir = staging_dir
            self.fingerprint = fingerprint

        def setup(self):
            self.converter.setup()

        def process(self, unit):
            convert_unit(self.converter, unit, self.staging_dir, self.fingerprint)
            yield unit_statistics(
                self.staging_dir, unit.shard_name(self.converter.std.name), unit.split
            )

    return ConvertUnit()


def _make_combiner():
    import apache_beam as beam

    class CombineStatistics(beam.CombineFn):
        """Merges per-shard statistics accumulators (exact: every value is kept)."""

        def create_accumulator(self):
            return stats.StatsAccumulator()

        def add_input(self, acc, value):
            return acc.merge(value)

        def merge_accumulators(self, accumulators):
            out = stats.StatsAccumulator()
            for acc in accumulators:
                out.merge(acc)
            return out

        def extract_output(self, acc):
            return acc.compact()

    return CombineStatistics()


def _split_stats_path(staging_dir: str, split: str) -> str:
    return os.path.join(staging_dir, f"split-{split}.stats.pkl")


def _write_split_statistics(item, staging_dir: str) -> None:
    split, acc = item
    save_accumulator(_split_stats_path(staging_dir, split), acc)


def _run_pipeline(converter, todo, staging_dir, fingerprint, options) -> None:
    import apache_beam as beam
    from apache_beam.options.pipeline_options import PipelineOptions

    args = [f"--runner={options.runner}", *options.pipeline_args]
    try:
        with beam.Pipeline(options=PipelineOptions(args)) as p:
            (
                p
                | "Units" >> beam.Create(todo)
                | "Spread" >> beam.Reshuffle()
                | "Convert" >> beam.ParDo(_make_dofn(converter, staging_dir, fingerprint))
                | "Statistics" >> beam.CombinePerKey(_make_combiner())
                | "WriteStatistics" >> beam.Map(_write_split_statistics, staging_dir)
            )
    except Exception as exc:
        failure = os.path.join(staging_dir, FAILURE_FILE)
        if os.path.exists(failure):
            rec = files.read_json(failure)
            if rec.get("kind") == "output":
                raise OutputError(rec["reason"]) from None
            raise EpisodeError(
                rec["reason"],
                dataset=rec["dataset"],
                split=rec["split"],
                episode=rec["episode"],
                field=rec["field"],
            ) from None
        if isinstance(exc, EpisodeError | OutputError | SourceError):
            raise
        raise OutputError(
            f"{converter.std.name}: the conversion pipeline failed: {type(exc).__name__}: {exc}"
        ) from exc


def _finalize(
    std, source, layout, options, units, markers, staging_dir, where, fingerprint
) -> ConversionResult:
    split_shards: dict[str, list[tuple[int, int]]] = {}
    skipped: list[dict] = []
    filtered: dict[str, list[str]] = {}
    warnings: list[dict] = []
    episodes: dict[str, int] = {}
    steps: dict[str, int] = {}
    for unit, marker in zip(units, markers, strict=True):
        split_shards.setdefault(unit.split, []).append(
            (marker["num_examples"], marker["num_bytes"])
        )
        episodes[unit.split] = episodes.get(unit.split, 0) + marker["num_examples"]
        steps[unit.split] = steps.get(unit.split, 0) + marker["num_steps"]
        skipped.extend(marker["skipped"])
        filtered.setdefault(unit.split, []).extend(marker.get("filtered", []))
        warnings.extend(marker.get("warnings", []))
    num_filtered = {split: len(v) for split, v in filtered.items() if v}
    empty = [split for split in split_shards if episodes.get(split, 0) == 0]
    if empty:
        split = empty[0]
        lost = []
        if num_filtered.get(split):
            lost.append(
                f"{num_filtered[split]} left out by the filter {std.keep_episode_if} "
                "(--no-episode-filter keeps them)"
            )
        bad = sum(1 for e in skipped if e.get("split") == split)
        if bad:
            lost.append(f"{bad} skipped as bad (see the errors above)")
        raise OutputError(
            f"dataset '{std.name}', split '{split}': no episode is left to write "
            f"({'; '.join(lost) or 'the source split is empty'}"
            + (
                f"; --max-episodes {options.max_episodes} counts source episodes"
                if options.max_episodes
                else ""
            )
            + "); nothing was published"
        )
    features = schema.standard_features(layout)
    cameras = ", ".join(f"{r} <- {getattr(std.cameras, r) or 'padding'}" for r in layout.cameras)
    description = (
        f"{source.name} {source.version} standardized by oxe-pipeline "
        f"(standardizer {std.name} {std.version}, schema {schema.SCHEMA_VERSION}). "
        f"Cameras: {cameras}; "
        f"action: {std.action.encoding}; language: {std.language or 'none'}."
    )
    rlds.write_dataset_metadata(
        staging_dir,
        name=std.name,
        version=source.version,
        features=features,
        split_shards=split_shards,
        description=description,
    )
    conversion = {
        "source_path": os.path.abspath(source.path),
        "source_name": source.name,
        "source_version": source.version,
        "standardizer": std.name,
        "standardizer_version": std.version,
        "action_encoding": std.action.encoding,
        "cameras": {r: getattr(std.cameras, r) for r in layout.cameras},
        "language": std.language,
        "layout": {
            "image_sizes": {r: list(s) for r, s in layout.image_sizes.items()},
            "proprio_dim": layout.proprio_dim,
            "action_dim": layout.action_dim,
        },
        "options": options.output_affecting(),
        "fingerprint": fingerprint,
        "episodes": episodes,
        "steps": steps,
        "num_skipped": len(skipped),
        "episode_filter": std.keep_episode_if,
        "num_filtered": sum(num_filtered.values()),
        "num_filtered_by_split": num_filtered,
        "warnings": warnings,
        "shards": {m["shard"]: m["sha256"] for m in markers},
        "schema_version": schema.SCHEMA_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    files.write_json_atomically(os.path.join(staging_dir, schema.CONVERSION_FILE), conversion)
    if num_filtered:
        files.write_json_atomically(
            os.path.join(staging_dir, schema.FILTERED_EPISODES_FILE),
            {
                "dataset": std.name,
                "field": std.keep_episode_if,
                "num_filtered": sum(num_filtered.values()),
                "episodes": {split: v for split, v in filtered.items() if v},
            },
        )
    if skipped:
        files.write_json_atomically(
            os.path.join(staging_dir, schema.BAD_EPISODES_FILE),
            {"dataset": std.name, "num_skipped": len(skipped), "episodes": skipped},
        )
    per_split = {}
    for split in split_shards:
        path = _split_stats_path(staging_dir, split)
        per_split[split] = (
            load_accumulator(path) if os.path.exists(path) else stats.StatsAccumulator()
        )
    doc = stats.statistics_document(per_split, staging_dir)
    known = {
        m["shard"]: {
            "size": m["num_bytes"],
            "mtime": os.stat(os.path.join(staging_dir, m["shard"])).st_mtime_ns,
            "sha256": m["sha256"],
        }
        for m in markers
    }
    content, table = stats.dataset_fingerprint(staging_dir, known)
    stats.write_statistics(staging_dir, doc, content, table)
    for name in os.listdir(staging_dir):
        if (
            name.endswith((".done.json", ".progress", ".stats.pkl"))
            or name == PLAN_FILE
            or ".tmp-" in name
        ):
            os.remove(os.path.join(staging_dir, name))
    staging.publish(staging_dir, where["final"], overwrite=options.overwrite)
    return ConversionResult(
        where["final"],
        std.name,
        source.version,
        episodes,
        steps,
        skipped,
        0,
        0.0,
        layout,
        warnings,
        num_filtered,
        std.keep_episode_if,
    )
