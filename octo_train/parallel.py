"""Every device there is: the device mesh, where arrays live on it, multi-process start-up.

Data parallel with ``jax.sharding``: one mesh axis ``"data"`` over all devices of all processes;
a batch is sharded on its leading axis (each process contributes its own rows), parameters and
optimizer state are replicated, or with ``shard_params`` split FSDP-style along one axis of
every large array (XLA gathers them where a layer needs them). The train step is one jitted
program over the mesh: XLA inserts the gradient all-reduce.

Multi-process (one process per host, or several on one machine for tests): ``initialize``
calls ``jax.distributed.initialize`` with the coordinator address, number of processes and
process id from the arguments or the usual environment variables.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np

from oxe_pipeline.core import host_memory

AXIS = "data"
FSDP_MIN_SIZE = 2**16  # arrays smaller than this stay replicated under shard_params


@dataclasses.dataclass(frozen=True)
class Topology:
    """Where a run executes: devices in all, on this process, processes, this process's index,
    and the backend's platform name."""

    devices: int
    local_devices: int
    processes: int
    process_index: int
    platform: str

    def as_dict(self) -> dict[str, Any]:
        """JSON values, for run.json and the log."""
        return dataclasses.asdict(self)


def initialize(
    coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None
) -> Topology:
    """Join a multi-process run when one is asked for, by arguments or by the environment
    (``OXE_COORDINATOR``/``JAX_COORDINATOR_ADDRESS``, ``OXE_NUM_PROCESSES``/``JAX_NUM_PROCESSES``,
    ``OXE_PROCESS_ID``/``JAX_PROCESS_ID``); then describe the devices. Safe to call twice."""
    import jax

    coordinator = coordinator or _env("OXE_COORDINATOR", "JAX_COORDINATOR_ADDRESS")
    num_processes = num_processes or _int_env("OXE_NUM_PROCESSES", "JAX_NUM_PROCESSES")
    if process_id is None:
        process_id = _int_env("OXE_PROCESS_ID", "JAX_PROCESS_ID")
    if coordinator and (num_processes or 1) > 1 and not _distributed_started():
        jax.distributed.initialize(
            coordinator_address=coordinator, num_processes=num_processes, process_id=process_id
        )
    return topology()


def _env(*names: str) -> str | None:
    return next((os.environ[n] for n in names if os.environ.get(n)), None)


def _int_env(*names: str) -> int | None:
    value = _env(*names)
    return int(value) if value is not None else None


def _distributed_started() -> bool:
    import jax

    return bool(jax.distributed.is_initialized())


def topology() -> Topology:
    """The devices and processes JAX sees now."""
    import jax

    return Topology(
        jax.device_count(),
        jax.local_device_count(),
        jax.process_count(),
        jax.process_index(),
        jax.default_backend(),
    )


def make_mesh():
    """A 1-D mesh named ``"data"`` over every device of every process."""
    import jax
    from jax.sharding import Mesh

    return Mesh(np.array(jax.devices()), (AXIS,))


def batch_sharding(mesh):
    """Leading axis split over the devices, the rest whole."""
    from jax.sharding import NamedSharding, PartitionSpec

    return NamedSharding(mesh, PartitionSpec(AXIS))


def replicated(mesh):
    """The whole array on every device."""
    from jax.sharding import NamedSharding, PartitionSpec

    return NamedSharding(mesh, PartitionSpec())


def state_shardings(tree, mesh, *, shard_params: bool):
    """A sharding per leaf of a parameter (or optimizer-state) tree of arrays or shapes:
    replicated, or with ``shard_params`` the largest axis divisible by the device count split
    over the mesh for every leaf of at least ``FSDP_MIN_SIZE`` elements."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    n = mesh.devices.size

    def one(leaf):
        shape = tuple(getattr(leaf, "shape", ()))
        if not shard_params or n == 1 or int(np.prod(shape, dtype=np.int64)) < FSDP_MIN_SIZE:
            return replicated(mesh)
        axes = [i for i in np.argsort(shape)[::-1] if shape[i] % n == 0]
        if not axes:
            return replicated(mesh)
        spec = [None] * len(shape)
        spec[axes[0]] = AXIS
        return NamedSharding(mesh, PartitionSpec(*spec))

    return jax.tree_util.tree_map(one, tree)


def place(tree, shardings):
    """Put host values (identical on every process, e.g. from the same seed or a checkpoint)
    onto the mesh with the given shardings; each process supplies its own devices' parts."""
    import jax

    def one(x, sharding):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(one, tree, shardings)


def place_batch(tree, mesh):
    """This process's rows of a global batch (numpy, leading axis = local batch) -> global
    arrays sharded on the leading axis over the whole mesh."""
    import jax

    sharding = batch_sharding(mesh)
    return jax.tree_util.tree_map(
        lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x)), tree
    )


@dataclasses.dataclass(frozen=True)
class ParallelConfig:
    """How a run spreads: a multi-process run's coordinator (HOST:PORT), process count and this
    process's id (None: from the environment, see ``initialize``); shard_params: FSDP-style
    parameter and optimizer-state sharding; accumulate: micro-batches per step."""

    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    shard_params: bool = False
    accumulate: int = 1


def batch_layout(global_batch: int, topo: Topology, accumulate: int = 1) -> dict[str, Any]:
    """How a global batch divides: per process, per device, per micro-batch and device; raises
    ValueError when it does not divide evenly."""
    per_micro = topo.devices * max(1, accumulate)
    if global_batch % per_micro:
        raise ValueError(
            f"global batch {global_batch} does not divide over {topo.devices} device(s) x "
            f"{accumulate} micro-batch(es): use a multiple of {per_micro}"
        )
    return {
        **topo.as_dict(),
        "global_batch": global_batch,
        "per_process_batch": global_batch // topo.processes,
        "per_device_batch": global_batch // topo.devices,
        "accumulate": max(1, accumulate),
        "micro_batch_per_device": global_batch // per_micro,
        "host_allocator": host_memory.current_allocator(),  # what XLA's CPU buffers come from
    }


def describe(layout: dict[str, Any]) -> str:
    """One line for the log: devices, processes, global and per-device batch."""
    acc = (
        f", {layout['accumulate']} micro-batches of {layout['micro_batch_per_device']} per device"
        if layout["accumulate"] > 1
        else ""
    )
    return (
        f"devices: {layout['devices']} x {layout['platform']} in {layout['processes']} "
        f"process(es) (this one: {layout['process_index']}, {layout['local_devices']} local); "
        f"global batch {layout['global_batch']}, {layout['per_process_batch']} per process, "
        f"{layout['per_device_batch']} per device{acc}"
        + (
            f"; host allocator: {layout.get('host_allocator', 'system')}"
            if layout["platform"] == "cpu"
            else ""
        )
    )


def barrier(name: str) -> None:
    """Wait until every process reaches ``name`` (nothing to wait for with one process)."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
