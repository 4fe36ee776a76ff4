"""A few train steps of the dummy model on a fixed batch, printed as JSON: run by
tests/test_parallel.py with 1 or 2 devices (XLA_FLAGS), FSDP or not, or as one of two processes
of a jax.distributed run on 127.0.0.1 (each feeding its half of the batch).

    python parallel_worker.py local [fsdp]
    python parallel_worker.py proc PROCESS_ID NUM_PROCESSES PORT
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
BATCH = 8


def fixed_batch():
    """The same random batch in every process: model inputs, actions, mask."""
    rng = np.random.default_rng(0)
    inputs = {k: np.array(v) for k, v in dummy_inputs(SPEC, batch=BATCH).items()}
    for k in inputs:
        if "image" in k and "pad_mask" not in k:
            inputs[k] = rng.integers(0, 255, inputs[k].shape, dtype=np.uint8)
    inputs["task/language_embedding"] = rng.normal(size=(BATCH, 16)).astype(np.float32)
    actions = rng.normal(size=(BATCH, 2, 4, 7)).astype(np.float32)
    return inputs, actions, np.ones((BATCH, 2, 4, 7), bool)


def main(argv: list[str]) -> None:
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
