"""The last step of a conversion, once every unit has its done marker: sum the markers, refuse a
split left empty, write the dataset's metadata, conversion record, reports and statistics into
the staging folder, remove the working files and rename the folder into place.

The files are written in this order on purpose: the statistics' content fingerprint reads the
dataset metadata and the conversion record."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

from oxe_pipeline import stats
from oxe_pipeline.convert import staging
from oxe_pipeline.convert.options import ConvertOptions
from oxe_pipeline.convert.units import WorkUnit, load_accumulator, split_stats_path
from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OutputError
from oxe_pipeline.io import rlds
from standardizers.spec import Standardizer


@dataclasses.dataclass(frozen=True)
class FinishedRun:
    """A run whose units all finished: the units with their done markers (in plan order), and
    what the run was (standardizer, source, layout, options, fingerprint, folders)."""

    std: Standardizer
    source: rlds.SourceDataset
    layout: schema.StandardLayout
    options: ConvertOptions
    units: Sequence[WorkUnit]
    markers: Sequence[dict[str, Any]]
    staging_dir: str
    final: str
    fingerprint: str


@dataclasses.dataclass
class Tally:
    """The done markers summed per split: shard sizes, episode and step counts, and the skipped,
    filtered and warned-about episodes."""

    split_shards: dict[str, list[tuple[int, int]]] = dataclasses.field(default_factory=dict)
    episodes: dict[str, int] = dataclasses.field(default_factory=dict)
    steps: dict[str, int] = dataclasses.field(default_factory=dict)
    skipped: list[dict] = dataclasses.field(default_factory=list)
    filtered: dict[str, list[str]] = dataclasses.field(default_factory=dict)
    warnings: list[dict] = dataclasses.field(default_factory=list)

    @property
    def num_filtered(self) -> dict[str, int]:
        """Split -> episodes the filter left out, for the splits where it left any out."""
        return {split: len(v) for split, v in self.filtered.items() if v}


def finalize(run: FinishedRun) -> Tally:
    """Write the finished run's metadata, record, reports and statistics and publish it under
    ``run.final``. Out: the markers' tally. Raises OutputError when a split has no episode."""
    tally = collect(run.units, run.markers)
    refuse_empty_split(run, tally)
    write_metadata(run, tally)
    write_conversion_record(run, tally)
    write_reports(run, tally)
    write_record_index(run)
    write_statistics(run, tally)
    staging.remove_working_files(run.staging_dir)
    staging.publish(run.staging_dir, run.final, overwrite=run.options.overwrite)
    return tally


def collect(units: Sequence[WorkUnit], markers: Sequence[dict[str, Any]]) -> Tally:
    """Sum the units' done markers (in plan order) per split."""
    tally = Tally()
    for unit, marker in zip(units, markers, strict=True):
        tally.split_shards.setdefault(unit.split, []).append(
            (marker["num_examples"], marker["num_bytes"])
        )
        tally.episodes[unit.split] = tally.episodes.get(unit.split, 0) + marker["num_examples"]
        tally.steps[unit.split] = tally.steps.get(unit.split, 0) + marker["num_steps"]
        tally.skipped.extend(marker["skipped"])
        tally.filtered.setdefault(unit.split, []).extend(marker.get("filtered", []))
        tally.warnings.extend(marker.get("warnings", []))
    return tally


def refuse_empty_split(run: FinishedRun, tally: Tally) -> None:
    """Raise OutputError, saying where its episodes went, for the first split left empty."""
    empty = [split for split in tally.split_shards if tally.episodes.get(split, 0) == 0]
    if not empty:
        return
    split = empty[0]
    num_filtered = tally.num_filtered
    lost = []
    if num_filtered.get(split):
        lost.append(
            f"{num_filtered[split]} left out by the filter {run.std.keep_episode_if} "
            "(--no-episode-filter keeps them)"
        )
    bad = sum(1 for e in tally.skipped if e.get("split") == split)
    if bad:
        lost.append(f"{bad} skipped as bad (see the errors above)")
    max_episodes = run.options.max_episodes
    raise OutputError(
        f"dataset '{run.std.name}', split '{split}': no episode is left to write "
        f"({'; '.join(lost) or 'the source split is empty'}"
        + (f"; --max-episodes {max_episodes} counts source episodes" if max_episodes else "")
        + "); nothing was published"
    )


