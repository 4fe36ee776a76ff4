"""The Apache Beam pipeline of a conversion: every unit through ``convert_unit`` on the workers,
their statistics merged per split into the staging folder; a worker's failure comes back as the
error it reported. Beam is imported only when a pipeline is built or run."""

from __future__ import annotations

import os
from collections.abc import Sequence

from oxe_pipeline import stats
from oxe_pipeline.convert.episode import EpisodeConverter
from oxe_pipeline.convert.options import ConvertOptions
from oxe_pipeline.convert.staging import FAILURE_FILE
from oxe_pipeline.convert.units import (
    WorkUnit,
    convert_unit,
    save_accumulator,
    split_stats_path,
    unit_statistics,
)
from oxe_pipeline.core import files
from oxe_pipeline.core.errors import EpisodeError, OutputError, SourceError


def run_pipeline(
    converter: EpisodeConverter,
    units: Sequence[WorkUnit],
    staging_dir: str,
    fingerprint: str,
    options: ConvertOptions,
) -> None:
    """Run every unit (finished ones only hand their saved statistics on) with the options' Beam
    runner, leaving shards, done markers and per-split statistics in ``staging_dir``.

    Raises the EpisodeError or OutputError a worker reported in the failure file, else an
    OutputError naming the pipeline's own failure."""
    import apache_beam as beam
    from apache_beam.options.pipeline_options import PipelineOptions

    args = [f"--runner={options.runner}", *options.pipeline_args]
    try:
        with beam.Pipeline(options=PipelineOptions(args)) as p:
            (
                p
                | "Units" >> beam.Create(units)
                | "Spread" >> beam.Reshuffle()
                | "Convert" >> beam.ParDo(_make_dofn(converter, staging_dir, fingerprint))
                | "Statistics" >> beam.CombinePerKey(_make_combiner())
                | "WriteStatistics" >> beam.Map(_write_split_statistics, staging_dir)
            )
    except Exception as exc:
        _raise_reported_failure(staging_dir)
        if isinstance(exc, EpisodeError | OutputError | SourceError):
            raise
        raise OutputError(
            f"{converter.std.name}: the conversion pipeline failed: {type(exc).__name__}: {exc}"
        ) from exc


def _raise_reported_failure(staging_dir: str) -> None:
    """Raise the error a worker wrote into the failure file, if there is one."""
    failure = os.path.join(staging_dir, FAILURE_FILE)
    if not os.path.exists(failure):
        return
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


def _make_dofn(converter: EpisodeConverter, staging_dir: str, fingerprint: str):
    """The Beam DoFn that runs ``convert_unit`` (built lazily: importing this module does not
    import Beam)."""
    import apache_beam as beam

    class ConvertUnit(beam.DoFn):
        """Unit in -> (split, statistics accumulator) out, after writing the unit's shard."""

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
    """The Beam CombineFn that merges statistics accumulators (built lazily, like the DoFn)."""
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


def _write_split_statistics(item, staging_dir: str) -> None:
    split, acc = item
    save_accumulator(split_stats_path(staging_dir, split), acc)
