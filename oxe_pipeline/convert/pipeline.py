"""`oxe convert`: one raw RLDS dataset -> the standard schema, as an Apache Beam pipeline.

The work is planned up front as *units*: a run of at most ``episodes_per_shard`` consecutive
episodes of one source shard, which becomes exactly one output shard. Because the plan is fixed
before anything runs, shard names (``-00003-of-00008``) are known, any runner can execute units
in any order, a rerun skips units already finished, and the result is the same byte for byte.

    plan_units ──> plan_pieces ──> beam.Create ──> Reshuffle ──> ConvertPiece (parse,
        standardize, images, serialize, stream the records into the shard or the piece's part,
        done marker; the last piece of a unit to finish assembles the unit's shard)
    statistics of each split merged in shard order; finalize: dataset_info.json, features.json,
    reports, statistics ──> rename into place

This module holds the orchestration, ``convert``; the steps live beside it: ``options`` (the
options, output layout and run fingerprint), ``units`` (plan, run one, done markers),
``pieces`` (a unit split for several workers, and its shard assembled), ``episode`` (the
per-episode transform a worker applies), ``beam_pipeline`` (the Beam pipeline), ``progress``
(the progress bar), ``staging`` (lock, staging folder, publish) and ``finalize``.
"""

from __future__ import annotations

import dataclasses
import time

from oxe_pipeline.convert import staging
from oxe_pipeline.convert.beam_pipeline import run_pipeline
from oxe_pipeline.convert.episode import EpisodeConverter
from oxe_pipeline.convert.finalize import FinishedRun, finalize
from oxe_pipeline.convert.local_workers import check_workers
from oxe_pipeline.convert.options import ConvertOptions, output_layout, run_fingerprint
from oxe_pipeline.convert.progress import StagingProgress
from oxe_pipeline.convert.units import WorkUnit, load_marker, plan_units
from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OutputError, SpecError
from oxe_pipeline.io import lerobot_source, rlds
from standardizers.spec import Standardizer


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


def convert(
    std: Standardizer, source_path: str, data_dir: str, options: ConvertOptions | None = None
) -> ConversionResult:
    """Convert the TFDS dataset at ``source_path`` with ``std`` into ``data_dir/NAME/VERSION``.

    Validates the standardizer against the source's features first; refuses an existing output
    unless ``overwrite``; holds a lock for the whole run; resumes a staging folder left by an
    interrupted run of the same command; publishes atomically. Raises OxeError subclasses with
    messages that name the dataset, split, episode and field."""
    options = options or ConvertOptions()
    check_workers(options)
    if not options.episode_filter and std.keep_episode_if:
        std = dataclasses.replace(std, keep_episode_if=None)
    t0 = time.time()
    source = _open_validated_source(std, source_path, data_dir)
    where = staging.paths(data_dir, std.name, source.version)
    _check_existing_output(where["final"], std.name, options.overwrite)
    with staging.OutputLock(where["lock"]):
        layout = output_layout(std, source, options)
        units = plan_units(
            source, max_episodes=options.max_episodes, episodes_per_shard=options.episodes_per_shard
        )
        fingerprint = run_fingerprint(std, source, layout, options)
        staging_dir = where["staging"]
        staging.prepare(staging_dir, fingerprint)
        converter = EpisodeConverter(
            std, source.path, source.name, layout, options, source_features=source.features
        )
        resumed_units = _run_units(converter, units, staging_dir, fingerprint)
        markers = _finished_markers(std.name, units, staging_dir, fingerprint)
        run = FinishedRun(
            std=std,
            source=source,
            layout=layout,
            options=options,
            units=units,
            markers=markers,
            staging_dir=staging_dir,
            final=where["final"],
            fingerprint=fingerprint,
        )
        tally = finalize(run)
    return ConversionResult(
        path=where["final"],
        name=std.name,
        version=source.version,
        episodes=tally.episodes,
        steps=tally.steps,
        skipped=tally.skipped,
        resumed_units=resumed_units,
        seconds=time.time() - t0,
        layout=layout,
        warnings=tally.warnings,
        num_filtered=tally.num_filtered,
        filter_field=std.keep_episode_if,
    )


def _open_validated_source(
    std: Standardizer, source_path: str, data_dir: str
) -> rlds.SourceDataset:
    """Open the source (a LeRobot dataset is laid out as RLDS under ``data_dir`` first) and
    check ``std`` against its features (SpecError names where)."""
    lerobot_root = lerobot_source.resolve(source_path)
    if lerobot_root is not None:
        source_path = lerobot_source.prepare(lerobot_root, data_dir, std.version)
    source = rlds.open_source(source_path)
    try:
        std.validate_source(source.step_specs(), source.episode_specs())
    except SpecError as exc:
        splits = ", ".join(source.splits)
        raise SpecError(
            f"{exc} [in {source.path}/features.json, so every episode of split(s) {splits}; "
            "checked before any episode is read]"
        ) from None
    return source


def _check_existing_output(final: str, name: str, overwrite: bool) -> None:
    """Refuse an existing output, unless ``overwrite`` and it is a conversion of ``name``."""
    if not staging.output_exists(final):
        return
    holds = staging.describe_existing(final)
    if not overwrite:
        raise OutputError(
            f"output {final} already exists (it holds {holds}); pass --overwrite to replace it"
        )
    if not staging.holds_conversion_of(final, name):
        raise OutputError(
            f"output {final} holds {holds}, not an oxe-pipeline conversion of {name}; "
            "not replacing it even with --overwrite (move or remove it yourself)"
        )


def _run_units(
    converter: EpisodeConverter, units: list[WorkUnit], staging_dir: str, fingerprint: str
) -> int:
    """Run the pipeline over every unit with a progress bar; out: how many units an earlier run
    had already finished (those only hand their saved statistics on)."""
    name, options = converter.std.name, converter.options
    todo = [u for u in units if load_marker(staging_dir, u.shard_name(name), fingerprint) is None]
    total = sum(u.num_episodes for u in units)
    already = total - sum(u.num_episodes for u in todo)
    with StagingProgress(staging_dir, total, already, options.progress, f"convert {name}"):
        run_pipeline(converter, units, staging_dir, fingerprint, options)
    return len(units) - len(todo)


def _finished_markers(
    name: str, units: list[WorkUnit], staging_dir: str, fingerprint: str
) -> list[dict]:
    """The done marker of every unit, in plan order; OutputError if any is missing."""
    files.forget_listings(staging_dir)  # the workers wrote them after this process last looked
    markers = [load_marker(staging_dir, u.shard_name(name), fingerprint) for u in units]
    missing = [u.shard_name(name) for u, m in zip(units, markers, strict=True) if m is None]
    if missing:
        raise OutputError(
            f"{name}: the pipeline finished but shards are missing: {', '.join(missing[:5])}"
        )
    return markers
