"""Offline evaluation on held-out standardized episodes: action error and gripper accuracy.

For every evaluated step of every episode: the observation window (the step and the one before,
padded at the start), the task (the episode's instruction, or its last frame as the goal image
when it has none), the policy's first predicted action, compared with the recorded
standardized action. Translation and
rotation errors are divided by each dataset's standard deviation (from the curated statistics)
so datasets with other units compare; the gripper counts as correct when both sides agree on
open (> 0.5) or closed. The samples come from ``oxe_pipeline.stream.eval_samples`` (the stream's
frame and trajectory ops, so they match what training saw).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.stream.eval_samples import episodes_as_samples

__all__ = [  # episodes_as_samples is the stream's, importable from here too
    "ACTION_DIMS",
    "episodes_as_samples",
    "evaluate_mean_baseline",
    "evaluate_policy",
    "score",
]


def _stack(samples: list[dict[str, Any]]) -> tuple[dict, dict]:
    """Samples -> batched (observation, task) dicts, as ``OctoPolicy.sample_actions`` reads."""
    obs = {k: np.stack([s["obs"][k] for s in samples]) for k in samples[0]["obs"]}
    task = {schema.LANGUAGE_KEY: [s["task"][schema.LANGUAGE_KEY] for s in samples]}
    for k in samples[0]["task"]:
        if k.startswith("image_"):
            task[k] = np.stack([s["task"][k] for s in samples])
    return obs, task


ACTION_DIMS = ("x", "y", "z", "roll", "pitch", "yaw")  # dims 0-5 of the standard action


def score(pred: np.ndarray, truth: np.ndarray, std: np.ndarray) -> dict[str, Any]:
    """pred/truth [N, 7] -> normalized mean squared error of dims 0-5 (overall and per dim,
    ``per_dim`` keyed by ACTION_DIMS) and gripper accuracy."""
    s = np.maximum(np.asarray(std[:6], np.float64), 1e-6)
    err = ((pred[:, :6] - truth[:, :6]) / s) ** 2
    return {
        "action_mse": float(err.mean()),
        "per_dim": {d: float(v) for d, v in zip(ACTION_DIMS, err.mean(axis=0), strict=True)},
        "gripper_accuracy": float(np.mean((pred[:, 6] > 0.5) == (truth[:, 6] > 0.5))),
        "n": int(len(pred)),
    }


def evaluate_policy(
    policy,
    samples_by_dataset: dict[str, list],
    std_by_dataset: dict[str, np.ndarray],
    batch: int = 32,
    seed: int = 0,
    num_samples: int = 8,
) -> dict[str, Any]:
    """A policy's scores per dataset and over all evaluated steps. Its prediction is the mean of
    ``num_samples`` diffusion samples (the expected action: what a squared error measures)."""
    per = {}
    for name, samples in samples_by_dataset.items():
        pred = []
        for i in range(0, len(samples), batch):
            obs, task = _stack(samples[i : i + batch])
            actions = policy.sample_actions(
                obs, task, dataset_name=name, seed=seed + i, num_samples=num_samples
            )
            pred.append(actions[:, 0])
        pred = np.concatenate(pred)
        truth = np.stack([s["action"] for s in samples])
        per[name] = score(pred, truth, std_by_dataset[name])
    return {"datasets": per, **_overall(per)}


def evaluate_mean_baseline(
    samples_by_dataset: dict[str, list],
    mean_by_dataset: dict[str, np.ndarray],
    std_by_dataset: dict[str, np.ndarray],
) -> dict[str, Any]:
    """The mean-action baseline: always predict the dataset's mean training action."""
    per = {}
    for name, samples in samples_by_dataset.items():
        truth = np.stack([s["action"] for s in samples])
        pred = np.broadcast_to(np.asarray(mean_by_dataset[name], np.float64), truth.shape)
        per[name] = score(pred, truth, std_by_dataset[name])
    return {"datasets": per, **_overall(per)}


def _overall(per: dict[str, dict]) -> dict[str, Any]:
    n = sum(v["n"] for v in per.values())
    return {
        "action_mse": sum(v["action_mse"] * v["n"] for v in per.values()) / n,
        "per_dim": {
            d: sum(v["per_dim"][d] * v["n"] for v in per.values()) / n for d in ACTION_DIMS
        },
        "gripper_accuracy": sum(v["gripper_accuracy"] * v["n"] for v in per.values()) / n,
        "n": n,
    }
