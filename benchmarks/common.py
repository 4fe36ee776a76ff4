"""Shared helpers for benchmarks: timing, output dirs, the standardized Bridge sample."""

from __future__ import annotations

import os
import statistics
import time

from oxe_pipeline.core import paths

BENCH_DIR = os.path.join(paths.REPO_ROOT, "bench_out")


def timed(fn, repeats: int = 3) -> tuple[float, object]:
    """Median wall time of ``fn()`` over ``repeats`` runs, and its last result."""
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def standardized_bridge() -> tuple[str, str]:
    """(path, description) of a standardized Bridge dataset: the real sample when ../shared has
    it, else a generated one. Converted once into bench_out/ and reused."""
    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    real = paths.real_bridge_sample()
    if real:
        src, what = real, "the real BridgeData V2 sample (25 + 25 episodes)"
        out = os.path.join(BENCH_DIR, "bridge_real")
    else:
        out = os.path.join(BENCH_DIR, "bridge_generated")
        src = samples.generate_dataset(
            "bridge_dataset", os.path.join(BENCH_DIR, "raw"), episodes={"train": 50, "val": 10}
        )
        what = "a generated bridge_dataset sample (50 + 10 episodes; ../shared is absent)"
    final = os.path.join(out, "bridge_dataset", "1.0.0")
    if not os.path.exists(os.path.join(final, "dataset_info.json")):
        convert.convert(
            registry.get("bridge_dataset"),
            src,
            out,
            convert.ConvertOptions(progress=False, overwrite=True),
        )
    return final, what


def line(label: str, ours: float, base: float, unit: str = "s", better: str = "lower") -> str:
    ratio = base / ours if better == "lower" else ours / base
    return f"  {label}: ours {ours:.4g} {unit}, baseline {base:.4g} {unit} -> {ratio:.1f}x"
