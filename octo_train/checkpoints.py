"""Orbax checkpoints of a run (parameters, optimizer state and a JSON metadata item: step,
stream state, configs, statistics), and merging a pretrained run into a new model for
finetuning. Orbax writes each checkpoint aside and renames it, so none is ever half-written."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

# ----------------------------------------------------------------------------- checkpoints


def checkpoint_manager(run_dir: str, keep: int):
    """The Orbax manager of RUN_DIR/checkpoints (created if missing), keeping the last ``keep``."""
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(
        os.path.abspath(os.path.join(run_dir, "checkpoints")),
        options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True),
    )


def save_checkpoint(mngr, step: int, params, opt_state, meta: dict[str, Any]) -> None:
    """Write checkpoint ``step``: the state {params, opt_state} and the JSON ``meta``; returns
    once it is on disk."""
    import orbax.checkpoint as ocp

    mngr.save(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave({"params": params, "opt_state": opt_state}),
            meta=ocp.args.JsonSave(meta),
        ),
    )
    mngr.wait_until_finished()


def restore_checkpoint(mngr, step: int, params_like, opt_like):
    """Checkpoint ``step`` -> (params, opt_state, meta), restored into the structures (and
    shardings) of ``params_like`` / ``opt_like``."""
    import orbax.checkpoint as ocp

    abstract = {"params": params_like, "opt_state": opt_like}
    restored = mngr.restore(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()
        ),
    )
    return restored["state"]["params"], restored["state"]["opt_state"], restored["meta"]


def restore_params(run_dir: str, step: int | None = None) -> tuple[Any, dict[str, Any]]:
    """Parameters and metadata of a run's checkpoint (latest by default), without its optimizer."""
    import orbax.checkpoint as ocp

    mngr = checkpoint_manager(run_dir, keep=100)
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"{run_dir}: no checkpoint")
    meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    restored = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))
    return restored["state"]["params"], meta


# ---------------------------------------------------------------------------- finetuning


def merge_pretrained(fresh, pretrained) -> tuple[Any, list[str], list[str]]:
    """Copy every pretrained parameter whose path and shape the new model shares; the rest stay
    freshly initialized. Returns (params, kept paths, re-initialized paths)."""
    import jax

    flat_pre = {
        jax.tree_util.keystr(p): v for p, v in jax.tree_util.tree_flatten_with_path(pretrained)[0]
    }
    kept, fresh_paths = [], []

    def pick(path, new):
        key = jax.tree_util.keystr(path)
        old = flat_pre.get(key)
        if old is not None and tuple(old.shape) == tuple(new.shape):
            kept.append(key)
            return np.asarray(old)
        fresh_paths.append(key)
        return new

    merged = jax.tree_util.tree_map_with_path(pick, fresh)
    return merged, kept, fresh_paths
