"""Pictures of statistics and mixtures (matplotlib, no display needed)."""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import figures

ACTION_LABELS = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]


def plot_dataset_statistics(st: dict[str, Any], path: str, title: str = "") -> str:
    """Per-dimension action histograms and the episode-length histogram -> PNG at ``path``."""
    plt = figures.pyplot()
    hists = st["histograms"]["action"]
    n = len(hists) + 1
    cols = 4
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows))
    axes = np.atleast_1d(axes).ravel()
    labels = ACTION_LABELS if len(hists) == 7 else [f"a{i}" for i in range(len(hists))]
    for i, h in enumerate(hists):
        _bar(axes[i], h, f"action {labels[i]}")
    _bar(axes[len(hists)], st["episode_length"]["histogram"], "episode length", color="tab:green")
    for ax in axes[n:]:
        ax.axis("off")
    fig.suptitle(
        title
        or f"{st.get('dataset', '')}: {st['num_trajectories']} episodes, {st['num_transitions']} transitions"
    )
    fig.tight_layout()
    return figures.save_figure(fig, path)


def _bar(ax, h: dict, label: str, color: str = "tab:blue") -> None:
    edges = np.asarray(h["edges"])
    counts = np.asarray(h["counts"])
    ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color=color, alpha=0.8)
    ax.set_title(label, fontsize=9)
    ax.tick_params(labelsize=7)


def plot_mixture_shares(rows: list[dict[str, Any]], path: str, title: str = "") -> str:
    """A pie of sampling shares like Figure 3 of the Octo report -> PNG at ``path``.

    rows: [{"name", "share"}]; slices under 1.5% are labelled only in the legend."""
    plt = figures.pyplot()
    rows = sorted(rows, key=lambda r: -r["share"])
    shares = [r["share"] for r in rows]
    names = [r["name"].replace("_converted_externally_to_rlds", "") for r in rows]
    fig, ax = plt.subplots(figsize=(10, 7))
    colors = plt.cm.tab20(np.linspace(0, 1, max(len(rows), 1)))
    wedges, _ = ax.pie(
        shares,
        colors=colors,
        startangle=90,
        counterclock=False,
        labels=[n if s >= 0.015 else "" for n, s in zip(names, shares, strict=True)],
        labeldistance=1.05,
        textprops={"fontsize": 8},
    )
    ax.legend(
        wedges,
        [f"{n}  {s * 100:.1f}%" for n, s in zip(names, shares, strict=True)],
        loc="center left",
        bbox_to_anchor=(1.15, 0.5),
        fontsize=8,
        frameon=False,
    )
    ax.set_title(title)
    ax.axis("equal")
    return figures.save_figure(fig, path)