def write_metadata(run: FinishedRun, tally: Tally) -> None:
    """Write dataset_info.json and features.json (TFDS's own) for the staged shards."""
    std, source, layout = run.std, run.source, run.layout
    cameras = ", ".join(f"{r} <- {getattr(std.cameras, r) or 'padding'}" for r in layout.cameras)
    description = (
        f"{source.name} {source.version} standardized by oxe-pipeline "
        f"(standardizer {std.name} {std.version}, schema {schema.SCHEMA_VERSION}). "
        f"Cameras: {cameras}; "
        f"action: {std.action.encoding}; language: {std.language or 'none'}."
    )
    rlds.write_dataset_metadata(
        run.staging_dir,
        name=std.name,
        version=source.version,
        features=schema.standard_features(layout),
        split_shards=tally.split_shards,
        description=description,
    )


def write_conversion_record(run: FinishedRun, tally: Tally) -> None:
    """Write the conversion record (schema.CONVERSION_FILE): source, standardizer, layout,
    options, fingerprint, counts, warnings and every shard's sha256."""
    std, source, layout = run.std, run.source, run.layout
    num_filtered = tally.num_filtered
    conversion = {
        "source_path": files.absolute(source.path),
        "source_name": source.name,
        "source_version": source.version,
        "standardizer": std.name,
        "standardizer_version": std.version,
        "action_encoding": std.action.encoding,
        "cameras": {r: getattr(std.cameras, r) for r in layout.cameras},
        "language": std.language,
        # where the proprio holds the end-effector pose (oxe qa's action-motion check reads it
        # for standardizers the registry does not know, e.g. user spec files)
        "motion": std.motion.as_json() if std.motion else None,
        "layout": {
            "image_sizes": {r: list(s) for r, s in layout.image_sizes.items()},
            "proprio_dim": layout.proprio_dim,
            "action_dim": layout.action_dim,
        },
        "options": run.options.output_affecting(),
        "fingerprint": run.fingerprint,
        "episodes": tally.episodes,
        "steps": tally.steps,
        "num_skipped": len(tally.skipped),
        "episode_filter": std.keep_episode_if,
        "num_filtered": sum(num_filtered.values()),
        "num_filtered_by_split": num_filtered,
        "warnings": tally.warnings,
        "shards": {m["shard"]: m["sha256"] for m in run.markers},
        "schema_version": schema.SCHEMA_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    files.write_json_atomically(files.join(run.staging_dir, schema.CONVERSION_FILE), conversion)


def write_reports(run: FinishedRun, tally: Tally) -> None:
    """Write the filtered-episode and bad-episode reports, each only when it lists an episode."""
    num_filtered = tally.num_filtered
    if num_filtered:
        files.write_json_atomically(
            files.join(run.staging_dir, schema.FILTERED_EPISODES_FILE),
            {
                "dataset": run.std.name,
                "field": run.std.keep_episode_if,
                "num_filtered": sum(num_filtered.values()),
                "episodes": {split: v for split, v in tally.filtered.items() if v},
            },
        )
    if tally.skipped:
        files.write_json_atomically(
            files.join(run.staging_dir, schema.BAD_EPISODES_FILE),
            {"dataset": run.std.name, "num_skipped": len(tally.skipped), "episodes": tally.skipped},
        )


def write_record_index(run: FinishedRun) -> None:
    """Write the record index (schema.RECORD_INDEX_FILE): every shard's record offsets and
    lengths, so a reader reaches any episode with one ranged read and never scans a shard."""
    index = {
        m["shard"]: {"num_bytes": m["num_bytes"], "records": m["record_offsets"]}
        for m in run.markers
        if "record_offsets" in m
    }
    files.write_json_atomically(files.join(run.staging_dir, schema.RECORD_INDEX_FILE), index)


def write_statistics(run: FinishedRun, tally: Tally) -> None:
    """Write the dataset statistics from the per-split accumulators the pipeline left, with the
    content fingerprint (the shards' sha256 come from their markers, not re-hashed)."""
    staging_dir = run.staging_dir
    per_split = {}
    for split in tally.split_shards:
        path = split_stats_path(staging_dir, split)
        per_split[split] = (
            load_accumulator(path) if files.exists(path) else stats.StatsAccumulator()
        )
    doc = stats.statistics_document(per_split, staging_dir)
    known = {
        m["shard"]: {
            "size": m["num_bytes"],
            "mtime": files.change_token(files.join(staging_dir, m["shard"])),
            "sha256": m["sha256"],
        }
        for m in run.markers
    }
    content, table = stats.dataset_fingerprint(staging_dir, known)
    stats.write_statistics(staging_dir, doc, content, table)
