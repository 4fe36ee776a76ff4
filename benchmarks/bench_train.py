"""Training speed: train-step samples/s of octo-tiny at batch 8 (primary 256, wrist 128, window
2, chunk 4, random inputs) with early goal fusion, against late fusion measured in the same run
and next to Octo's own figure on this machine class; forward-only likewise. On a GPU, also
octo-small at batch 64 and 256 in bfloat16, with its model FLOPs utilization."""

from __future__ import annotations

import time

import numpy as np

# dense peak FLOP/s by device kind: bfloat16 (and TF32, JAX's float32 matmul precision there)
PEAK_FLOPS = {
    "bfloat16": {"H100": 989e12, "H200": 989e12, "A100": 312e12},
    "float32": {"H100": 494e12, "H200": 494e12, "A100": 156e12},
}
# Octo's own JAX model, octo-tiny, same configuration, measured side by side on this machine
# class (issue 15): train 1.56-1.91 samples/s (4.2-5.1 s per step), forward 1.1-1.2 s per batch
OCTO_TRAIN_SAMPLES_PER_S = (1.56, 1.91)
OCTO_FORWARD_S = (1.1, 1.2)
TARGET = 1.5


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


def measure(size: str, batch: int = 8, repeats: int = 5, **overrides) -> dict:
    import jax
    import jax.numpy as jnp

    from octo_train.config import TrainConfig, model_config
    from octo_train.learner import Learner
    from octo_train.model import ModelSpec, count_params

    spec = ModelSpec((("primary", (256, 256)), ("wrist", (128, 128))), 2, 4, 7, 512)
    cfg = model_config(size, **overrides)
    learner = Learner(cfg, spec, TrainConfig(batch_size=batch))
    params, opt = learner.init()
    inputs, actions, mask = _inputs(spec, batch, np.random.default_rng(0))
    noisy = jnp.zeros((batch, spec.window, spec.horizon * spec.action_dim))
    k = jnp.zeros((batch, spec.window), jnp.int32)
    t0 = time.perf_counter()
    params, opt, m = learner.train_step(params, opt, 0, inputs, actions, mask)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(learner.forward(params, inputs, noisy, k))
    steps, forwards = [], []  # medians: this shared VM's step times vary by up to 2x
    for step in range(repeats):
        t0 = time.perf_counter()
        params, opt, m = learner.train_step(params, opt, step + 1, inputs, actions, mask)
        jax.block_until_ready(m)
        steps.append(time.perf_counter() - t0)
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(learner.forward(params, inputs, noisy, k))
        forwards.append(time.perf_counter() - t0)
    train_s, forward_s = float(np.median(steps)), float(np.median(forwards))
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
        "fusion": cfg.goal_fusion,
        "dtype": cfg.compute_dtype,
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
    early = measure("octo-tiny")
    late = measure("octo-tiny", goal_fusion="late")
    lines = [
        f"octo-tiny ({early['params'] / 1e6:.1f}M parameters) on {early['platform']} "
        f"({early['device']}), batch 8, primary 256 + wrist 128, window 2, chunk 4, random inputs:"
    ]
    for r in (early, late):
        lines.append(
            f"  {r['fusion']} fusion: train {r['train_samples_per_s']:.2f} samples/s "
            f"({r['step_s']:.2f} s/step), forward {r['forward_samples_per_s']:.2f} samples/s "
            f"({8 / r['forward_samples_per_s']:.2f} s per batch)"
        )
    lines.append(
        f"  early fusion against late, same run: train {early['train_samples_per_s'] / late['train_samples_per_s']:.2f}x, "
        f"forward {early['forward_samples_per_s'] / late['forward_samples_per_s']:.2f}x"
    )
    if early["platform"] == "cpu":
        lo, hi = OCTO_TRAIN_SAMPLES_PER_S
        ratio = (early["train_samples_per_s"] / hi, early["train_samples_per_s"] / lo)
        fwd = early["forward_samples_per_s"] * np.array(OCTO_FORWARD_S) / 8
        lines.append(
            f"  against Octo's octo-tiny on this machine class ({lo}-{hi} samples/s train, "
            f"{OCTO_FORWARD_S[0]}-{OCTO_FORWARD_S[1]} s forward; the issue's figures, not re-measured): "
            f"train {ratio[0]:.2f}-{ratio[1]:.2f}x, forward {fwd[0]:.2f}-{fwd[1]:.2f}x "
            f"(target {TARGET}x: {'met' if ratio[0] >= TARGET else 'not met'})"
        )
    if early["flops_per_step"]:
        lines.append(
            f"  {early['flops_per_step'] / 1e9:.0f} GFLOP per train step (XLA cost analysis) -> "
            f"{early['flops_per_step'] / early['step_s'] / 1e9:.0f} GFLOP/s achieved"
        )
    lines.append(f"  (first step, compiling: {early['compile_s']:.0f} s)")
    lines += _gpu_lines(early["platform"])
    return lines


def _gpu_lines(platform: str) -> list[str]:
    if platform != "gpu":
        return ["  octo-small samples/s and MFU: no GPU here (measured when this runs on one)"]
    lines = []
    for batch in (64, 256):
        s = measure("octo-small", batch=batch, repeats=10, compute_dtype="bfloat16")
        peak = next((v for k, v in PEAK_FLOPS["bfloat16"].items() if k in s["device"]), None)
        mfu = (
            s["flops_per_step"] / s["step_s"] / peak
            if peak and s["flops_per_step"]
            else float("nan")
        )
        lines.append(
            f"  octo-small on {s['device']}, batch {batch}, bf16: {s['train_samples_per_s']:.0f} "
            f"samples/s, MFU {mfu:.1%} (of {(peak or float('nan')) / 1e12:.0f} TFLOP/s bf16 peak)"
        )
    return lines
