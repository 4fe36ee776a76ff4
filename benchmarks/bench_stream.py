"""The training stream on the standardized Bridge sample with Octo's settings (primary 256,
window 2, chunk 4, uniform goals, augmentation on, batch 8), at shuffle buffer 1000 and 10000,
next to a decode-only floor measured in the same run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from benchmarks.common import BENCH_DIR, standardized_bridge

OCTO_SAMPLES_PER_S = 115.0  # the reference figure for Octo's loader here (not re-measured)
OCTO_RSS_MB = 0.78 * 1024


def _worker(manifest: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.stream_worker", manifest, *args],
        capture_output=True,
        text=True,
        check=True,
        env=dict(os.environ, PYTHONWARNINGS="ignore"),
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def bridge_manifest() -> tuple[str, str]:
    from oxe_pipeline.stream import manifest

    path, what = standardized_bridge()
    data_dir = os.path.dirname(os.path.dirname(path))
    out = os.path.join(BENCH_DIR, "bridge_manifest.json")
    settings = {
        "window": 2,
        "action_horizon": 4,
        "goal_relabeling": "uniform",
        "augment": True,
        "batch_size": 8,
    }
    manifest.write_manifest(manifest.build_manifest("bridge", data_dir, settings), out)
    return out, what


ROUNDS = 3  # floor and stream runs alternate, so a slow spell of a shared machine hits both


def run() -> list[str]:
    import statistics

    m, what = bridge_manifest()
    lines = [
        f"stream over {what}: primary 256x256, window 2, chunk 4, uniform goals, augmentation on, batch 8"
    ]
    floors, runs = [], {1000: [], 10000: []}
    for _ in range(ROUNDS):
        floors.append(_worker(m, "--buffer", "1000", "--batches", "150", "--mode", "floor"))
        for buffer in runs:
            runs[buffer].append(_worker(m, "--buffer", str(buffer), "--batches", "200"))
    floor = statistics.median(f["samples_per_s"] for f in floors)
    lines.append(
        f"  decode floor (plain loop, decode + resize the same {floors[0]['images_per_sample']:.2f} images per sample): "
        f"{floor:.0f} samples/s (median of {ROUNDS} runs, alternating with the stream's)"
    )
    for buffer, rs in runs.items():
        rate = statistics.median(r["samples_per_s"] for r in rs)
        ratios = [r["samples_per_s"] / f["samples_per_s"] for r, f in zip(rs, floors, strict=True)]
        rss = max(r["peak_rss_mb"] for r in rs)
        first = statistics.median(r["first_batch_s"] for r in rs)
        lines.append(
            f"  buffer {buffer:>5}: {rate:.0f} samples/s ({rate / floor:.2f}x the floor; per round "
            f"{min(ratios):.2f}-{max(ratios):.2f}x; {rate / OCTO_SAMPLES_PER_S:.1f}x Octo's 115), "
            f"peak RSS {rss:.0f} MB ({rss / OCTO_RSS_MB:.2f}x Octo's 0.78 GB at buffer 1000), "
            f"first batch after {first:.1f} s"
        )
    lines.append(
        "  targets: >= 3x Octo (aim 5x), >= 1/1.5 of the floor, <= 0.5x Octo's RSS at buffer 1000"
    )
    lines.append(
        "  (Octo's figures are the issue's reference measurements on this machine class, not re-run here)"
    )
    return lines
