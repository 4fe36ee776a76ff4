"""The demo's pictures and report: raw vs standardized actions, loss curves, evaluation bars,
and DIR/report.md, every number taken from the run's results."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from oxe_pipeline.app.plots import ACTION_LABELS
from oxe_pipeline.core import figures
from oxe_pipeline.io import rlds
from standardizers import expr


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
    labels = [k for k in ("curated", "unaligned", "learned", "mean_action") if k in s]
    names = {
        "curated": "curated\n(balanced)",
        "unaligned": "unaligned\ngripper",
        "learned": "learned\n+ QA",
        "mean_action": "mean\naction",
    }
    colors = {"curated": "tab:green", "unaligned": "tab:orange", "learned": "tab:blue"}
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
        f"Generated by `oxe demo` in {r['timings']['total'] / 60:.1f} minutes on this machine. Every number below comes from this run.",
        "",
        "## What ran",
        "",
        f"- Raw samples in the real RLDS schemas of {', '.join(f'`{n}`' for n in r['datasets'])} "
        "(different camera keys, image sizes, action layouts and gripper conventions), generated with no download.",
        "- Converted to the standard schema with Apache Beam, once with gripper alignment and once without (`--no-gripper-alignment`).",
        (
            "- The real BridgeData V2 sample was converted too (statistics below)."
            if r.get("real_bridge")
            else "- The real Bridge sample was not found (../shared absent), so it was skipped."
        ),
        f"- Model: **{c['model']}**, primary camera {c['image_size'][0]}x{c['image_size'][1]}, wrist {c['wrist_size'][0]}x{c['wrist_size'][1]}, "
        f"batch {c['batch_size']}, **{c['steps']} steps per run**, {c['runs']} runs (curated and learned mixtures with two seeds each, unaligned with the first). "
        f"The demo chose these to fit its time budget on this CPU ({c['why']}).",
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
        "Mean +- half the spread across the seeds (the unaligned mixture: one seed).",
        "",
        "| policy | action error | gripper accuracy |",
        "|---|---|---|",
    ]
    for label, key in (
        ("trained, curated (aligned gripper, size-balanced)", "curated"),
        ("trained, gripper alignment off", "unaligned"),
        ("trained, learned weights + QA filters", "learned"),
        ("mean-action baseline", "mean_action"),
    ):
        if key not in s:
            continue
        m, a = s[key]["action_mse"], s[key]["gripper_accuracy"]
        lines.append(
            f"| {label} | {m['mean']:.3f} +- {m['spread'] / 2:.3f} | {a['mean']:.1%} +- {a['spread'] / 2:.1%} |"
        )
    return lines + _per_dataset_table(s) + _per_dim_table(s) + _verdict_lines(s["verdict"])


def _per_dim_table(s: dict[str, Any]) -> list[str]:
    """Action error per dimension: which parts of the motion the policies have learned."""
    kinds = [k for k in ("learned", "curated", "unaligned", "mean_action") if k in s]
    dims = list(s["mean_action"]["per_dim"])
    lines = [
        "",
        "Per action dimension (normalized MSE on the good datasets, mean over seeds; a dimension "
        "the data never moves is 0; one near the mean action's is not learned yet):",
        "",
        "| dimension | " + " | ".join(k.replace("_", " ") for k in kinds) + " |",
        "|---" * (len(kinds) + 1) + "|",
    ]
    for d in dims:
        lines.append(f"| {d} | " + " | ".join(f"{s[k]['per_dim'][d]:.3f}" for k in kinds) + " |")
    return lines


def _per_dataset_table(s: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "Per dataset (mean over seeds):",
        "",
        "| dataset | curated error | curated gripper | unaligned gripper | mean-action error |",
        "|---|---|---|---|---|",
    ]
    for n in s["curated"]["datasets"]:
        lines.append(
            f"| {n} | {s['curated']['datasets'][n]['action_mse']:.3f} | {s['curated']['datasets'][n]['gripper_accuracy']:.1%} | "
            f"{s['unaligned']['datasets'][n]['gripper_accuracy']:.1%} | {s['mean_action']['datasets'][n]['action_mse']:.3f} |"
        )
    return lines


def _verdict_lines(v: dict[str, Any]) -> list[str]:
    def yes(key: str) -> str:
        return "yes" if v[key] else "no"

    return [
        "",
        "![evaluation](plots/evaluation.png)",
        "",
        "Verdict (by more than the spread across seeds):",
        f"- curated beats the mean-action baseline on action error: **{yes('beats_mean_action_on_error')}**",
        f"- curated beats the unaligned-gripper run on gripper accuracy: **{yes('beats_unaligned_on_gripper')}**",
        f"- curated beats the mean-action baseline on gripper accuracy: **{yes('beats_mean_action_on_gripper')}**",
        "",
        "Gripper alignment changes only the gripper dimension, so on translation and rotation the "
        "curated and unaligned runs should be alike: their action errors differ by "
        f"{v['motion_error_vs_unaligned']:+.3f}, "
        + (
            "within the seeds' spread."
            if v["motion_error_within_spread"]
            else "more than the seeds' spread (more training steps would settle it)."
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
        "| | learned + QA | balanced | gap |",
        "|---|---|---|---|",
    ]
    for key, label in (("mean_error", "mean error"), ("worst_dataset_error", "worst dataset")):
        x = v[key]
        lines.append(
            f"| {label} | {x['learned']['mean']:.3f} ({x['learned']['spread']:.3f}) | "
            f"{x['balanced']['mean']:.3f} ({x['balanced']['spread']:.3f}) | {x['gap']:+.3f} |"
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
