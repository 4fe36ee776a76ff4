"""The demo's pictures and report: raw vs standardized actions, loss curves, evaluation bars,
and DIR/report.md, every number taken from the run's results."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from oxe_pipeline.app import demo_pairs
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


def write_report(out_dir: str, r: dict[str, Any]) -> str:
    """DIR/report.md from the run's results (every number is from this run)."""
    lines = [
        *_what_ran(r),
        *_datasets_section(r["statistics"]),
        *_mixture_section(r["stream"]),
        *_training_section(),
        *_evaluation_section(r["summary"]),
    ]
    if "learned_verdict" in r["summary"]:
        lines += _curation_section(r)
    if "pairs" in r["summary"]:
        lines += demo_pairs.pairs_table(r["summary"]["pairs"], r["seeds"])
    if "real bridge_dataset" in r["statistics"]:
        lines += _real_bridge_section()
    path = os.path.join(out_dir, "report.md")
    with open(path, "w") as f:
        f.write("\n".join(lines))
    return path


def _what_ran(r: dict[str, Any]) -> list[str]:
    c = r["choice"]
    return [
        "# oxe-pipeline demo report",
        "",
        f"Generated by `oxe demo` in {r['timings']['total'] / 60:.1f} minutes on this machine. Every number below comes from this run. "
        "What the runs compute (data, model, steps, seeds) is fixed by the demo's configuration, so the evaluation "
        "numbers are the same on any machine of this kind; only the timings (minutes, samples/s, seconds) depend on the machine.",
        "",
        "## What ran",
        "",
        f"- Raw samples in the real RLDS schemas of {', '.join(f'`{n}`' for n in r['datasets'])} "
        "(different camera keys, image sizes, action layouts and gripper conventions), generated with no download.",
        "- Converted to the standard schema with Apache Beam, with gripper alignment, and the good datasets once more without it (`--no-gripper-alignment`).",
        (
            "- The real BridgeData V2 sample was converted too (statistics below)."
            if r.get("real_bridge")
            else "- The real Bridge sample was not found (../shared absent), so it was skipped."
        ),
        f"- Model: **{c['model']}**, primary camera {c['image_size'][0]}x{c['image_size'][1]}, wrist {c['wrist_size'][0]}x{c['wrist_size'][1]}, "
        f"batch {c['batch_size']}, **{c['steps']} steps per run**, peak learning rate {c['learning_rate']:g} ({c['lr_schedule']}), "
        f"{c['diffusion_samples']} noise draws a sample; {c['runs']} runs: four kinds, each with every seed "
        f"({', '.join(str(x) for x in r['seeds'])}). The gripper-alignment ablation trains on the good datasets alone "
        "(aligned against unaligned); the curation comparison trains on the mixture with the bad dataset "
        "(Octo's size-balanced weights against the learned, QA-filtered ones).",
        f"- Speed on this machine: {c['probe_s_per_step']:.3f} s a step (probe), estimated {c['estimated_minutes']:.1f} min "
        f"against a {c['limit_minutes']:g}-minute limit.",
        "",
    ]


