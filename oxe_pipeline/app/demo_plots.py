"""The demo's pictures: raw vs standardized actions per dataset, loss curves, evaluation bars;
and the kinds of training run the report and the pictures name."""

from __future__ import annotations

import numpy as np

from oxe_pipeline.app.plots import ACTION_LABELS
from oxe_pipeline.core import figures
from oxe_pipeline.io import rlds
from standardizers import expr

POLICIES = ("curated", "unaligned", "balanced", "learned")  # the kinds of training run
SHORT = {
    "curated": "good, aligned",
    "unaligned": "good, unaligned",
    "balanced": "with bad, size-balanced",
    "learned": "with bad, learned + QA",
    "mean_action": "mean action",
}


def raw_action_columns(source_path: str, std, limit: int = 40) -> dict[str, np.ndarray]:
    """The raw actions of a source dataset as stored, no image decoded: {label: values [N]} for
    every float component under ``action`` (e.g. ``world_vector[0]``), plus ``raw gripper``:
    the signal the standardizer's gripper rule reads."""
    grip = next((p for _, p, _ in std.action.parts if hasattr(p, "rule")), None)
    cols: dict[str, list] = {}
    for ep in rlds.iter_episodes(source_path, limit=limit):
        steps = ep["steps"]
        for key in sorted(steps):
            v = np.asarray(steps[key])
            if not (key == "action" or key.startswith("action/")) or v.dtype.kind != "f":
                continue
            v = v.reshape(len(v), -1)
            short = key.split("/")[-1]
            for j in range(v.shape[1]):
                cols.setdefault(f"{short}[{j}]" if v.shape[1] > 1 else short, []).append(v[:, j])
        if grip is not None and grip.source:
            length = len(next(iter(steps.values())))
            ctx = expr.EvalContext(steps, ep["episode_metadata"], length)
            cols.setdefault("raw gripper", []).append(
                expr.parse(grip.source).evaluate(ctx).reshape(-1)
            )
    return {k: np.concatenate(v) for k, v in cols.items()}


def standardized_actions(path: str, limit: int = 40) -> np.ndarray:
    """The standardized actions [N, 7] of a converted dataset."""
    return np.concatenate([ep["steps"]["action"] for ep in rlds.iter_episodes(path, limit=limit)])


def plot_before_after(data: dict[str, tuple[dict, np.ndarray]], path: str) -> None:
    """Per dataset (rows): raw action components as stored, the standardized 7-D action, and
    the gripper before and after its rule."""
    plt = figures.pyplot()
    fig, axes = plt.subplots(len(data), 3, figsize=(15, 3.2 * len(data)), squeeze=False)
    for row, (name, (raw, std)) in enumerate(data.items()):
        labels = [k for k in raw if k != "raw gripper"]
        ax = axes[row, 0]
        ax.boxplot([raw[k] for k in labels], showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=60, fontsize=6)
        ax.set_title(f"{name}: raw action as stored", fontsize=9)
        ax = axes[row, 1]
        ax.boxplot([std[:, j] for j in range(std.shape[1])], showfliers=False)
        ax.set_xticks(range(1, std.shape[1] + 1), ACTION_LABELS[: std.shape[1]], fontsize=7)
        ax.set_title(f"{name}: standardized", fontsize=9)
        ax = axes[row, 2]
        if "raw gripper" in raw:
            ax.hist(raw["raw gripper"], bins=30, alpha=0.6, label="raw signal")
        ax.hist(std[:, -1], bins=30, alpha=0.6, label="standardized (1 = open)")
        ax.set_title(f"{name}: gripper", fontsize=9)
        ax.legend(fontsize=7)
        for a in axes[row]:
            a.tick_params(labelsize=7)
    fig.tight_layout()
    figures.save_figure(fig, path)


def plot_losses(metrics: dict[str, list], path: str) -> None:
    """Training and validation loss per run (label -> metrics rows), log scale."""
    plt = figures.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for label, rows in metrics.items():
        axes[0].plot([r["step"] for r in rows], [r["loss"] for r in rows], label=label, alpha=0.8)
        val = [r for r in rows if "val_loss" in r]
        axes[1].plot(
            [r["step"] for r in val], [r["val_loss"] for r in val], marker="o", label=label
        )
    for ax, title in zip(
        axes, ("training loss", "validation loss (held-out episodes)"), strict=True
    ):
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    fig.tight_layout()
    figures.save_figure(fig, path)


def plot_eval(s: dict, path: str) -> None:
    """Bars of action error and gripper accuracy per policy, +- half the seeds' spread."""
    plt = figures.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    labels = [k for k in (*POLICIES, "mean_action") if k in s]
    names = {k: v.replace(", ", "\n") for k, v in SHORT.items()} | {"mean_action": "mean\naction"}
    colors = {
        "curated": "tab:green",
        "unaligned": "tab:orange",
        "balanced": "tab:red",
        "learned": "tab:blue",
    }
    for ax, metric, title in zip(
        axes,
        ("action_mse", "gripper_accuracy"),
        ("action error (normalized MSE, lower is better)", "gripper accuracy (higher is better)"),
        strict=True,
    ):
        means = [s[k][metric]["mean"] for k in labels]
        errs = [s[k][metric]["spread"] / 2 for k in labels]
        ax.bar(
            [names[k] for k in labels],
            means,
            yerr=errs,
            capsize=6,
            color=[colors.get(k, "tab:gray") for k in labels],
        )
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    figures.save_figure(fig, path)
