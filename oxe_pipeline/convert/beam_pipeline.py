"""The Apache Beam pipeline of a conversion: every unit through ``convert_unit`` on the workers,
their statistics merged per split into the staging folder; a worker's failure comes back as the
error it reported. Beam is imported only when a pipeline is built or run.

The pipeline keeps to the transforms every Beam runner executes (the DirectRunner, Dask,
Dataflow, Flink, Spark): Create, Reshuffle, ParDo, GroupByKey and Map. The statistics are merged
in a Map after a GroupByKey, in the plan's shard order, rather than by a CombineFn, so that the
merge order, and with it every byte of the statistics, does not depend on the runner."""

from __future__ import annotations

import importlib.util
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
from oxe_pipeline.core.errors import EpisodeError, OutputError, OxeError

# Runners Beam knows only by their full class path, under the short name users type
RUNNER_PATHS = {"DaskRunner": "apache_beam.runners.dask.dask_runner.DaskRunner"}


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

    args = runner_args(options, len(units))
    pipeline = None
    try:
        pipeline = beam.Pipeline(options=PipelineOptions(args))
        with pipeline:
            (
                pipeline
                | "Units" >> beam.Create(units)
                | "Spread" >> beam.Reshuffle()
                | "Convert" >> beam.ParDo(_make_dofn(converter, staging_dir, fingerprint))
                | "BySplit" >> beam.GroupByKey()
                | "WriteStatistics" >> beam.Map(_write_split_statistics, staging_dir)
            )
    except Exception as exc:
        _raise_reported_failure(staging_dir)
        if isinstance(exc, OxeError):
            raise
        raise OutputError(
            f"{converter.std.name}: the conversion pipeline failed ({options.runner}): "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    finally:
        _release_runner(getattr(pipeline, "result", None))


def runner_args(options: ConvertOptions, num_units: int) -> list[str]:
    """The Beam arguments of a run: ``--runner`` (a short name Beam does not register, such as
    DaskRunner, as its class path) and the options' pass-through arguments.

    On Dask each unit gets its own partition unless the arguments set a partitioning: the
    DaskRunner turns Create into a dask.bag of 128 elements per partition and Reshuffle into
    nothing, which would leave a whole conversion to one worker."""
    runner = RUNNER_PATHS.get(options.runner, options.runner)
    args = [f"--runner={runner}", *options.pipeline_args]
    if runner == RUNNER_PATHS["DaskRunner"]:
        _check_dask_installed()
        partitioned = any(
            a.startswith(("--dask_npartitions", "--dask_partition_size")) for a in args
        )
        if not partitioned:
            args.append(f"--dask_npartitions={max(1, num_units)}")
    return args


def _check_dask_installed() -> None:
    missing = [m for m in ("dask", "distributed") if importlib.util.find_spec(m) is None]
    if missing:
        raise OutputError(
            f"--runner DaskRunner needs the {' and '.join(missing)} package(s): "
            "pip install 'apache-beam[dask]'"
        )


def _release_runner(result) -> None:
    """Close what a run leaves open: the DaskRunner's result holds a connected dask.distributed
    Client (and its futures), which Beam never closes."""
    client = getattr(result, "client", None)
    if client is None:
        return
    try:
        client.cancel(list(getattr(result, "futures", None) or []))
    finally:
        client.close()


def _raise_reported_failure(staging_dir: str) -> None:
    """Raise the error a worker wrote into the failure file, if there is one."""
    failure = files.join(staging_dir, FAILURE_FILE)
    if not files.exists(failure):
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
        """Unit in -> (split, (shard index, statistics accumulator)) out, after writing the
        unit's shard."""

        def __init__(self):
            self.converter = converter
            self.staging_dir = staging_dir
            self.fingerprint = fingerprint

        def setup(self):
            self.converter.setup()

        def process(self, unit):
            convert_unit(self.converter, unit, self.staging_dir, self.fingerprint)
            split, acc = unit_statistics(
                self.staging_dir, unit.shard_name(self.converter.std.name), unit.split
            )
            yield split, (unit.out_index, acc)

    return ConvertUnit()


def merge_in_shard_order(indexed: Sequence[tuple[int, stats.StatsAccumulator]]):
    """One split's (shard index, accumulator) pairs merged in shard order (exact: every value
    is kept), whatever order the runner delivered them in."""
    merged = stats.StatsAccumulator()
    for _, acc in sorted(indexed, key=lambda item: item[0]):
        merged.merge(acc)
    return merged.compact()


def _write_split_statistics(item, staging_dir: str) -> None:
    split, indexed = item
    save_accumulator(split_stats_path(staging_dir, split), merge_in_shard_order(list(indexed)))
