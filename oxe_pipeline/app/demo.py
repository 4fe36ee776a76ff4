"""`oxe demo`: the whole job on a built-in default, no downloads, with a report.

1. generate raw samples in the real schemas of three OXE datasets whose conventions differ
   (bridge_dataset: continuous gripper, actions relabelled from state; fractal20220817_data:
   relative +-1 gripper commands, actions in a dict; taco_play: -1/+1 gripper with +1 open,
   wrist camera), plus held-out episodes for evaluation;
2. convert them (Beam) with gripper alignment, and once more without it (the debugging
   option), and the real Bridge sample when ../shared has it;
3. inspect: statistics, the mixture's shares;
4. build a weighted mixture and its manifest; picture some samples;
5. train an Octo policy on the CPU (octo-tiny when its steps fit the budget, else octo-mini) on
   the curated and the unaligned mixtures, two seeds each;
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

from oxe_pipeline.app import demo_report
from oxe_pipeline.core import paths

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
    from oxe_pipeline import convert, stats
    from oxe_pipeline.stream import manifest
    from oxe_pipeline.synth import samples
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
            _dataset(d["raw_eval"], name),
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
    from oxe_pipeline.app import inspection, plots

    mix_file = os.path.join(out_dir, "demo_mixture.toml")
    with open(mix_file, "w") as f:
        f.write(MIXTURE)
    dataset_stats = {}
    for name in DEMO_DATASETS:
        path = _dataset(d["std"], name)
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
    demo_report.plot_before_after(
        {
            n: (
                demo_report.raw_action_columns(raw[n], registry.get(n)),
                demo_report.standardized_actions(_dataset(d["std"], n)),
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
    from oxe_pipeline.stream.report import sample_stream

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
    from octo_train.metrics import read_metrics
    from octo_train.train import train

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
    demo_report.plot_losses(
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

    eval_samples = {n: episodes_as_samples(_dataset(d["std_eval"], n), spec) for n in DEMO_DATASETS}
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
    demo_report.plot_eval(results["summary"], os.path.join(d["plots"], "evaluation.png"))
    results["timings"]["total"] = time.time() - t_start
    results["statistics"] = {n: _small_stats(s) for n, s in dataset_stats.items()}
    if real_stats:
        results["statistics"]["real bridge_dataset"] = _small_stats(real_stats)
    with open(os.path.join(out_dir, "results.json"), "w") as f:
        json.dump(results, f, indent=2, default=float)
    report = demo_report.write_report(out_dir, results)
    _print_summary(results["summary"])
    click.secho(f"\ndone in {results['timings']['total'] / 60:.1f} min: {report}", fg="green")
    return results


# Steps a model needs on this scene to read the images (measured here at batch 16 with 16 noise
# draws per sample: octo-mini ~90% gripper accuracy after 1000 steps, octo-tiny ~97% after 1200).
def _dataset(data_dir: str, name: str) -> str:
    """DATA_DIR/NAME/VERSION of a dataset the demo wrote (its newest version)."""
    from mixtures.resolve import find_in_data_dir

    return find_in_data_dir(data_dir, name)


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
    from oxe_pipeline.stream import Stream
    from oxe_pipeline.stream.manifest import load_manifest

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
