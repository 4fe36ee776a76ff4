"""Training speed: train-step samples/s of octo-tiny at batch 8 (primary 256, wrist 128, window
2, chunk 4, random inputs) with early goal fusion, against late fusion and against bfloat16
matmuls (float32 accumulation) measured in the same run, and next to Octo's own figure on this
machine class under the same host allocator; forward-only likewise. The variants run in a child
process under the host allocator ``oxe train`` uses (``core.host_memory``; the first line names
it), then float32 and bfloat16 again under the system malloc, with page faults per step. On a GPU, also octo-small at batch 64 and 256 in
bfloat16, with its model FLOPs utilization."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

from oxe_pipeline.core import host_memory

# dense peak FLOP/s by device kind: bfloat16 (and TF32, JAX's float32 matmul precision there)
PEAK_FLOPS = {
    "bfloat16": {"H100": 989e12, "H200": 989e12, "A100": 312e12},
    "float32": {"H100": 494e12, "H200": 494e12, "A100": 156e12},
}
# Octo's own JAX model, octo-tiny, same configuration, on this machine class, by the host
# allocator it ran under (a figure compares only with ours under the same one):
# - glibc-hugetlb (glibc's transparent huge pages, what this bench runs under where tcmalloc is
#   absent): train 2.21-2.36 samples/s, measured side by side with ours (issue 29);
# - system malloc: train 1.56-1.91 samples/s (4.2-5.1 s per step), forward 1.1-1.2 s per batch,
#   measured side by side with ours (issue 15).
OCTO_TRAIN_SAMPLES_PER_S = {"glibc-hugetlb": (2.21, 2.36), "system": (1.56, 1.91)}
OCTO_FORWARD_S = {"system": (1.1, 1.2)}
OCTO_REFERENCE_ALLOCATOR = "glibc-hugetlb"  # Octo's figure for ours under any other allocator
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


class _Subject:
    """One model configuration ready to time: compiled train step and forward on fixed inputs."""

    def __init__(self, size: str, batch: int, **overrides):
        import jax
        import jax.numpy as jnp

        from octo_train.config import TrainConfig, model_config
        from octo_train.learner import Learner
        from octo_train.model import ModelSpec, count_params

        spec = ModelSpec((("primary", (256, 256)), ("wrist", (128, 128))), 2, 4, 7, 512)
        self.cfg, self.batch = model_config(size, **overrides), batch
        self.learner = Learner(self.cfg, spec, TrainConfig(batch_size=batch))
        self.params, self.opt = self.learner.init()
        self.data = _inputs(spec, batch, np.random.default_rng(0))
        self.noisy = jnp.zeros((batch, spec.window, spec.horizon * spec.action_dim))
        self.k = jnp.zeros((batch, spec.window), jnp.int32)
        self.step_no, self.steps, self.forwards, self.faults = 0, [], [], []
        self.compile_s = self._time(self._step)
        self._time(self._forward)
        self.params_count = count_params(self.params)
        self.device = jax.devices()[0]

    @staticmethod
    def _time(fn) -> float:
        import jax

        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        return time.perf_counter() - t0

    def _step(self):
        self.params, self.opt, m = self.learner.train_step(
            self.params, self.opt, self.step_no, *self.data
        )
        self.step_no += 1
        return m

    def _forward(self):
        return self.learner.forward(self.params, self.data[0], self.noisy, self.k)

    def time_once(self) -> None:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        self.steps.append(self._time(self._step))
        self.faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        self.forwards.append(self._time(self._forward))

    def result(self) -> dict:
        train_s, forward_s = float(np.median(self.steps)), float(np.median(self.forwards))
        return {
            "fusion": self.cfg.goal_fusion,
            "dtype": self.cfg.compute_dtype,
            "params": self.params_count,
            "train_samples_per_s": self.batch / train_s,
            "forward_samples_per_s": self.batch / forward_s,
            "step_s": train_s,
            "compile_s": self.compile_s,
            "flops_per_step": self._flops(),
            "device": self.device.device_kind,
            "platform": self.device.platform,
            "allocator": host_memory.current_allocator(),
            "minor_faults_per_step": float(np.median(self.faults)),
        }

    def _flops(self) -> float | None:
        import jax

        step = self.learner.train_step
        try:
            compiled = (
                jax.jit(getattr(step, "__wrapped__", step))
                .lower(self.params, self.opt, 0, *self.data)
                .compile()
            )
            cost = compiled.cost_analysis()
            cost = cost[0] if isinstance(cost, list) else cost
            return float(cost.get("flops", 0)) or None
        except Exception:
            return None


def measure_interleaved(
    variants: list[dict], size: str = "octo-tiny", batch: int = 8, repeats: int = 5
) -> list[dict]:
    """Each variant (model_config overrides) compiled, then timed in turns, one train step and
    one forward each per round, for ``repeats`` rounds: a slow spell of this shared VM hits all
    of them alike. Medians per variant."""
    subjects = [_Subject(size, batch, **v) for v in variants]
    for _ in range(repeats):
        for s in subjects:
            s.time_once()
    return [s.result() for s in subjects]


def measure(size: str, batch: int = 8, repeats: int = 5, **overrides) -> dict:
    """One configuration's train and forward figures (medians over ``repeats``)."""
    return measure_interleaved([overrides], size, batch, repeats)[0]


