"""The demo's steps 5 and 6: train Octo policies on the curated and unaligned mixtures (the
model and steps chosen to fit the time budget), then evaluate them on held-out episodes against
a mean-action baseline. Importing this module loads JAX (octo_train.model)."""

from __future__ import annotations

import os
import shutil
import time
from typing import Any

import click
import numpy as np

from octo_train.config import TrainConfig, model_config
from octo_train.evaluate import episodes_as_samples, evaluate_mean_baseline, evaluate_policy
from octo_train.metrics import read_metrics
from octo_train.policy import OctoPolicy
from octo_train.text import text_encoder
from octo_train.train import Learner, prepare, spec_from_manifest, train
from oxe_pipeline.app import demo_report
from oxe_pipeline.app.demo_state import DEMO_DATASETS, DemoRun, say
from oxe_pipeline.stream import Stream
from oxe_pipeline.stream.manifest import load_manifest

# Steps a model needs on this scene to read the images (measured here at batch 16 with 16 noise
# draws per sample: octo-mini ~90% gripper accuracy after 1000 steps, octo-tiny ~97% after 1200).
STEPS_NEEDED = {"octo-tiny": 1200, "octo-mini": 1000, "dummy": 1000}
DIFFUSION_SAMPLES = 16
PROBE_STEPS = 9  # timed steps of the probe (the median: one slow spell does not set the plan)
# a real run's step over the probe's (the stream, logging, validation): measured 1.1-1.33
PROBE_OVERHEAD = 1.2
METRICS = ("action_mse", "gripper_accuracy")
KINDS = ("curated", "unaligned", "learned")  # size-balanced; gripper alignment off; Re-Mix + QA
# trained with every seed; the unaligned comparison (a gripper-accuracy gap far larger than the
# seeds' spread) runs with the first seed only, so that the others get more steps each
EVERY_SEED = ("curated", "learned")


def planned_runs(seeds) -> list[tuple[str, int]]:
    """The (mixture kind, seed) runs in training order: curated and learned for every seed, the
    unaligned mixture for the first one."""
    return [(k, s) for s in seeds for k in KINDS if k in EVERY_SEED or s == seeds[0]]


def train_policies(run: DemoRun) -> None:
    """6/7: choose the model and steps, then train each (mixture, seed) run; plot the losses."""
    seeds = run.seeds
    say(
        f"6/7 train on the CPU: curated and learned mixtures, seeds {', '.join(map(str, seeds))}; "
        f"unaligned, seed {seeds[0]}"
    )
    run.runs = planned_runs(seeds)
    overrides = {"diffusion_samples": DIFFUSION_SAMPLES}
    model, steps = _choose(run, overrides)
    for kind, seed in run.runs:
        run_dir = os.path.join(run.dir("runs"), f"{kind}_seed{seed}")
        shutil.rmtree(run_dir, ignore_errors=True)
        r = train(
            run.manifests[kind],
            run_dir,
            model=model,
            model_overrides=overrides,
            train_cfg=_train_config(steps, run.batch_size, seed),
            stream_overrides={"seed": seed},
        )
        run.run_dirs[(kind, seed)] = run_dir
        click.echo(
            f"  {kind} seed {seed}: loss {r.first_loss:.3f} -> {r.last_loss:.3f}, validation {r.val_loss}"
        )
    demo_report.plot_losses(
        {f"{k} seed {s}": read_metrics(p) for (k, s), p in run.run_dirs.items()},
        run.plot("loss_curves.png"),
    )
    run.lap("train")


def _choose(run: DemoRun, overrides: dict) -> tuple[str, int]:
    """The model and steps per run, recorded in results["choice"] and printed."""
    # evaluation and the report (measured: 51-55 s after 5 runs) and a margin
    reserve = 60 + 20 * len(run.runs)
    model, steps, why = choose_model(
        run.model,
        run.steps,
        run.manifests["curated"],
        run.batch_size,
        overrides,
        len(run.runs),
        run.deadline - time.time() - reserve,
    )
    size, wrist, batch = run.size, run.wrist, run.batch_size
    run.results["choice"] = {
        "model": model,
        "image_size": list(size),
        "wrist_size": list(wrist),
        "batch_size": batch,
        "steps": steps,
        "runs": len(run.runs),
        "why": why,
    }
    click.echo(
        f"  chosen: {model}, primary {size[0]}x{size[1]}, wrist {wrist[0]}x{wrist[1]}, batch {batch}, {steps} steps per run"
    )
    click.echo(f"  why: {why}")
    return model, steps


