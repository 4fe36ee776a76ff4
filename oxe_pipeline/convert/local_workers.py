"""Every core of one machine without knowing Beam's options: ``--workers N`` runs the
conversion's pieces (the elements the Beam pipeline would hand its workers, ``convert.pieces``)
on N processes forked from this one, each calling ``convert_piece`` as the pipeline's DoFn does,
so the bytes are the same as any runner's.

Why not a Beam runner: measured on 800 generated fractal20220817_data episodes (2 cores, whole
commands, start-up included, docs/storage_and_workers.md), the DirectRunner's
``--direct_running_mode=multi_processing --direct_num_workers=2`` gave 1.23x one worker and a
local dask.distributed cluster of 2 started for the run about 1.2x (its start and its workers'
first imports cost as much as the second core saves on a 15-second job); forked workers start
with this process's imports in milliseconds. For a cluster of machines, use ``--runner``.
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Sequence

from oxe_pipeline.convert.episode import EpisodeConverter
from oxe_pipeline.convert.options import ConvertOptions
from oxe_pipeline.convert.pieces import WorkPiece, convert_piece
from oxe_pipeline.core.errors import OutputError
from oxe_pipeline.core.local_pool import forked_pool

_CONVERTER: list[EpisodeConverter] = []  # a worker's converter, set up once


def check_workers(options: ConvertOptions) -> None:
    """``workers`` > 1 runs on this machine's own processes: it takes the default runner only."""
    if options.workers > 1 and options.runner not in ("DirectRunner", "direct"):
        raise OutputError(
            f"--workers {options.workers} runs the conversion on this machine's processes; it "
            f"does not combine with --runner {options.runner} (give that runner its own "
            "worker options)"
        )


def _start_worker(converter: EpisodeConverter) -> None:
    converter.setup()
    _CONVERTER[:] = [converter]


def _convert(piece: WorkPiece, staging_dir: str, fingerprint: str) -> None:
    convert_piece(_CONVERTER[0], piece, staging_dir, fingerprint)


def run_on_local_workers(
    converter: EpisodeConverter,
    pieces: Sequence[WorkPiece],
    staging_dir: str,
    fingerprint: str,
    workers: int,
) -> None:
    """Convert every piece on ``workers`` forked processes; the first failure stops the rest
    (pieces not started are cancelled) and is raised, as a Beam runner raises a worker's."""
    with forked_pool(workers, _start_worker, (converter,)) as pool:
        futures = [pool.submit(_convert, p, staging_dir, fingerprint) for p in pieces]
        try:
            for future in concurrent.futures.as_completed(futures):
                future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise
