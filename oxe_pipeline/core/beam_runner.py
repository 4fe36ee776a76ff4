"""The Beam runner of a pipeline as the user names it (``--runner NAME`` plus Beam's own
pass-through options), shared by `oxe convert`'s pipeline and `oxe qa`'s: the short
names Beam does not register, the DaskRunner's partitioning and client, and the project's own
error out of what a runner raised. Beam is not imported here."""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence

from oxe_pipeline.core.errors import OutputError, OxeError

# Runners Beam knows only by their full class path, under the short name users type
RUNNER_PATHS = {"DaskRunner": "apache_beam.runners.dask.dask_runner.DaskRunner"}


def runner_args(
    runner: str,
    pipeline_args: Sequence[str],
    num_elements: int,
    partitions_per_worker: int | None = None,
) -> list[str]:
    """The Beam arguments of a run: ``--runner`` (a short name Beam does not register, such as
    DaskRunner, as its class path) and the pass-through arguments.

    On Dask each of the ``num_elements`` created elements gets its own partition unless the
    arguments set a partitioning: the DaskRunner turns Create into a dask.bag of 128 elements
    per partition and Reshuffle into nothing, which would leave the whole run to one worker.
    ``partitions_per_worker``: at most that many partitions per worker of the cluster instead
    (a pipeline with GroupByKey: each dask.bag shuffle costs tasks per pair of partitions)."""
    path = RUNNER_PATHS.get(runner, runner)
    args = [f"--runner={path}", *pipeline_args]
    if path == RUNNER_PATHS["DaskRunner"]:
        check_dask_installed()
        partitioned = any(
            a.startswith(("--dask_npartitions", "--dask_partition_size")) for a in args
        )
        if not partitioned:
            n = max(1, num_elements)
            workers = dask_workers(args) if partitions_per_worker else None
            if workers:
                n = min(n, partitions_per_worker * workers)
            args.append(f"--dask_npartitions={n}")
    return args


def dask_workers(args: Sequence[str]) -> int | None:
    """How many workers the Dask cluster named by Beam's ``--dask_client_address`` (or
    ``--dask_scheduler_file``) has now; None when none is named or it does not answer (Beam
    then starts, or fails to reach, the cluster itself)."""
    import distributed  # lazily: only a Dask run needs it
    from apache_beam.runners.dask.dask_runner import DaskOptions

    opts = DaskOptions(list(args))
    if not (opts.address or opts.scheduler_file):
        return None
    try:
        with distributed.Client(
            address=opts.address,
            scheduler_file=opts.scheduler_file,
            timeout=opts.timeout or 30,
            set_as_default=False,
        ) as client:
            return len(client.scheduler_info()["workers"]) or None
    except (OSError, TimeoutError):
        return None


def check_dask_installed() -> None:
    """OutputError naming the missing packages when dask or distributed is not installed."""
    missing = [m for m in ("dask", "distributed") if importlib.util.find_spec(m) is None]
    if missing:
        raise OutputError(
            f"--runner DaskRunner needs the {' and '.join(missing)} package(s): "
            "pip install 'apache-beam[dask]'"
        )


def release_runner(result) -> None:
    """Close what a run leaves open: the DaskRunner's result holds a connected dask.distributed
    Client (and its futures), which Beam never closes. In: the pipeline's result (or None)."""
    client = getattr(result, "client", None)
    if client is None:
        return
    try:
        client.cancel(list(getattr(result, "futures", None) or []))
    finally:
        client.close()


def reported_error(exc: BaseException) -> OxeError | None:
    """The project's error a worker raised, out of what the runner raised: the innermost
    OxeError of the exception's chain (the DirectRunner re-raises it wrapped in a copy whose
    message lost the location; Dask hands it back pickled), or None when there is none."""
    found, seen = None, set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OxeError):
            found = exc
        exc = exc.__cause__ or exc.__context__
    return found