def measure_in_child(variants: list[dict], allocator: str, repeats: int) -> list[dict]:
    """``measure_interleaved`` in a fresh process whose host allocator is ``allocator``
    (``OXE_ALLOCATOR``: an allocator is chosen when a process starts)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("OXE_ALLOCATOR")}
    env["OXE_ALLOCATOR"] = allocator
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_train", json.dumps(variants), str(repeats)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=1800,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run() -> list[str]:
    early, late, mixed = measure_in_child(
        [{}, {"goal_fusion": "late"}, {"compute_dtype": "bfloat16"}], "auto", repeats=7
    )
    lines = [
        f"octo-tiny ({early['params'] / 1e6:.1f}M parameters) on {early['platform']} "
        f"({early['device']}), batch 8, primary 256 + wrist 128, window 2, chunk 4, random "
        f"inputs; host allocator {early['allocator']}:"
    ]
    for r, what in ((early, "float32"), (late, "float32"), (mixed, "bfloat16 matmuls")):
        lines.append(
            f"  {r['fusion']} fusion, {what}: train {r['train_samples_per_s']:.2f} samples/s "
            f"({r['step_s']:.2f} s/step), forward {r['forward_samples_per_s']:.2f} samples/s "
            f"({8 / r['forward_samples_per_s']:.2f} s per batch)"
        )
    lines.append(
        f"  early fusion against late, same run: train {early['train_samples_per_s'] / late['train_samples_per_s']:.2f}x, "
        f"forward {early['forward_samples_per_s'] / late['forward_samples_per_s']:.2f}x; "
        f"bfloat16 matmuls against float32: train {mixed['train_samples_per_s'] / early['train_samples_per_s']:.2f}x, "
        f"forward {mixed['forward_samples_per_s'] / early['forward_samples_per_s']:.2f}x"
    )
    if early["platform"] == "cpu":
        lines += _allocator_lines(early, mixed)
        lines += _against_octo(early, "float32 (exact; the CPU default)")
        lines += _against_octo(
            mixed, "bfloat16 matmuls, float32 accumulation (compute_dtype=bfloat16)"
        )
    if early["flops_per_step"]:
        lines.append(
            f"  {early['flops_per_step'] / 1e9:.0f} GFLOP per train step (XLA cost analysis) -> "
            f"{early['flops_per_step'] / early['step_s'] / 1e9:.0f} GFLOP/s achieved in float32, "
            f"{early['flops_per_step'] / mixed['step_s'] / 1e9:.0f} with bfloat16 matmuls"
        )
    lines.append(f"  (first step, compiling: {early['compile_s']:.0f} s)")
    lines += _gpu_lines(early["platform"])
    return lines


def _allocator_lines(early: dict, mixed: dict) -> list[str]:
    """The same two CPU variants under the system malloc, measured next (a fresh process), and
    against Octo's figure under the system malloc."""
    if early["allocator"] == "system":
        return []
    sys_early, sys_mixed = measure_in_child([{}, {"compute_dtype": "bfloat16"}], "system", 5)
    lines = []
    for fast, slow, what in ((early, sys_early, "float32"), (mixed, sys_mixed, "bfloat16")):
        lines.append(
            f"  {what} under the system malloc: {slow['step_s']:.2f} s/step, "
            f"{slow['minor_faults_per_step']:.0f} page faults a step (against "
            f"{fast['minor_faults_per_step']:.0f}): {early['allocator']} "
            f"{slow['step_s'] / fast['step_s']:.2f}x as fast (core.host_memory)"
        )
    lines += _against_octo(sys_early, "float32 under the system malloc")
    lines += _against_octo(sys_mixed, "bfloat16 matmuls under the system malloc")
    return lines


def _against_octo(r: dict, what: str) -> list[str]:
    """A CPU measurement against Octo's figures under the same host allocator (the range: both
    ends); ours under an allocator Octo was not measured with is set against Octo's figure under
    ``OCTO_REFERENCE_ALLOCATOR``, and the line says the allocators differ."""
    ours = r["allocator"]
    kind = ours.split(" (")[0]  # "system (tcmalloc did not load)" is the system malloc
    theirs = kind if kind in OCTO_TRAIN_SAMPLES_PER_S else OCTO_REFERENCE_ALLOCATOR
    lo, hi = OCTO_TRAIN_SAMPLES_PER_S[theirs]
    ratio = (r["train_samples_per_s"] / hi, r["train_samples_per_s"] / lo)
    same = f"both under {ours}" if kind == theirs else f"Octo's under {theirs}, ours under {ours}"
    text = (
        f"  {what}, against Octo's octo-tiny on this machine class ({lo}-{hi} samples/s train, "
        f"float32, measured side by side; {same}): train {ratio[0]:.2f}-{ratio[1]:.2f}x"
    )
    if theirs in OCTO_FORWARD_S:
        f_lo, f_hi = OCTO_FORWARD_S[theirs]
        fwd = r["forward_samples_per_s"] * np.array((f_lo, f_hi)) / 8
        text += f", forward {fwd[0]:.2f}-{fwd[1]:.2f}x (Octo {f_lo}-{f_hi} s a batch)"
    met = "met" if ratio[0] >= TARGET else "not met"
    return [f"{text} (target {TARGET}x over the whole range: {met})"]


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


if __name__ == "__main__":  # measure_in_child's process: variants (JSON) and repeats
    host_memory.reexec_with_fast_allocator()
    print(json.dumps(measure_interleaved(json.loads(sys.argv[1]), repeats=int(sys.argv[2]))))
