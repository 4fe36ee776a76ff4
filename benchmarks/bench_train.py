"""Training speed: train-step samples/s of octo-tiny at batch 8 (primary 256, wrist 128, window
2, chunk 4) next to a forward-only figure from the same run. On a GPU, also octo-small and its
model FLOPs utilization."""

from __future__ import annotations

import time

import numpy as np

# dense peak FLOP/s by device kind, for the precision JAX uses for float32 matmuls there (TF32)
PEAK_FLOPS = {"H100": 494e12, "H200": 494e12, "A100": 156e12}


def _inputs(spec, batch, rng):
    from octo_train.learner import dummy_inputs

    inputs = dummy_inputs(spec, batch)
    for k, v in inputs.items():
        if v.dtype == np.uint8:
            inputs[k] = rng.integers(0, 255, v.shape, dtype=np.uint8)
    inputs["task/language_embedding"] = rng.normal(
        size=inputs["task/language_embedding"].shape
    ).astype(np.float32)
    actions = rng.normal(size=(batch, spec.window, spec.horizon, spec.action_dim)).astype(
        np.float32
    )
    mask = np.ones(actions.shape, bool)
    return inputs, actions, mask


def measure(size: str, batch: int = 8, repeats: int = 3) -> dict:
    import jax
    import jax.numpy as jnp

    from octo_train.config import TrainConfig, model_config
    from octo_train.learner import Learner
    from octo_train.model import ModelSpec, count_params

    spec = ModelSpec((("primary", (256, 256)), ("wrist", (128, 128))), 2, 4, 7, 512)
    learner = Learner(model_config(size), spec, TrainConfig(batch_size=batch))
    params, opt = learner.init()
    inputs, actions, mask = _inputs(spec, batch, np.random.default_rng(0))
    noisy = jnp.zeros((batch, spec.window, spec.horizon * spec.action_dim))
    k = jnp.zeros((batch, spec.window), jnp.int32)
    t0 = time.perf_counter()
    params, opt, m = learner.train_step(params, opt, 0, inputs, actions, mask)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(learner.forward(params, inputs, noisy, k))
    t0 = time.perf_counter()
    for step in range(repeats):
        params, opt, m = learner.train_step(params, opt, step + 1, inputs, actions, mask)
    jax.block_until_ready(m)
    train_s = (time.perf_counter() - t0) / repeats
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = learner.forward(params, inputs, noisy, k)
    jax.block_until_ready(out)
    forward_s = (time.perf_counter() - t0) / repeats
    flops = None
    try:
        cost = (
            jax.jit(
                learner.train_step.__wrapped__
                if hasattr(learner.train_step, "__wrapped__")
                else learner.train_step
            )
            .lower(params, opt, 0, inputs, actions, mask)
            .compile()
            .cost_analysis()
        )
        cost = cost[0] if isinstance(cost, list) else cost
        flops = float(cost.get("flops", 0)) or None
    except Exception:
        pass
    return {
        "size": size,
        "params": count_params(params),
        "train_samples_per_s": batch / train_s,
        "forward_samples_per_s": batch / forward_s,
        "step_s": train_s,
        "compile_s": compile_s,
        "flops_per_step": flops,
        "device": jax.devices()[0].device_kind,
        "platform": jax.devices()[0].platform,
    }


def run() -> list[str]:
    r = measure("octo-tiny")
    lines = [
        f"octo-tiny ({r['params'] / 1e6:.1f}M parameters) on {r['platform']} ({r['device']}), batch 8:"
    ]
    lines.append(
        f"  train step: {r['train_samples_per_s']:.2f} samples/s ({r['step_s']:.2f} s/step); forward only: "
        f"{r['forward_samples_per_s']:.2f} samples/s -> a train step costs {r['forward_samples_per_s'] / r['train_samples_per_s']:.1f}x a forward pass"
    )
    if r["flops_per_step"]:
        lines.append(
            f"  {r['flops_per_step'] / 1e9:.0f} GFLOP per train step (XLA cost analysis) -> {r['flops_per_step'] / r['step_s'] / 1e9:.0f} GFLOP/s achieved"
        )
    lines.append(f"  (first step, compiling: {r['compile_s']:.0f} s)")
    if r["platform"] == "gpu":
        s = measure("octo-small", batch=64, repeats=10)
        peak = next((v for k, v in PEAK_FLOPS.items() if k in s["device"]), None)
        mfu = (
            s["flops_per_step"] / s["step_s"] / peak
            if (peak and s["flops_per_step"])
            else float("nan")
        )
        lines.append(
            f"  octo-small on {s['device']}, batch 64: {s['train_samples_per_s']:.0f} samples/s, MFU {mfu:.1%} (of {peak / 1e12:.0f} TFLOP/s TF32 peak)"
        )
    else:
        lines.append(
            "  octo-small samples/s and MFU: no GPU here (they are measured when this runs on one)"
        )
    return lines
