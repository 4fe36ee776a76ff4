"""`oxe mix sample`: look at a manifest's stream: realized shares, speed, memory, a picture."""

from __future__ import annotations

import collections
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from oxe_pipeline.core import figures, schema
from oxe_pipeline.core.resources import peak_rss_mb
from oxe_pipeline.stream.manifest import load_manifest
from oxe_pipeline.stream.training_stream import Stream


def sample_stream(
    manifest_path: str,
    *,
    batches: int,
    role: str = "train",
    grid: str | None = None,
    overrides: dict | None = None,
) -> dict[str, Any]:
    """Stream ``batches`` batches and measure them. Returns a report dict."""
    manifest = load_manifest(manifest_path)
    counts: collections.Counter = collections.Counter()
    first = None
    start = time.perf_counter()
    with Stream(manifest, role=role, **(overrides or {})) as stream:
        t0 = time.perf_counter()
        bar = tqdm(total=batches, desc="sample", unit="batch")
        for _ in range(batches):
            batch = next(stream)
            if first is None:
                first = batch
                t0 = time.perf_counter()  # the shuffle buffer's first fill is not throughput
            counts.update(batch["dataset_name"].tolist())
            bar.update(1)
        bar.close()
        seconds = time.perf_counter() - t0
        settings = stream.settings
        reads = stream.source.read_stats()
    elapsed = time.perf_counter() - start
    n = sum(counts.values())
    report = {
        "batches": batches,
        "samples": n,
        "samples_per_s": (n - settings.batch_size) / seconds
        if batches > 1 and seconds > 0
        else float("nan"),
        "peak_rss_mb": peak_rss_mb(),
        "shares": [
            {"name": d["name"], "target": d["weight"], "realized": counts[d["name"]] / n}
            for d in manifest["datasets"]
        ],
        # per dataset: the storage's side (read latency, bytes/s over the whole run, and the
        # seconds the stream waited on reads: large against the run's, storage is the limit)
        "reads": {
            name: {**r, "mb_per_s": r["bytes"] / (1 << 20) / elapsed, "run_s": elapsed}
            for name, r in reads.items()
        },
    }
    if grid:
        save_grid(first, grid)
        report["grid"] = grid
    return report


def format_report(r: dict[str, Any]) -> str:
    """A ``sample_stream`` report as a few lines of text: speed, memory, shares vs targets."""
    lines = [
        f"{r['samples']} samples in {r['batches']} batches: {r['samples_per_s']:.0f} samples/s, peak RSS {r['peak_rss_mb']:.0f} MB"
    ]
    lines.append(f"  {'dataset':48} {'target':>8} {'realized':>9}")
    for s in sorted(r["shares"], key=lambda s: -s["target"]):
        lines.append(f"  {s['name'][:48]:48} {s['target']:8.2%} {s['realized']:9.2%}")
    reads = r.get("reads", {})
    if reads:
        lines.append(f"  {'reads':48} {'episodes':>8} {'MB/s':>7} {'mean ms':>8} {'waited s':>9}")
        for name, x in reads.items():
            lines.append(
                f"  {name[:48]:48} {x['episodes']:8d} {x['mb_per_s']:7.1f} "
                f"{x['mean_read_ms']:8.1f} {x['wait_s']:9.2f}"
            )
    if r.get("grid"):
        lines.append(f"  grid: {r['grid']}")
    return "\n".join(lines)


def _to_uint8(img: np.ndarray) -> np.ndarray:
    """A streamed image (uint8, or float in [-1, 1]) as uint8 [H, W, 3]."""
    if img.dtype == np.uint8:
        return img
    return np.clip((img + 1.0) * 127.5, 0, 255).astype(np.uint8)


def save_grid(batch: dict[str, np.ndarray], path: str, rows: int = 6) -> str:
    """One row per sample: history frames, the goal image, the instruction and dataset."""
    plt = figures.pyplot()
    n = min(rows, len(batch["dataset_name"]))
    roles = [r for r in schema.STREAMED_CAMERA_ROLES if schema.observation_image_key(r) in batch]
    main = roles[0]  # the primary camera, or the wrist when the primary is not streamed
    extra = list(roles[1:])
    w = batch[schema.observation_image_key(main)].shape[1]
    cols = w + 1 + len(extra)
    fig, axes = plt.subplots(n, cols, figsize=(2.2 * cols, 2.3 * n), squeeze=False)
    for i in range(n):
        for j in range(w):
            ax = axes[i, j]
            ax.imshow(_to_uint8(batch[schema.observation_image_key(main)][i, j]))
            ax.set_title(
                f"t-{w - 1 - j}"
                + ("" if batch["observation/timestep_pad_mask"][i, j] else " (pad)"),
                fontsize=8,
            )
        axes[i, w].imshow(_to_uint8(batch[schema.task_image_key(main)][i]))
        axes[i, w].set_title(
            "goal" if batch[schema.task_mask_key(main)][i] else "goal (none)", fontsize=8
        )
        for k, role in enumerate(extra):
            ax = axes[i, w + 1 + k]
            ax.imshow(_to_uint8(batch[schema.observation_image_key(role)][i, -1]))
            real = batch[schema.observation_mask_key(role)][i, -1]
            ax.set_title(role if real else f"{role} (none)", fontsize=8)
        text = batch["task/language_instruction"][i] or "(no language)"
        axes[i, 0].set_ylabel(f"{batch['dataset_name'][i][:22]}\n{text[:30]}", fontsize=7)
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    return figures.save_figure(fig, path)
