"""Every core of one machine without knowing Beam's options: ``--workers N`` runs the
conversion on Beam's DaskRunner against a dask.distributed cluster of N single-threaded worker
processes started on 127.0.0.1 for the run (and closed after it), rather than the
DirectRunner's multi-processing mode (measured in bench_convert: 2 Dask workers 1.87x one
worker, the DirectRunner's 2 processes 1.23x)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
from collections.abc import Iterator

from oxe_pipeline.convert.options import ConvertOptions
from oxe_pipeline.core.errors import OutputError

START_TIMEOUT_S = 60


@contextlib.contextmanager
def local_cluster(workers: int) -> Iterator[str]:
    """A dask.distributed cluster of ``workers`` single-threaded processes on 127.0.0.1, with
    Dask's worker profiler off (it costs a worker about 20% of its CPU) and no dashboard; yields
    its scheduler's address and closes it after the block."""
    import dask
    import distributed

    # the workers inherit the environment (and the project's path) of this process
    os.environ.setdefault("DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED", "False")
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = distributed.LocalCluster(
            n_workers=workers,
            processes=True,
            threads_per_worker=1,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
            timeout=START_TIMEOUT_S,
        )
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close(timeout=30)


def on_local_cluster(options: ConvertOptions, address: str) -> ConvertOptions:
    """The options of a run on the local cluster at ``address`` (the DaskRunner, connected)."""
    return dataclasses.replace(
        options,
        runner="DaskRunner",
        workers=1,
        pipeline_args=(*options.pipeline_args, f"--dask_client_address={address}"),
    )


def check_workers(options: ConvertOptions) -> None:
    """``workers`` > 1 starts its own cluster: it takes the default runner only."""
    if options.workers > 1 and options.runner not in ("DirectRunner", "direct"):
        raise OutputError(
            f"--workers {options.workers} starts a local Dask cluster for the run; it does not "
            f"combine with --runner {options.runner} (give that runner its own worker options)"
        )
