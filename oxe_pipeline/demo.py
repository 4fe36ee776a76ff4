"""`oxe demo`: the whole job on a built-in default, no downloads, with a report.

1. generate raw samples in the real schemas of three OXE datasets whose conventions differ
   (bridge_dataset: continuous gripper, actions relabelled from state; fractal20220817_data:
   relative +-1 gripper commands, actions in a dict; taco_play: -1/+1 gripper with +1 open,
   wrist camera), plus held-out episodes for evaluation;
2. convert them (Beam) with gripper alignment, and once more without it (the debugging
   option), and the real Bridge sample when ../shared has it;
3. inspect: statistics, the mixture's shares;
4. build a weighted mixture and its manifest; picture some samples;
5. train octo-tiny on the CPU on the curated and the unaligned mixtures, two seeds each;
6. evaluate on held-out episodes against a mean-action baseline; write DIR/report.md.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from typing import Any

import click
import numpy as np

from oxe_pipeline import paths

DEMO_DATASETS = ("bridge_dataset", "fractal20220817_data", "taco_play")
MIXTURE = """name = "demo"
description = "Three OXE datasets with different conventions, size-balanced (Octo's recipe)."
balance = true
rules = ["require_images", "require_eef_delta"]

[[datasets]]
name = "bridge_dataset"

[[datasets]]
name = "fractal20220817_data"

