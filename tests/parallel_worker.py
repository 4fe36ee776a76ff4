"""A few train steps of the dummy model on a fixed batch, printed as JSON: run by
tests/test_parallel.py with 1 or 2 devices (XLA_FLAGS), FSDP or not, or as one of two processes
of a jax.distributed run on 127.0.0.1 (each feeding its half of the batch); by
tests/test_accelerator_paths.py to train with and without FSDP on this process's devices, on a
platform's code paths, and compare the parameters.

    python parallel_worker.py local [fsdp]
    python parallel_worker.py proc PROCESS_ID NUM_PROCESSES PORT
    python parallel_worker.py fsdp-params PLATFORM
"""

from __future__ import annotations

import json
import sys

import jax
import numpy as np

from octo_train.config import TrainConfig, model_config
from octo_train.learner import Learner, dummy_inputs
from octo_train.model import ModelSpec

SPEC = ModelSpec((("primary", (32, 32)), ("wrist", (16, 16))), 2, 4, 7, 16)
# one 32x32 camera: every stem layer keeps 2x2 pixels or more, so no group norm normalizes a
# single value (the dummy stem makes a 16x16 camera 1x1, whose gradients rounding dominates)
ONE_CAMERA = ModelSpec((("primary", (32, 32)),), 2, 4, 7, 16)
BATCH = 8
STEPS = 3


def fixed_batch(spec: ModelSpec = SPEC, batch: int = BATCH):
    """The same random batch in every process: model inputs, actions [batch, W, H, A], mask."""
    rng = np.random.default_rng(0)
    inputs = {k: np.array(v) for k, v in dummy_inputs(spec, batch=batch).items()}
    for k in inputs:
        if "image" in k and "pad_mask" not in k:
            inputs[k] = rng.integers(0, 255, inputs[k].shape, dtype=np.uint8)
    inputs["task/language_embedding"] = rng.normal(size=(batch, spec.text_dim)).astype(np.float32)
    chunk = (batch, spec.window, spec.horizon, spec.action_dim)
    actions = rng.normal(size=chunk).astype(np.float32)
    return inputs, actions, np.ones(chunk, bool)


def fsdp_params(platform: str) -> dict:
    """Train ``STEPS`` steps of the dummy model (float32, remat) on ``platform``'s code paths over
    this process's devices, parameters replicated and FSDP-sharded -> the largest difference of
    their parameters and what it is measured over. Leaves whose gradient at the start is rounding
    noise (under 1e-6 of the whole gradient's norm: mathematically zero, a bias that a
    per-channel group norm or the softmax cancels) are left out and named: Adam turns noise into
    learning-rate-sized steps, different for every summation order."""
    cfg = model_config("dummy", compute_dtype="float32", remat=True)
    out = {}
    for shard in (False, True):
        learner = Learner(
            cfg, ONE_CAMERA, TrainConfig(warmup_steps=2), shard_params=shard, platform=platform
        )
        params, opt = learner.init()
        batch = learner.shard_batch(*fixed_batch(ONE_CAMERA))
        if not shard:
            grads = jax.jit(jax.grad(learner.eval_step))(params, *batch, jax.random.PRNGKey(1))
        for step in range(STEPS):
            params, opt, _ = learner.train_step(params, opt, step, *batch)
        out[shard] = params
    flat = jax.tree_util.tree_flatten_with_path(grads)[0]
    total = float(np.sqrt(sum(np.sum(np.square(g)) for _, g in flat)))
    noise = {jax.tree_util.keystr(p) for p, g in flat if np.linalg.norm(g) < 1e-6 * total}
    diffs, largest = [], 0.0
    plain = jax.tree_util.tree_flatten_with_path(out[False])[0]
    for (path, a), b in zip(plain, jax.tree_util.tree_leaves(out[True]), strict=True):
        largest = max(largest, float(np.abs(a).max()))
        if jax.tree_util.keystr(path) not in noise:
            diffs.append(float(np.abs(np.asarray(a) - np.asarray(b)).max()))
    split = [x for x in jax.tree_util.tree_leaves(out[True]) if not x.sharding.is_fully_replicated]
    return {
        "devices": jax.device_count(),
        "sharded_leaves": len(split),
        "compared_leaves": len(diffs),
        "max_diff": max(diffs),
        "max_param": largest,
        "noise_leaves": sorted(noise),
    }


def main(argv: list[str]) -> None:
    if argv[0] == "fsdp-params":
        print(json.dumps(fsdp_params(argv[1])))
        return
    rows = slice(None)
    if argv[0] == "proc":
        pid, n, port = int(argv[1]), int(argv[2]), argv[3]
        jax.distributed.initialize(
            coordinator_address=f"127.0.0.1:{port}", num_processes=n, process_id=pid
        )
        rows = slice(pid * BATCH // n, (pid + 1) * BATCH // n)  # this process's rows
    shard = "fsdp" in argv
    learner = Learner(model_config("dummy"), SPEC, TrainConfig(warmup_steps=2), shard_params=shard)
    params, opt = learner.init()
    local = jax.tree_util.tree_map(lambda x: x[rows], fixed_batch())
    batch = learner.shard_batch(*local)
    losses = []
    for step in range(4):
        params, opt, metrics = learner.train_step(params, opt, step, *batch)
        losses.append(float(metrics["loss"]))
    leaves = jax.tree_util.tree_leaves(params)
    split = [x for x in leaves if not x.sharding.is_fully_replicated]
    # a split leaf's piece on one device holds 1/devices of its elements
    pieces = [x.addressable_shards[0].data.size / x.size for x in split]
    out = {"devices": jax.device_count(), "losses": losses, "leaves": len(leaves)}
    print(json.dumps({**out, "sharded_leaves": len(split), "piece_fractions": pieces}))


if __name__ == "__main__":
    main(sys.argv[1:])
