"""The Apache Beam pipeline of a conversion: every unit through ``convert_unit`` on the workers,
their statistics merged per split into the staging folder; a worker's failure comes back as the
error it reported. Beam is imported only when a pipeline is built or run.

The pipeline keeps to the transforms every Beam runner executes (the DirectRunner, Dask,
Dataflow, Flink, Spark): Create, Reshuffle and ParDo:
``Create(pieces) -> Reshuffle -> ParDo(convert a piece)``. Its elements are pieces of units
(``convert.pieces``): with several workers and few units a unit is split into pieces of about
PIECE_EPISODES episodes, so that a few units still spread evenly, and its shard is assembled
from their parts by the worker of the piece that finished last (no GroupByKey: its shuffle cost
the DaskRunner more tasks than the conversion's own); otherwise a piece is a whole unit. Each
unit's statistics are saved by its worker and merged per split, in the plan's shard order, by
the launching process once the pipeline is done (rather than by a CombineFn), so that the merge
order, and with it every byte of the statistics, does not depend on the runner."""

from __future__ import annotations

from collections.abc import Sequence

from oxe_pipeline import stats
from oxe_pipeline.convert.episode import EpisodeConverter
from oxe_pipeline.convert.local_workers import run_on_local_workers
from oxe_pipeline.convert.options import ConvertOptions
from oxe_pipeline.convert.pieces import (
    PIECE_EPISODES,
    SPLIT_BELOW_UNITS,
    WorkPiece,
    assemble_remaining,
    convert_piece,
    plan_pieces,
    release_claims,
)
from oxe_pipeline.convert.staging import FAILURE_FILE
from oxe_pipeline.convert.units import (
    WorkUnit,
    save_accumulator,
    split_stats_path,
    unit_statistics,
)
from oxe_pipeline.core import beam_runner, files
from oxe_pipeline.core.errors import EpisodeError, OutputError, OxeError


def run_pipeline(
    converter: EpisodeConverter,
    units: Sequence[WorkUnit],
    staging_dir: str,
    fingerprint: str,
    options: ConvertOptions,
) -> None:
    """Run every unit (finished ones only hand their saved statistics on) with the options' Beam
    runner (or, with ``workers`` > 1, on this machine's processes: ``local_workers``), leaving shards, done markers and per-split statistics in ``staging_dir``. With
    several workers and a local staging folder a unit runs as pieces (``convert.pieces``).

    Raises the EpisodeError or OutputError a worker reported in the failure file, else an
    OutputError naming the pipeline's own failure."""
    name = converter.std.name
    pieces = plan_pieces(units, _piece_episodes(options, len(units), staging_dir))
    release_claims(name, pieces, staging_dir)
    pipeline = None
    try:
        if options.workers > 1:  # this machine's processes (local_workers says why)
            run_on_local_workers(converter, pieces, staging_dir, fingerprint, options.workers)
        else:
            import apache_beam as beam  # only here: --workers needs no Beam
            from apache_beam.options.pipeline_options import PipelineOptions

            args = beam_runner.runner_args(options.runner, options.pipeline_args, len(pieces))
            pipeline = beam.Pipeline(options=PipelineOptions(args))
            with pipeline:
                (
                    pipeline
                    | "Pieces" >> beam.Create(pieces)
                    | "Spread" >> beam.Reshuffle()
                    | "Convert" >> beam.ParDo(_convert_dofn(converter, staging_dir, fingerprint))
                )
        assemble_remaining(name, pieces, staging_dir, fingerprint)
    except Exception as exc:
        _raise_reported_failure(staging_dir)
        if isinstance(exc, OxeError):
            raise
        raise OutputError(
            f"{converter.std.name}: the conversion pipeline failed ({options.runner}): "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    finally:
        beam_runner.release_runner(getattr(pipeline, "result", None))
    write_split_statistics(converter.std.name, units, staging_dir)


def _piece_episodes(options: ConvertOptions, num_units: int, staging_dir: str) -> int | None:
    """Episodes per piece for this run, None to run units whole: units are split only where a
    runner has several workers to share few units (under SPLIT_BELOW_UNITS; more spread by
    themselves, and every piece costs the runner a task) and the staging folder is local (parts
    on an object store would cost a round trip more each)."""
    if num_units >= SPLIT_BELOW_UNITS or files.is_url(staging_dir):
        return None
    return PIECE_EPISODES if _several_workers(options) else None


def _several_workers(options: ConvertOptions) -> bool:
    """Whether the runner may run several pieces at once: any runner but the DirectRunner with
    one worker (its default), where pieces would only add the assembly of their parts."""
    from apache_beam.options.pipeline_options import DirectOptions, PipelineOptions

    if options.workers > 1:
        return True
    if beam_runner.RUNNER_PATHS.get(options.runner, options.runner) not in (
        "DirectRunner",
        "direct",
    ):
        return True
    workers = PipelineOptions(list(options.pipeline_args)).view_as(DirectOptions)
    return workers.direct_num_workers != 1  # 0: one per CPU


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


def _convert_dofn(converter: EpisodeConverter, staging_dir: str, fingerprint: str):
    """The Beam DoFn that runs ``convert_piece`` (built lazily: importing this module does not
    import Beam)."""
    import apache_beam as beam

    class ConvertPiece(beam.DoFn):
        """Piece in, nothing out: writes the piece's part (or its unit's shard), and its unit's
        shard when it is the unit's last piece to finish."""

        def __init__(self):
            self.converter = converter
            self.staging_dir = staging_dir
            self.fingerprint = fingerprint

        def setup(self):
            self.converter.setup()

        def process(self, piece: WorkPiece):
            convert_piece(self.converter, piece, self.staging_dir, self.fingerprint)
            return ()

    return ConvertPiece()


def merge_in_shard_order(indexed: Sequence[tuple[int, stats.StatsAccumulator]]):
    """One split's (shard index, accumulator) pairs merged in shard order (exact: every value
    is kept), whatever order the runner delivered them in."""
    merged = stats.StatsAccumulator()
    for _, acc in sorted(indexed, key=lambda item: item[0]):
        merged.merge(acc)
    return merged.compact()


def write_split_statistics(dataset: str, units: Sequence[WorkUnit], staging_dir: str) -> None:
    """Each split's statistics: its units' accumulators (saved by the workers) merged in shard
    order, by the launching process once the pipeline is done, so the bytes do not depend on
    the runner or on the order it finished units in."""
    by_split: dict[str, list[tuple[int, stats.StatsAccumulator]]] = {}
    for unit in units:
        _, acc = unit_statistics(staging_dir, unit.shard_name(dataset), unit.split)
        by_split.setdefault(unit.split, []).append((unit.out_index, acc))
    for split, indexed in by_split.items():
        save_accumulator(split_stats_path(staging_dir, split), merge_in_shard_order(indexed))