[[datasets]]
name = "taco_play"
diverse = true
"""


def _say(step: str) -> None:
    click.secho(f"\n== {step}", bold=True)


def run_demo(
    out_dir: str,
    *,
    minutes: float = 15.0,
    model: str = "auto",
    steps: int | None = None,
    episodes: int = 40,
    eval_episodes: int = 6,
    seeds: tuple[int, ...] = (0, 1),
    image_size: int = 64,
    batch_size: int = 16,
) -> dict[str, Any]:
    """Run the demo into ``out_dir`` within about ``minutes``; returns the report's numbers."""
    from oxe_pipeline import convert, manifest, samples, stats
    from standardizers import registry

    t_start = time.time()
    deadline = t_start + minutes * 60
    os.makedirs(out_dir, exist_ok=True)
    d = {
        k: os.path.join(out_dir, k)
        for k in ("raw", "raw_eval", "std", "std_unaligned", "std_eval", "runs", "plots")
    }
    for path in d.values():
        os.makedirs(path, exist_ok=True)
    results: dict[str, Any] = {"datasets": list(DEMO_DATASETS), "timings": {}}

    _say(f"1/6 generate raw samples in the real schemas of {', '.join(DEMO_DATASETS)}")
    raw = {}
    for name in DEMO_DATASETS:
        raw[name] = samples.generate_dataset(
            name, d["raw"], episodes={"train": episodes}, seed=0, length=(18, 26)
        )
        samples.generate_dataset(
            name, d["raw_eval"], episodes={"train": eval_episodes}, seed=1000, length=(18, 26)
        )
        click.echo(f"  {raw[name]}")
    results["timings"]["generate"] = time.time() - t_start

    _say("2/6 convert to the standard schema (Beam), aligned and (for comparison) unaligned")
    size = (image_size, image_size)
    wrist = (image_size // 2, image_size // 2)
    opts = convert.ConvertOptions(image_size=size, wrist_size=wrist, overwrite=True)
    for name in DEMO_DATASETS:
        std = registry.get(name)
        convert.convert(std, raw[name], d["std"], opts)
        convert.convert(
            std,
            raw[name],
            d["std_unaligned"],
            convert.ConvertOptions(
                image_size=size,
                wrist_size=wrist,
                overwrite=True,
                align_gripper=False,
                progress=False,
            ),
        )
        convert.convert(
            std,
            os.path.join(d["raw_eval"], name, _version(d["raw_eval"], name)),
            d["std_eval"],
            convert.ConvertOptions(
                image_size=size, wrist_size=wrist, overwrite=True, progress=False
            ),
        )
    real = paths.real_bridge_sample()
    if real:
        r = convert.convert(
            registry.get("bridge_dataset"), real, os.path.join(out_dir, "std_real_bridge"), opts
        )
        results["real_bridge"] = r.path
        click.echo(f"  real Bridge sample: {r.path}")
    results["timings"]["convert"] = time.time() - t_start

    _say("3/6 inspect: statistics and the mixture's sampling shares")
    from mixtures import load_mixture
    from mixtures.resolve import resolve
    from oxe_pipeline import inspection, plots

    mix_file = os.path.join(out_dir, "demo_mixture.toml")
    with open(mix_file, "w") as f:
        f.write(MIXTURE)
    dataset_stats = {}
    for name in DEMO_DATASETS:
        path = os.path.join(d["std"], name, _version(d["std"], name))
        st, _ = stats.load_statistics(path)
        dataset_stats[name] = st
        click.echo(f"  {name}:{inspection.dataset_report(path, st, True).splitlines()[1]}")
    res = resolve(load_mixture(mix_file), d["std"])
    click.echo(inspection.mixture_report(res))
    plots.plot_mixture_shares(
        res.as_json()["datasets"],
        os.path.join(d["plots"], "mixture_shares.png"),
        title="demo mixture: sampling shares",
    )
    _plot_before_after(
        {
            n: (
                raw_action_columns(raw[n], registry.get(n)),
                standardized_actions(os.path.join(d["std"], n, _version(d["std"], n))),
            )
            for n in DEMO_DATASETS
        },
        os.path.join(d["plots"], "actions_before_after.png"),
    )
    real_stats = None
    if real:
        real_stats, _ = stats.load_statistics(results["real_bridge"])
        plots.plot_dataset_statistics(
            real_stats,
            os.path.join(d["plots"], "real_bridge_statistics.png"),
            title="real BridgeData V2 sample, standardized",
        )

    _say("4/6 build the weighted mixture's manifest (curated, and unaligned for comparison)")
    stream = {
        "image_sizes": {"primary": list(size), "wrist": list(wrist)},
        "shuffle_buffer": 2000,
        "batch_size": batch_size,
    }
    manifests = {}
    for kind, data_dir in (("curated", d["std"]), ("unaligned", d["std_unaligned"])):
        m = manifest.build_manifest(mix_file, data_dir, stream)
        manifests[kind] = os.path.join(out_dir, f"manifest_{kind}.json")
        manifest.write_manifest(m, manifests[kind])
        click.echo(
            f"  {manifests[kind]}: "
            + ", ".join(f"{x['name']} {x['weight']:.0%}" for x in m["datasets"])
        )
    from oxe_pipeline.sampling import sample_stream

    report = sample_stream(
        manifests["curated"], batches=30, grid=os.path.join(d["plots"], "samples.png")
    )
    results["stream"] = {
        "samples_per_s": report["samples_per_s"],
        "peak_rss_mb": report["peak_rss_mb"],
        "shares": report["shares"],
    }
    results["timings"]["inspect_mix"] = time.time() - t_start

    _say(
        f"5/6 train on the CPU: curated and unaligned mixtures, seeds {', '.join(map(str, seeds))}"
    )
    from octo_train.config import TrainConfig
    from octo_train.train import read_metrics, train

    runs = [(kind, seed) for seed in seeds for kind in ("curated", "unaligned")]
    overrides = {"diffusion_samples": DIFFUSION_SAMPLES}
    reserve = 60 + 25 * len(runs)  # evaluation and the report
    model, steps, why = _choose_model(
        model,
        steps,
        manifests["curated"],
        batch_size,
        overrides,
        len(runs),
        deadline - time.time() - reserve,
    )
    results["choice"] = {
        "model": model,
        "image_size": list(size),
        "wrist_size": list(wrist),
        "batch_size": batch_size,
        "steps": steps,
        "runs": len(runs),
        "why": why,
    }
    click.echo(
        f"  chosen: {model}, primary {size[0]}x{size[1]}, wrist {wrist[0]}x{wrist[1]}, batch {batch_size}, {steps} steps per run"
    )
    click.echo(f"  why: {why}")
    run_dirs = {}
    for kind, seed in runs:
        run_dir = os.path.join(d["runs"], f"{kind}_seed{seed}")
        shutil.rmtree(run_dir, ignore_errors=True)
        cfg = TrainConfig(
            steps=steps,
            batch_size=batch_size,
            learning_rate=1e-3,
            warmup_steps=max(10, steps // 10),
            eval_every=max(10, steps // 5),
            eval_batches=2,
            checkpoint_every=steps,
            log_every=max(1, steps // 50),
            seed=seed,
        )
        stream_overrides = {"seed": seed}
        r = train(
            manifests[kind],
            run_dir,
            model=model,
            model_overrides=overrides,
            train_cfg=cfg,
            stream_overrides=stream_overrides,
        )
        run_dirs[(kind, seed)] = run_dir
        click.echo(
            f"  {kind} seed {seed}: loss {r.first_loss:.3f} -> {r.last_loss:.3f}, validation {r.val_loss}"
        )
    _plot_losses(
        {f"{k} seed {s}": read_metrics(p) for (k, s), p in run_dirs.items()},
        os.path.join(d["plots"], "loss_curves.png"),
    )
    results["timings"]["train"] = time.time() - t_start

    _say("6/6 evaluate on held-out episodes")
    from octo_train.evaluate import evaluate_mean_baseline, evaluate_policy
    from octo_train.model import ModelSpec
    from octo_train.policy import OctoPolicy

    first = OctoPolicy.load(run_dirs[runs[0]])
    spec: ModelSpec = first.spec
    from octo_train.evaluate import episodes_as_samples

    eval_samples = {
        n: episodes_as_samples(os.path.join(d["std_eval"], n, _version(d["std_eval"], n)), spec)
        for n in DEMO_DATASETS
    }
    std = {n: np.asarray(dataset_stats[n]["action"]["std"]) for n in DEMO_DATASETS}
    mean = {n: np.asarray(dataset_stats[n]["action"]["mean"]) for n in DEMO_DATASETS}
    scores: dict[str, list] = {"curated": [], "unaligned": []}
    for (kind, seed), run_dir in run_dirs.items():
        policy = first if (kind, seed) == runs[0] else OctoPolicy.load(run_dir)
        scores[kind].append(evaluate_policy(policy, eval_samples, std, seed=seed))
    baseline = evaluate_mean_baseline(eval_samples, mean, std)
    results["evaluation"] = {
        "curated": scores["curated"],
        "unaligned": scores["unaligned"],
        "mean_action": baseline,
    }
    results["summary"] = _summary(scores, baseline)
    _plot_eval(results["summary"], os.path.join(d["plots"], "evaluation.png"))
    results["timings"]["total"] = time.time() - t_start
    results["statistics"] = {n: _small_stats(s) for n, s in dataset_stats.items()}
    if real_stats:
        results["statistics"]["real bridge_dataset"] = _small_stats(real_stats)
    with open(os.path.join(out_dir, "results.json"), "w") as f:
        json.dump(results, f, indent=2, default=float)
    report = write_report(out_dir, results)
    _print_summary(results["summary"])
    click.secho(f"\ndone in {results['timings']['total'] / 60:.1f} min: {report}", fg="green")
    return results


def _version(data_dir: str, name: str) -> str:
    base = os.path.join(data_dir, name)
    return sorted(v for v in os.listdir(base) if not v.startswith("."))[-1]


# Steps a model needs on this scene to read the images (measured here at batch 16 with 16 noise
# draws per sample: octo-mini ~90% gripper accuracy after 1000 steps, octo-tiny ~97% after 1200).
STEPS_NEEDED = {"octo-tiny": 1200, "octo-mini": 1000, "dummy": 1000}
DIFFUSION_SAMPLES = 16


def _choose_model(
    model, steps, manifest_path, batch, overrides, runs, budget_s
) -> tuple[str, int, str]:
    """(model, steps per run, the reason) for the training budget: octo-tiny when the steps it
    needs fit, else octo-mini, whose steps are then fitted to the budget."""
    if model != "auto" and steps is not None:
        return model, steps, "given on the command line"
    candidates = [model] if model != "auto" else ["octo-tiny", "octo-mini"]
    notes = []
    for name in candidates:
        per_step = _time_a_step(manifest_path, name, batch, overrides)
        fit = int(max(budget_s, 60) / runs / per_step)
        need = STEPS_NEEDED.get(name, 1000)
        notes.append(
            f"{name} takes {per_step:.2f} s per step here, so {fit} steps per run fit and it needs about {need}"
        )
        if fit >= need or name == candidates[-1]:
            chosen = steps or max(20, min(fit, need + need // 4))
            return name, chosen, "; ".join(notes) + f": {name}, {chosen} steps"
    raise AssertionError("unreachable")


def _time_a_step(
    manifest_path: str, model: str, batch_size: int, overrides: dict | None = None
) -> float:
    """Seconds per training step of this model on this machine (compiles once; the persistent
    compilation cache makes the real runs reuse it)."""
    import jax

    from octo_train import train as T
    from octo_train.config import TrainConfig, model_config
    from octo_train.text import text_encoder
    from oxe_pipeline.manifest import load_manifest
    from oxe_pipeline.stream import Stream

    m = load_manifest(manifest_path)
    enc = text_encoder("use")
    spec = T.spec_from_manifest(m, enc.dim)
    learner = T.Learner(
        model_config(model, **(overrides or {})), spec, TrainConfig(batch_size=batch_size)
    )
    params, opt = learner.init()
    with Stream(m, batch_size=batch_size) as s:
        batches = [T.prepare(next(s), spec, enc) for _ in range(4)]
    params, opt, met = learner.train_step(params, opt, 0, *batches[0])
    jax.block_until_ready(met)
    t0 = time.perf_counter()
    for i, b in enumerate(batches[1:]):
        params, opt, met = learner.train_step(params, opt, i + 1, *b)
    jax.block_until_ready(met)
    return (time.perf_counter() - t0) / 3 * 1.1  # + the stream and logging


def _summary(scores: dict[str, list], baseline: dict) -> dict[str, Any]:
    out = {}
    for kind, runs in scores.items():
        for metric in ("action_mse", "gripper_accuracy"):
            values = [r[metric] for r in runs]
            out.setdefault(kind, {})[metric] = {
                "mean": float(np.mean(values)),
                "spread": float(np.max(values) - np.min(values)),
                "values": values,
            }
        out[kind]["datasets"] = {
            n: {
                m: float(np.mean([r["datasets"][n][m] for r in runs]))
                for m in ("action_mse", "gripper_accuracy")
            }
            for n in runs[0]["datasets"]
        }
    out["mean_action"] = {
        "action_mse": {
            "mean": baseline["action_mse"],
            "spread": 0.0,
            "values": [baseline["action_mse"]],
        },
        "gripper_accuracy": {
            "mean": baseline["gripper_accuracy"],
            "spread": 0.0,
            "values": [baseline["gripper_accuracy"]],
        },
        "datasets": {
            n: {m: v[m] for m in ("action_mse", "gripper_accuracy")}
            for n, v in baseline["datasets"].items()
        },
    }
    c, u, b = out["curated"], out["unaligned"], out["mean_action"]
    spread_mse = max(c["action_mse"]["spread"], u["action_mse"]["spread"])
    spread_acc = max(c["gripper_accuracy"]["spread"], u["gripper_accuracy"]["spread"])
    out["verdict"] = {
        "beats_mean_action_on_error": c["action_mse"]["mean"] + spread_mse
        < b["action_mse"]["mean"],
        "beats_unaligned_on_gripper": c["gripper_accuracy"]["mean"] - spread_acc
        > u["gripper_accuracy"]["mean"],
        "beats_mean_action_on_gripper": c["gripper_accuracy"]["mean"] - spread_acc
        > b["gripper_accuracy"]["mean"],
        # alignment only touches the gripper, so the two trained runs should move alike
        "motion_error_vs_unaligned": c["action_mse"]["mean"] - u["action_mse"]["mean"],
        "motion_error_within_spread": abs(c["action_mse"]["mean"] - u["action_mse"]["mean"])
        <= c["action_mse"]["spread"] + u["action_mse"]["spread"],
    }
    return out


def _small_stats(st: dict) -> dict:
    return {k: st[k] for k in ("num_trajectories", "num_transitions")} | {
        "episode_length": {k: st["episode_length"][k] for k in ("min", "median", "max")},
        "language_frame_share": st["language"]["frame_share"],
        "wrist_share": st["cameras"]["wrist_share"],
        "gripper": {k: v for k, v in st["gripper"].get("6", {}).items() if k != "histogram"},
    }


def _print_summary(s: dict) -> None:
    click.echo(f"  {'policy':28} {'action error (norm. MSE)':>26} {'gripper accuracy':>18}")
    for label, key in (
        ("curated (aligned gripper)", "curated"),
        ("unaligned gripper", "unaligned"),
        ("mean action", "mean_action"),
    ):
        m, a = s[key]["action_mse"], s[key]["gripper_accuracy"]
        click.echo(
            f"  {label:28} {m['mean']:>18.3f} +- {m['spread'] / 2:.3f} {a['mean']:>12.1%} +- {a['spread'] / 2:.1%}"
        )


def _episodes(path: str, limit: int):
    from oxe_pipeline import rlds

    source = rlds.open_source(path)
    parser = rlds.EpisodeParser(source.features)
    n = 0
    for shard in source.shards[source.splits[0]]:
        for record in rlds.read_records(shard.path):
            yield parser.parse(record)
            n += 1
            if n >= limit:
                return


def raw_action_columns(source_path: str, std, limit: int = 40) -> dict[str, np.ndarray]:
    """The raw actions of a source dataset as stored, no image decoded: {label: values [N]} for
    every float component under ``action`` (e.g. ``world_vector[0]``), plus ``raw gripper``:
    the signal the standardizer's gripper rule reads."""
    from standardizers import expr

    grip = next((p for _, p, _ in std.action.parts if hasattr(p, "rule")), None)
    cols: dict[str, list] = {}
    for ep in _episodes(source_path, limit):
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
    return np.concatenate([ep["steps"]["action"] for ep in _episodes(path, limit)])


def _plot_before_after(data: dict[str, tuple[dict, np.ndarray]], path: str) -> None:
    """Per dataset (rows): raw action components as stored, the standardized 7-D action, and
    the gripper before and after its rule."""
    from oxe_pipeline.plots import ACTION_LABELS, _plt, _save

    plt = _plt()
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
    _save(fig, path)


def _plot_losses(metrics: dict[str, list], path: str) -> None:
    from oxe_pipeline.plots import _plt, _save

    plt = _plt()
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
    _save(fig, path)


def _plot_eval(s: dict, path: str) -> None:
    from oxe_pipeline.plots import _plt, _save

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    labels = ["curated", "unaligned", "mean_action"]
    names = ["curated", "unaligned\ngripper", "mean\naction"]
    for ax, metric, title in zip(
        axes,
        ("action_mse", "gripper_accuracy"),
        ("action error (normalized MSE, lower is better)", "gripper accuracy (higher is better)"),
        strict=True,
    ):
        means = [s[k][metric]["mean"] for k in labels]
        errs = [s[k][metric]["spread"] / 2 for k in labels]
        ax.bar(names, means, yerr=errs, capsize=6, color=["tab:green", "tab:orange", "tab:gray"])
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def write_report(out_dir: str, r: dict[str, Any]) -> str:
    """DIR/report.md from the run's results (every number is from this run)."""
    s, c = r["summary"], r["choice"]
    lines = [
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
        f"batch {c['batch_size']}, **{c['steps']} steps per run**, {c['runs']} runs (curated and unaligned, two seeds each). "
        f"The demo chose these to fit its time budget on this CPU ({c['why']}).",
        "",
        "## Datasets",
        "",
        "| dataset | episodes | transitions | episode length (min/median/max) | language frames | wrist camera | gripper open / closed |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, st in r["statistics"].items():
        el, g = st["episode_length"], st["gripper"]
        lines.append(
            f"| {name} | {st['num_trajectories']} | {st['num_transitions']} | {el['min']}/{el['median']:g}/{el['max']} | "
            f"{st['language_frame_share']:.0%} | {st['wrist_share']:.0%} | {g.get('open_share', 0):.0%} / {g.get('closed_share', 0):.0%} |"
        )
    lines += [
        "",
        "Action histograms per dataset, with the gripper as each dataset stores it and after standardization "
        "(left: the raw action components as each dataset stores them; middle: the standardized 7-D action; right: the raw gripper signal and the standardized gripper, 1 = open):",
        "",
        "![actions](plots/actions_before_after.png)",
        "",
        "## Mixture",
        "",
        "| dataset | target share | realized share (stream sample) |",
        "|---|---|---|",
    ]
    for sh in r["stream"]["shares"]:
        lines.append(f"| {sh['name']} | {sh['target']:.1%} | {sh['realized']:.1%} |")
    lines += [
        "",
        f"Stream: {r['stream']['samples_per_s']:.0f} samples/s, peak RSS {r['stream']['peak_rss_mb']:.0f} MB.",
        "",
        "![shares](plots/mixture_shares.png)",
        "",
        "Some samples from the stream (history frames, goal image, wrist view, instruction):",
        "",
        "![samples](plots/samples.png)",
        "",
        "## Training",
        "",
        "![losses](plots/loss_curves.png)",
        "",
        "## Evaluation on held-out episodes",
        "",
        "Action error: mean squared error of the first predicted action's translation and rotation, each dimension divided by the "
        "dataset's standard deviation. Gripper accuracy: the predicted gripper agrees with the recorded one on open (> 0.5) or closed. "
        "Mean +- half the spread across the two seeds.",
        "",
        "| policy | action error | gripper accuracy |",
        "|---|---|---|",
    ]
    for label, key in (
        ("trained, curated (aligned gripper)", "curated"),
        ("trained, gripper alignment off", "unaligned"),
        ("mean-action baseline", "mean_action"),
    ):
        m, a = s[key]["action_mse"], s[key]["gripper_accuracy"]
        lines.append(
            f"| {label} | {m['mean']:.3f} +- {m['spread'] / 2:.3f} | {a['mean']:.1%} +- {a['spread'] / 2:.1%} |"
        )
    lines += [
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
    v = s["verdict"]
    lines += [
        "",
        "![evaluation](plots/evaluation.png)",
        "",
        "Verdict (by more than the spread across seeds):",
        f"- curated beats the mean-action baseline on action error: **{'yes' if v['beats_mean_action_on_error'] else 'no'}**",
        f"- curated beats the unaligned-gripper run on gripper accuracy: **{'yes' if v['beats_unaligned_on_gripper'] else 'no'}**",
        f"- curated beats the mean-action baseline on gripper accuracy: **{'yes' if v['beats_mean_action_on_gripper'] else 'no'}**",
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
    if "real bridge_dataset" in r["statistics"]:
        lines += [
            "## The real Bridge sample, standardized",
            "",
            "![real](plots/real_bridge_statistics.png)",
            "",
        ]
    path = os.path.join(out_dir, "report.md")
    with open(path, "w") as f:
        f.write("\n".join(lines))
    return path
