"""The demo's steps 6 and 7: train Octo policies (the model and steps fixed by the demo's
configuration) on the good datasets aligned and unaligned and on the mixture with the bad
dataset size-balanced and learned + QA-filtered, then evaluate them on held-out episodes against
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

# What every training run of the demo computes, fixed here (and the model and steps in
# demo_state) and never by a clock, so the same seeds give the same numbers on any machine;
# only the timings differ. Chosen on the demo's world (synth/scene.py) on a 2-core CPU without
# tcmalloc: octo-micro at 64x64, batch 16, 16 noise draws, peak rate 2e-3 with a cosine decay
# learns x, y, z, yaw and the gripper of the good datasets within 1500 steps (held-out error
# about a third of the mean action's; at 1000 steps the rsqrt decay from 1e-3 gave 0.28 against
# the cosine's 0.24, and some seeds had not learned x yet).
LEARNING_RATE = 2e-3
LR_SCHEDULE = "cosine"
DIFFUSION_SAMPLES = 16
PROBE_STEPS = 9  # timed steps of the speed probe (the median: one slow spell does not set it)
# a real run's step over the probe's (the stream, logging, validation, compiling): measured
# 1.32 (49 s a run against the probe's 37 s)
PROBE_OVERHEAD = 1.3
EVAL_SECONDS = (
    5  # evaluating one run on the held-out episodes (the policies share one compiled sampler)
)
METRICS = ("action_mse", "gripper_accuracy")
MOVING_DIMS = ("x", "y", "z", "yaw")  # the demo world's roll and pitch never move
# the gripper-alignment ablation on the good datasets alone (curated: aligned, unaligned: the
# debugging option), then Octo's size-balanced recipe and the learned + QA-filtered weights on
# the mixture with the bad dataset; every kind with every seed, 1500 steps each (the two
# comparisons' steps are set apart, --steps and --curation-steps). On the mixture with the bad
# dataset a policy learns where to move late (measured, learned + QA seed 0: x, y, yaw 0.81,
# 0.67, 0.57 at step 1000 of 2000, 0.28, 0.19, 0.17 at 1500; size-balanced 1.20, 1.57, 1.62 and
# 0.89, 0.89, 0.83)
KINDS = demo_report.POLICIES  # ("curated", "unaligned", "balanced", "learned")
CURATION = ("balanced", "learned")


def planned_runs(seeds) -> list[tuple[str, int]]:
    """The (mixture kind, seed) runs in training order: every kind with every seed."""
    return [(k, s) for s in seeds for k in KINDS]


def train_policies(run: DemoRun) -> None:
    """6/7: the model and steps from the configuration, a speed probe that says before training
    whether this machine will finish within the time limit, then every (mixture, seed) run."""
    seeds = run.seeds
    say(
        f"6/7 train on the CPU: good datasets aligned and unaligned, the mixture with "
        f"{run.results['qa']['bad_dataset']} size-balanced and learned + QA; seeds "
        f"{', '.join(map(str, seeds))}"
    )
    run.runs = planned_runs(seeds)
    run.results["seeds"] = list(seeds)
    overrides = {"diffusion_samples": DIFFUSION_SAMPLES}
    model = _plan(run, overrides)
    for kind, seed in run.runs:
        run_dir = os.path.join(run.dir("runs"), f"{kind}_seed{seed}")
        shutil.rmtree(run_dir, ignore_errors=True)
        r = train(
            run.manifests[kind],
            run_dir,
            model=model,
            model_overrides=overrides,
            train_cfg=train_config(steps_of(run, kind), run.batch_size, seed),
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


def steps_of(run: DemoRun, kind: str) -> int:
    """A run's training steps: the curation comparison's, or the ablation's."""
    return run.curation_steps if kind in CURATION else run.steps


def _plan(run: DemoRun, overrides: dict) -> str:
    """The model (the configuration's, or the command line's), recorded in results["choice"]
    with the steps and the probe's estimate of the time left; warns before training when the
    estimate passes the time limit."""
    model, steps = run.model, run.steps
    per_step = time_a_step(run.manifests["curated"], model, run.batch_size, overrides)
    left = estimate_seconds([steps_of(run, k) for k, _ in run.runs], per_step)
    finish = time.time() - run.t_start + left
    size, wrist, batch = run.size, run.wrist, run.batch_size
    run.results["choice"] = {
        "model": model,
        "image_size": list(size),
        "wrist_size": list(wrist),
        "batch_size": batch,
        "steps": steps,
        "curation_steps": run.curation_steps,
        "runs": len(run.runs),
        "learning_rate": LEARNING_RATE,
        "lr_schedule": LR_SCHEDULE,
        "diffusion_samples": DIFFUSION_SAMPLES,
        "probe_s_per_step": per_step,
        "estimated_minutes": finish / 60,
        "limit_minutes": run.minutes,
    }
    click.echo(
        f"  {model}, primary {size[0]}x{size[1]}, wrist {wrist[0]}x{wrist[1]}, batch {batch}, "
        f"{steps} steps a run ({run.curation_steps} on the mixture with the bad dataset), "
        f"{len(run.runs)} runs (fixed by the configuration)"
    )
    click.echo(
        f"  this machine: {per_step:.3f} s a step, so about {left / 60:.1f} min of training and "
        f"evaluation; the demo ends at about {finish / 60:.1f} min"
    )
    if finish > run.minutes * 60:
        click.secho(
            f"  warning: this machine is slower than the demo was sized for: about "
            f"{finish / 60:.1f} min in all, past the {run.minutes:g}-minute limit. The steps are "
            "fixed, so the numbers will be the same as on a faster machine, only later.",
            fg="yellow",
        )
    return model


