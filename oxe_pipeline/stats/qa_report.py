"""What ``oxe qa`` writes besides ``oxe_qa.json``: the per-episode parquet table and the run's
summary as text and as a PNG."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

from oxe_pipeline.core import figures, files

SUMMARY_TEXT = "qa_summary.txt"
SUMMARY_PLOT = "qa_summary.png"


def write_table(
    path: str, dataset: str, episodes: Sequence[dict[str, Any]], flags: Sequence[str]
) -> None:
    """Write ``oxe_qa.parquet`` atomically: one row per episode with dataset, split, index,
    num_steps, flags (list of str), one bool column per flag (``flag_<name>``), idle_steps
    (list of [start, end]), num_idle_steps, duplicate_of (null when none), outlier_steps,
    blank_frames and frozen_frames. In: ``EpisodeQA`` records as dicts
    (their fields: ``vars(record)``, only read), the flag names in order."""
    import polars as pl  # lazily: polars costs ~0.3 s to import and only writing needs it

    rows = []
    for e in sorted(episodes, key=lambda e: (e["split"], e["index"])):
        row = {
            "dataset": dataset,
            "split": e["split"],
            "index": int(e["index"]),
            "num_steps": int(e["num_steps"]),
            "flags": [f for f in flags if f in e["flags"]],
            "idle_steps": [[int(s), int(t)] for s, t in e["idle_steps"]],
            "num_idle_steps": sum(t - s for s, t in e["idle_steps"]),
            "duplicate_of": e["duplicate_of"],
            "outlier_steps": int(e["outlier_steps"]),
            "blank_frames": int(e["blank_frames"]),
            "frozen_frames": int(e["frozen_frames"]),
        }
        row.update({f"flag_{f}": f in e["flags"] for f in flags})
        rows.append(row)
    schema = {
        "dataset": pl.Utf8,
        "split": pl.Utf8,
        "index": pl.Int64,
        "num_steps": pl.Int64,
        "flags": pl.List(pl.Utf8),
        "idle_steps": pl.List(pl.List(pl.Int64)),
        "num_idle_steps": pl.Int64,
        "duplicate_of": pl.Utf8,
        "outlier_steps": pl.Int64,
        "blank_frames": pl.Int64,
        "frozen_frames": pl.Int64,
        **{f"flag_{f}": pl.Boolean for f in flags},
    }
    frame = pl.DataFrame(rows, schema=schema)
    buf = io.BytesIO()
    frame.write_parquet(buf)
    files.write_bytes_atomically(path, buf.getvalue())


def total(rows: Sequence[dict[str, Any]], flags: Sequence[str]) -> dict[str, Any]:
    """The per-dataset summaries of a run added up: num_episodes, num_steps, flagged, idle_steps."""
    return {
        "num_episodes": sum(r["num_episodes"] for r in rows),
        "num_steps": sum(r["num_steps"] for r in rows),
        "flagged": {f: sum(r["flagged"][f] for r in rows) for f in flags},
        "idle_steps": sum(r["idle_steps"] for r in rows),
        "dataset_flagged": _added([r.get("dataset_flagged", {}) for r in rows]),
    }


def _added(counts: Sequence[dict[str, int]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in counts:
        for k, n in c.items():
            out[k] = out.get(k, 0) + n
    return dict(sorted(out.items()))


def _pct(n: int, of: int) -> str:
    return f"{n} ({100.0 * n / of:.1f}%)" if of else str(n)


def summary_text(summary: dict[str, Any], flags: Sequence[str]) -> str:
    """The run summary (``run_qa``'s result) as lines: per dataset its episodes, steps, idle
    steps and the episodes of each flag with their share; then the total over datasets."""
    lines = [f"oxe qa {summary['path']}", ""]
    rows = list(summary["datasets"])
    if len(rows) > 1:
        rows.append({"dataset": "total", **summary["total"]})
    for r in rows:
        n = r["num_episodes"]
        lines.append(
            f"{r['dataset']}: {n} episodes, {r['num_steps']} steps, "
            f"idle steps {_pct(r['idle_steps'], r['num_steps'])}"
        )
        if r.get("declared"):
            lines.append(
                f"  declared by its standardizer (not checked per episode): "
                f"{', '.join(r['declared'])}"
            )
        for f in flags:
            lines.append(f"  {f:<24} {_pct(r['flagged'][f], n)}")
        for f, k in r.get("dataset_flagged", {}).items():
            lines.append(f"  {f:<24} {k} dataset finding{'s' if k > 1 else ''}")
        for finding in r.get("dataset_findings", []):
            lines.append(f"    {finding['reason']}")
        if r.get("qa_json"):
            lines.append(f"  written: {r['qa_json']}, {r['qa_parquet']}")
        lines.append("")
    return "\n".join(lines)


def plot_summary(rows: Sequence[dict[str, Any]], flags: Sequence[str], path: str) -> str:
    """A PNG of the share of episodes carrying each flag, one bar per dataset and flag
    (grouped by flag), with the count on each bar. In: the run's per-dataset summaries."""
    plt = figures.pyplot()
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(flags) + 1.5), 3.8))
    width = 0.8 / max(len(rows), 1)
    for i, r in enumerate(rows):
        n = max(r["num_episodes"], 1)
        xs = [k + (i - (len(rows) - 1) / 2) * width for k in range(len(flags))]
        shares = [100.0 * r["flagged"][f] / n for f in flags]
        bars = ax.bar(xs, shares, width, label=f"{r['dataset']} ({r['num_episodes']} ep.)")
        for bar, f in zip(bars, flags, strict=True):
            if r["flagged"][f]:
                ax.annotate(
                    str(r["flagged"][f]),
                    (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
    ax.set_xticks(range(len(flags)))
    ax.set_xticklabels([f.replace("_", "\n") for f in flags], fontsize=8)
    ax.set_ylabel("episodes flagged (%)")
    ax.set_ylim(0, 105)
    ax.set_title("oxe qa: flagged episodes per dataset")
    ax.legend(fontsize=7, loc="upper right")
    return figures.save_figure(fig, path)