def _datasets_section(statistics: dict[str, dict]) -> list[str]:
    lines = [
        "## Datasets",
        "",
        "| dataset | episodes | transitions | episode length (min/median/max) | language frames | wrist camera | gripper open / closed |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, st in statistics.items():
        el, g = st["episode_length"], st["gripper"]
        lines.append(
            f"| {name} | {st['num_trajectories']} | {st['num_transitions']} | {el['min']}/{el['median']:g}/{el['max']} | "
            f"{st['language_frame_share']:.0%} | {st['wrist_share']:.0%} | {g.get('open_share', 0):.0%} / {g.get('closed_share', 0):.0%} |"
        )
    return lines + [
        "",
        "Action histograms per dataset, with the gripper as each dataset stores it and after standardization "
        "(left: the raw action components as each dataset stores them; middle: the standardized 7-D action; right: the raw gripper signal and the standardized gripper, 1 = open):",
        "",
        "![actions](plots/actions_before_after.png)",
        "",
    ]


def _mixture_section(stream: dict[str, Any]) -> list[str]:
    lines = [
        "## Mixture",
        "",
        "| dataset | target share | realized share (stream sample) |",
        "|---|---|---|",
    ]
    for sh in stream["shares"]:
        lines.append(f"| {sh['name']} | {sh['target']:.1%} | {sh['realized']:.1%} |")
    return lines + [
        "",
        f"Stream: {stream['samples_per_s']:.0f} samples/s, peak RSS {stream['peak_rss_mb']:.0f} MB.",
        "",
        "![shares](plots/mixture_shares.png)",
        "",
        "Some samples from the stream (history frames, goal image, wrist view, instruction):",
        "",
        "![samples](plots/samples.png)",
        "",
    ]


def _training_section() -> list[str]:
    return ["## Training", "", "![losses](plots/loss_curves.png)", ""]


def _evaluation_section(s: dict[str, Any]) -> list[str]:
    lines = [
        "## Evaluation on held-out episodes",
        "",
        "Action error: mean squared error of the first predicted action's translation and rotation, each dimension divided by the "
        "dataset's standard deviation. Gripper accuracy: the predicted gripper agrees with the recorded one on open (> 0.5) or closed. "
        "Mean +- half the spread across the seeds.",
        "",
        "| policy | action error | gripper accuracy |",
        "|---|---|---|",
    ]
    for key in (*POLICIES, "mean_action"):
        m, a = s[key]["action_mse"], s[key]["gripper_accuracy"]
        lines.append(
            f"| {SHORT[key]} | {m['mean']:.3f} +- {m['spread'] / 2:.3f} | {a['mean']:.1%} +- {a['spread'] / 2:.1%} |"
        )
    return lines + _per_dataset_table(s) + _per_dim_table(s) + _verdict_lines(s)


def _per_dim_table(s: dict[str, Any]) -> list[str]:
    """Action error per dimension: which parts of the motion the policies have learned."""
    kinds = [k for k in (*POLICIES, "mean_action") if k in s]
    dims = list(s["mean_action"]["per_dim"])
    lines = [
        "",
        "Per action dimension (normalized MSE on the good datasets, mean over seeds; a dimension "
        "the data never moves is 0; one near the mean action's is not learned):",
        "",
        "| dimension | " + " | ".join(SHORT[k] for k in kinds) + " |",
        "|---" * (len(kinds) + 1) + "|",
    ]
    for d in dims:
        lines.append(f"| {d} | " + " | ".join(f"{s[k]['per_dim'][d]:.3f}" for k in kinds) + " |")
    return lines


def _per_dataset_table(s: dict[str, Any]) -> list[str]:
    kinds = (*POLICIES, "mean_action")
    lines = [
        "",
        "Per dataset (mean over seeds), action error / gripper accuracy:",
        "",
        "| dataset | " + " | ".join(SHORT[k] for k in kinds) + " |",
        "|---" * (len(kinds) + 1) + "|",
    ]
    for n in s["curated"]["datasets"]:
        cells = [
            f"{s[k]['datasets'][n]['action_mse']:.3f} / {s[k]['datasets'][n]['gripper_accuracy']:.0%}"
            for k in kinds
        ]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return lines


def _effect(g: dict[str, Any]) -> str:
    """A comparison's effect: the gap between the means and the larger seed spread."""
    return f"gap {g['gap']:+.3f}, spread {g['spread']:.3f}"


def _verdict_lines(s: dict[str, Any]) -> list[str]:
    v, head = s["verdict"], s["verdicts"]

    def yes(flag: bool) -> str:
        return "yes" if flag else "no"

    dims = ", ".join(f"{d} {_effect(g)}" for d, g in v["per_dim"].items())
    grip = v["gripper"]
    return [
        "",
        "![evaluation](plots/evaluation.png)",
        "",
        "Verdicts, each by more than the spread across seeds (the gap between the means must exceed "
        "the larger of the two sides' spreads, max - min):",
        "",
        f"1. the policy trained on the curated good datasets beats the mean action on action error, overall "
        f"({_effect(v['error'])}) and on every dimension that moves ({dims}): **{yes(head['trained_beats_mean_action'])}**",
        f"2. gripper alignment beats no alignment on gripper accuracy, the good datasets alone "
        f"({1 - grip['better_side']['mean']:.1%} against {1 - grip['worse_side']['mean']:.1%}, {_effect(grip)}): "
        f"**{yes(head['aligned_beats_unaligned_on_gripper'])}**",
        f"3. the learned + QA-filtered weights beat size-balancing on the good datasets' held-out error, in the mean and "
        f"for the worst dataset (below): **{yes(head['learned_beats_balanced'])}**",
        "",
        "Gripper alignment changes only the gripper dimension, so on translation and rotation the "
        "aligned and unaligned runs should be alike: their action errors differ by "
        f"{v['motion_error_vs_unaligned']:+.3f}, "
        + (
            "within the seeds' spread."
            if v["motion_error_within_spread"]
            else "more than the seeds' spread."
        ),
        "",
    ]


def _curation_section(r: dict[str, Any]) -> list[str]:
    """The bad dataset: what `oxe qa` found of what was planted, the learned weights, and the
    learned (QA-filtered) mixture against the size-balanced one on the good datasets."""
    q, learned, v = r["qa"], r["learned"], r["summary"]["learned_verdict"]
    bad = q["bad_dataset"]
    lines = [
        "## Curation that learns: a bad dataset in the mixture",
        "",
        f"`{bad}` was generated in its real schema with most episodes' actions replaced by noise "
        "nothing in the images explains, some episodes exact copies of others and some holding still "
        "for a stretch. It has the most episodes, so size balancing gives it a large share "
        f"({r['qa'].get('balanced_share', 0):.0%} of the samples).",
        "",
        "`oxe qa` on the converted data (flagged episodes per dataset):",
        "",
        "| dataset | episodes | flagged (by check) |",
        "|---|---|---|",
    ]
    for name, d in q["datasets"].items():
        flagged = ", ".join(f"{k} {n}" for k, n in d["flagged"].items() if n) or "none"
        lines.append(f"| {name} | {d['episodes']} | {flagged} |")
    lines += ["", f"Against what was planted in `{bad}`:", ""]
    for flag, s in q["planted"].items():
        lines.append(
            f"- {flag}: {s['planted']} planted, {s['flagged']} flagged: precision {s['precision']:.2f}, recall {s['recall']:.2f}"
        )
    rem = learned["qa_removed"]
    lines += [
        "",
        "![qa](plots/qa_summary.png)",
        "",
        f"`oxe mix learn` (Re-Mix, {learned['config']['model']} model, {learned['config']['reference_steps']} reference + "
        f'{learned["config"]["proxy_steps"]} proxy steps) on the mixture with `exclude_qa = ["duplicate", "idle"]` '
        f"(which left {rem['episodes']} episodes, {rem['frames']} frames, of `{bad}` out):",
        "",
        "| dataset | initial share (size-balanced, QA-filtered) | learned share | ratio |",
        "|---|---|---|---|",
    ]
    for d in learned["datasets"]:
        lines.append(
            f"| {d['name']} | {d['initial']:.1%} | {d['learned']:.1%} | {d['ratio']:.2f} |"
        )
    good = 1.0 - q.get("balanced_share", 0.0), 1.0 - learned["weights"].get(bad, 0.0)
    lines += [
        "",
        "![weights](plots/learned_weights.png)",
        "",
        f"Good datasets' share of the training samples: {good[0]:.0%} size-balanced, "
        f"{good[1]:.0%} learned + QA.",
        "",
        *_learned_vs_balanced(v, r["summary"]["mean_action"]),
    ]
    return lines


def _learned_vs_balanced(v: dict[str, Any], baseline: dict[str, Any]) -> list[str]:
    lines = [
        "Held-out action error on the good datasets, trained on the learned (QA-filtered) mixture "
        "against the size-balanced one (same model, steps and seeds; mean over seeds, spread in brackets):",
        "",
        "| | learned + QA | balanced | gap | larger spread |",
        "|---|---|---|---|---|",
    ]
    for key, label in (("mean_error", "mean error"), ("worst_dataset_error", "worst dataset")):
        x = v[key]
        lines.append(
            f"| {label} | {x['learned']['mean']:.3f} ({x['learned']['spread']:.3f}) | "
            f"{x['balanced']['mean']:.3f} ({x['balanced']['spread']:.3f}) | {x['gap']:+.3f} | {x['spread']:.3f} |"
        )
    worst = max(d["action_mse"] for d in baseline["datasets"].values())
    lines += [
        "",
        f"The mean-action baseline: {baseline['action_mse']['mean']:.3f} mean error, "
        f"{worst:.3f} for its worst dataset.",
    ]
    verdict = "yes" if v["better"] else "no"
    apart = "yes" if v.get("apart") else "no"
    return lines + [
        "",
        f"Verdict: the learned mixture is better in the mean and for the worst dataset, by more than the spread across seeds: **{verdict}**.",
        "",
        f"Every learned seed below every balanced seed, in the mean and for the worst dataset (the seeds' ranges apart): **{apart}**.",
        "",
    ]


def _real_bridge_section() -> list[str]:
    return [
        "## The real Bridge sample, standardized",
        "",
        "![real](plots/real_bridge_statistics.png)",
        "",
    ]