def estimate_seconds(steps: list[int], per_step: float) -> float:
    """Seconds of training and evaluation left for runs of these ``steps`` at the probe's
    ``per_step`` seconds, with the measured overheads and the report's seconds."""
    return sum(n * per_step + EVAL_SECONDS for n in steps) + 20


def train_config(steps: int, batch_size: int, seed: int) -> TrainConfig:
    """One demo run's optimisation and bookkeeping: everything but the seed is the demo's."""
    return TrainConfig(
        steps=steps,
        batch_size=batch_size,
        learning_rate=LEARNING_RATE,
        lr_schedule=LR_SCHEDULE,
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
    """Mean and spread across seeds per policy and metric, the baseline alike, and the three
    headline verdicts (``verdicts``: trained beats the mean action, aligned beats unaligned on
    the gripper, learned + QA beats size-balanced), each with its effect and spread."""
    out: dict[str, Any] = {kind: _over_seeds(runs) for kind, runs in scores.items()}
    out["mean_action"] = {
        **{m: {"mean": baseline[m], "spread": 0.0, "values": [baseline[m]]} for m in METRICS},
        "per_dim": baseline["per_dim"],
        "datasets": {n: {m: v[m] for m in METRICS} for n, v in baseline["datasets"].items()},
    }
    out.update(_judge(scores, baseline))
    seeds = len(scores["curated"])
    if seeds >= 4:  # the verdicts of each pair of seeds, in order: how often they hold
        out["pairs"] = [
            {"runs": [i, i + 1], **_judge({k: v[i : i + 2] for k, v in scores.items()}, baseline)}
            for i in range(0, seeds - 1, 2)
        ]
    return out


def _judge(scores: dict[str, list], baseline: dict) -> dict[str, Any]:
    """The three headline verdicts over these seeds' scores, with their effects and spreads."""
    verdict = _verdict(scores["curated"], scores["unaligned"], baseline)
    learned = learned_verdict(scores["learned"], scores["balanced"])
    return {
        "verdict": verdict,
        "learned_verdict": learned,
        "verdicts": {
            "trained_beats_mean_action": verdict["beats_mean_action"],
            "aligned_beats_unaligned_on_gripper": verdict["gripper"]["better"],
            "learned_beats_balanced": learned["better"],
        },
    }


def gap(better: list[float], worse: list[float]) -> dict[str, Any]:
    """How far the seeds' ``better`` values lie below the ``worse`` ones: the gap between their
    means, the larger of their spreads (max - min), and "better" when the gap exceeds it."""
    a = {"mean": float(np.mean(better)), "spread": float(np.ptp(better)), "values": better}
    b = {"mean": float(np.mean(worse)), "spread": float(np.ptp(worse)), "values": worse}
    g = b["mean"] - a["mean"]
    spread = max(a["spread"], b["spread"])
    return {
        "better_side": a,
        "worse_side": b,
        "gap": g,
        "spread": spread,
        "better": bool(g > spread),
        "apart": bool(max(better) < min(worse)),
    }


def learned_verdict(learned: list[dict], balanced: list[dict]) -> dict[str, Any]:
    """The learned (QA-filtered) mixture against the size-balanced one, per seed's scores on the
    good datasets: the mean action error and the worst dataset's, each with the seeds' spread;
    "better" only when the gap exceeds the larger spread (the strict reading of "by more than
    the spread across seeds"), "apart" when every learned seed is below every balanced one
    (the seeds' ranges do not overlap: the gap exceeds the mean of the two spreads)."""

    def values(runs: list[dict], worst: bool) -> list[float]:
        return [
            max(r["datasets"][n]["action_mse"] for n in r["datasets"]) if worst else r["action_mse"]
            for r in runs
        ]

    out: dict[str, Any] = {}
    for key, worst in (("mean_error", False), ("worst_dataset_error", True)):
        g = gap(values(learned, worst), values(balanced, worst))
        out[key] = {
            "learned": g["better_side"],
            "balanced": g["worse_side"],
            **{k: g[k] for k in ("gap", "spread", "better", "apart")},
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


def _verdict(curated: list[dict], unaligned: list[dict], baseline: dict) -> dict[str, Any]:
    """The gripper-alignment ablation on the good datasets: the curated (aligned) runs against
    the mean action on action error (overall and per moving dimension) and against the
    unaligned runs on gripper accuracy (higher is better, so compared as 1 - accuracy)."""
    error = gap([r["action_mse"] for r in curated], [baseline["action_mse"]])
    per_dim = {
        d: gap([r["per_dim"][d] for r in curated], [baseline["per_dim"][d]]) for d in MOVING_DIMS
    }
    grip = gap(
        [1 - r["gripper_accuracy"] for r in curated], [1 - r["gripper_accuracy"] for r in unaligned]
    )
    c, u = [r["action_mse"] for r in curated], [r["action_mse"] for r in unaligned]
    motion = float(np.mean(c) - np.mean(u))
    return {
        "error": error,
        "per_dim": per_dim,
        "beats_mean_action": error["better"] and all(v["better"] for v in per_dim.values()),
        "gripper": grip,
        # alignment only touches the gripper, so the two should move alike
        "motion_error_vs_unaligned": motion,
        "motion_error_within_spread": abs(motion) <= float(np.ptp(c) + np.ptp(u)),
    }