def _train_config(steps: int, batch_size: int, seed: int) -> TrainConfig:
    return TrainConfig(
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


def evaluate(run: DemoRun) -> None:
    """7/7: every trained run and the mean-action baseline on the held-out episodes."""
    say("7/7 evaluate on held-out episodes of the good datasets")
    first = OctoPolicy.load(run.run_dirs[run.runs[0]])
    spec = first.spec
    eval_samples = {n: episodes_as_samples(run.dataset("std_eval", n), spec) for n in DEMO_DATASETS}
    st = run.dataset_stats
    std = {n: np.asarray(st[n]["action"]["std"]) for n in DEMO_DATASETS}
    mean = {n: np.asarray(st[n]["action"]["mean"]) for n in DEMO_DATASETS}
    scores: dict[str, list] = {kind: [] for kind in KINDS}
    for (kind, seed), run_dir in run.run_dirs.items():
        policy = first if (kind, seed) == run.runs[0] else OctoPolicy.load(run_dir)
        scores[kind].append(evaluate_policy(policy, eval_samples, std, seed=seed))
    baseline = evaluate_mean_baseline(eval_samples, mean, std)
    run.results["evaluation"] = {**scores, "mean_action": baseline}
    run.results["summary"] = summarize(scores, baseline)
    demo_report.plot_eval(run.results["summary"], run.plot("evaluation.png"))


def choose_model(
    model, steps, manifest_path, batch, overrides, runs, budget_s
) -> tuple[str, int, str]:
    """(model, steps per run, the reason) for the training budget: octo-tiny when the steps it
    needs fit, else octo-mini, whose steps are then fitted to the budget."""
    if model != "auto" and steps is not None:
        return model, steps, "given on the command line"
    candidates = [model] if model != "auto" else ["octo-tiny", "octo-mini"]
    notes = []
    for name in candidates:
        per_step = time_a_step(manifest_path, name, batch, overrides)
        fit = int(max(budget_s, 60) / runs / per_step)
        need = STEPS_NEEDED.get(name, 1000)
        notes.append(
            f"{name} takes {per_step:.2f} s per step here, so {fit} steps per run fit and it needs about {need}"
        )
        if fit >= need or name == candidates[-1]:
            chosen = steps or max(20, min(fit, 2 * need))  # more steps, firmer comparisons
            return name, chosen, "; ".join(notes) + f": {name}, {chosen} steps"
    raise AssertionError("unreachable")


def time_a_step(
    manifest_path: str, model: str, batch_size: int, overrides: dict | None = None
) -> float:
    """Seconds per training step of this model on this machine (compiles once; the persistent
    compilation cache makes the real runs reuse it)."""
    import jax

    m = load_manifest(manifest_path)
    enc = text_encoder("use")
    spec = spec_from_manifest(m, enc.dim)
    learner = Learner(
        model_config(model, **(overrides or {})), spec, TrainConfig(batch_size=batch_size)
    )
    params, opt = learner.init()
    with Stream(m, batch_size=batch_size) as s:
        batches = [prepare(next(s), spec, enc) for _ in range(4)]
    params, opt, met = learner.train_step(params, opt, 0, *batches[0])
    jax.block_until_ready(met)
    times = []
    for i in range(PROBE_STEPS):
        t0 = time.perf_counter()
        params, opt, met = learner.train_step(params, opt, i + 1, *batches[1 + i % 3])
        jax.block_until_ready(met)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * PROBE_OVERHEAD


def summarize(scores: dict[str, list], baseline: dict) -> dict[str, Any]:
    """Mean and spread across seeds per policy and metric, the baseline alike, and the verdict."""
    out: dict[str, Any] = {kind: _over_seeds(runs) for kind, runs in scores.items()}
    out["mean_action"] = {
        **{m: {"mean": baseline[m], "spread": 0.0, "values": [baseline[m]]} for m in METRICS},
        "per_dim": baseline["per_dim"],
        "datasets": {n: {m: v[m] for m in METRICS} for n, v in baseline["datasets"].items()},
    }
    out["verdict"] = _verdict(out["curated"], out["unaligned"], out["mean_action"])
    if "learned" in out:
        out["learned_verdict"] = learned_verdict(scores["learned"], scores["curated"])
    return out


def learned_verdict(learned: list[dict], balanced: list[dict]) -> dict[str, Any]:
    """The learned (QA-filtered) mixture against the size-balanced one, per seed's scores on the
    good datasets: the mean action error and the worst dataset's, each with the seeds' spread;
    "better" only when the gap exceeds the larger spread (the strict reading of "by more than
    the spread across seeds"), "apart" when every learned seed is below every balanced one
    (the seeds' ranges do not overlap: the gap exceeds the mean of the two spreads)."""

    def stat(runs: list[dict], worst: bool) -> dict[str, float]:
        values = [
            max(r["datasets"][n]["action_mse"] for n in r["datasets"]) if worst else r["action_mse"]
            for r in runs
        ]
        return {"mean": float(np.mean(values)), "spread": float(np.ptp(values)), "values": values}

    out = {}
    for key, worst in (("mean_error", False), ("worst_dataset_error", True)):
        a, b = stat(learned, worst), stat(balanced, worst)
        gap = b["mean"] - a["mean"]
        out[key] = {
            "learned": a,
            "balanced": b,
            "gap": gap,
            "better": gap > max(a["spread"], b["spread"]),
            "apart": max(a["values"]) < min(b["values"]),
        }
    for verdict in ("better", "apart"):
        out[verdict] = out["mean_error"][verdict] and out["worst_dataset_error"][verdict]
    return out


def _over_seeds(runs: list[dict]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for metric in METRICS:
        values = [r[metric] for r in runs]
        out[metric] = {
            "mean": float(np.mean(values)),
            "spread": float(np.max(values) - np.min(values)),
            "values": values,
        }
    out["datasets"] = {
        n: {m: float(np.mean([r["datasets"][n][m] for r in runs])) for m in METRICS}
        for n in runs[0]["datasets"]
    }
    out["per_dim"] = {
        d: float(np.mean([r["per_dim"][d] for r in runs])) for d in runs[0]["per_dim"]
    }
    return out


def _verdict(c: dict, u: dict, b: dict) -> dict[str, Any]:
    spread_mse = max(c["action_mse"]["spread"], u["action_mse"]["spread"])
    spread_acc = max(c["gripper_accuracy"]["spread"], u["gripper_accuracy"]["spread"])
    return {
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
