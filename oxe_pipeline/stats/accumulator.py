"""Dataset statistics: exact, mergeable, computed without decoding a single image.

``StatsAccumulator`` collects per-episode values (action and proprio columns, lengths, language,
camera flags) and merges with others, so conversion computes statistics as a Beam combiner in
the same pipeline, shard by shard, and a standalone pass over any standardized dataset gives the
same numbers. ``finalize`` returns Octo's ``dataset_statistics.json`` keys (``action.mean`` ...
``proprio.q99``, ``num_transitions``, ``num_trajectories``) plus ours.

Quantiles are exact: every action/proprio value is kept (4 bytes x (A + P) per transition, about
0.1% of a dataset's size) and ``numpy.quantile`` with linear interpolation, Octo's own method,
runs over all of them. Mean/std are float64 over the same values (population std, ddof 0).
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Any

import numpy as np

from oxe_pipeline.core import schema

HIST_BINS = 30
QUANTILE_METHOD = "exact: numpy.quantile(method='linear') over every transition"


@dataclasses.dataclass
class StatsAccumulator:
    """Mergeable raw material for statistics. Picklable (a Beam accumulator)."""

    actions: list[np.ndarray] = dataclasses.field(default_factory=list)
    proprios: list[np.ndarray] = dataclasses.field(default_factory=list)
    lengths: list[int] = dataclasses.field(default_factory=list)
    language_frames: int = 0
    language_episodes: int = 0
    instructions: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    primary_episodes: int = 0
    wrist_episodes: int = 0
    num_skipped: int = 0
    num_filtered: int = 0
    action_encoding: str | None = None

    def add_episode(
        self, action: np.ndarray, proprio: np.ndarray, language, has_primary: bool, has_wrist: bool
    ) -> None:
        """One episode: action [T, A], proprio [T, P], language (T strings), camera flags."""
        self.actions.append(np.asarray(action, np.float32))
        self.proprios.append(np.asarray(proprio, np.float32))
        self.lengths.append(int(len(action)))
        texts = [schema.as_text(t) for t in language]
        nonempty = [t for t in texts if t]
        self.language_frames += len(nonempty)
        self.language_episodes += bool(nonempty)
        self.instructions.update(set(nonempty))
        self.primary_episodes += bool(has_primary)
        self.wrist_episodes += bool(has_wrist)

    def merge(self, other: StatsAccumulator) -> StatsAccumulator:
        self.actions += other.actions
        self.proprios += other.proprios
        self.lengths += other.lengths
        self.language_frames += other.language_frames
        self.language_episodes += other.language_episodes
        self.instructions.update(other.instructions)
        self.primary_episodes += other.primary_episodes
        self.wrist_episodes += other.wrist_episodes
        self.num_skipped += other.num_skipped
        self.num_filtered += other.num_filtered
        self.action_encoding = self.action_encoding or other.action_encoding
        return self

    def compact(self) -> StatsAccumulator:
        """Concatenate the per-episode arrays into one chunk each (smaller to pickle)."""
        if len(self.actions) > 1:
            self.actions = [np.concatenate(self.actions)]
            self.proprios = [np.concatenate(self.proprios)]
        return self

    def finalize(self) -> dict[str, Any]:
        """The statistics dict (see module docstring)."""
        n_traj = len(self.lengths)
        out: dict[str, Any] = {
            "num_trajectories": n_traj,
            "num_skipped": self.num_skipped,
            "num_filtered": self.num_filtered,
        }
        if n_traj == 0:
            out.update({"num_transitions": 0})
            return out
        action = np.concatenate(self.actions)
        proprio = np.concatenate(self.proprios)
        out["num_transitions"] = int(len(action))
        out["action"] = _moments(action)
        out["proprio"] = _moments(proprio)
        encoding = self.action_encoding or "eef_delta"
        mask = schema.ACTION_ENCODINGS.get(encoding, {}).get("normalize_mask")
        if mask and len(mask) == action.shape[1]:
            out["action"]["mask"] = list(mask)
        out["proprio"]["mask"] = [True] * proprio.shape[1]
        lengths = np.asarray(self.lengths)
        out["episode_length"] = {
            "min": int(lengths.min()),
            "median": float(np.median(lengths)),
            "max": int(lengths.max()),
            "histogram": _histogram(lengths.astype(np.float64)),
        }
        out["language"] = {
            "episode_share": self.language_episodes / n_traj,
            "frame_share": self.language_frames / len(action),
            "distinct_instructions": len(self.instructions),
            "top_instructions": [[t, c] for t, c in self.instructions.most_common(10)],
        }
        out["cameras"] = {
            "primary_share": self.primary_episodes / n_traj,
            "wrist_share": self.wrist_episodes / n_traj,
        }
        out["zero_variance"] = {
            "action": [i for i, s in enumerate(out["action"]["std"]) if s < 1e-8],
            "proprio": [i for i, s in enumerate(out["proprio"]["std"]) if s < 1e-8],
        }
        gripper_dims = [i for i, m in enumerate(out["action"].get("mask", [])) if not m]
        out["gripper"] = {str(d): _gripper_distribution(action[:, d]) for d in gripper_dims}
        out["histograms"] = {
            "action": [_histogram(action[:, d]) for d in range(action.shape[1])],
            "proprio": [_histogram(proprio[:, d]) for d in range(proprio.shape[1])],
        }
        out["action_encoding"] = encoding
        out["quantiles"] = QUANTILE_METHOD
        return out


def _moments(x: np.ndarray) -> dict[str, list[float]]:
    """Per-dimension moments of x [N, D]. Quantiles are written twice: Octo's report and configs
    say q01/q99, its code (get_dataset_statistics, BOUNDS normalization) reads p01/p99."""
    x64 = x.astype(np.float64)
    q01 = np.quantile(x64, 0.01, axis=0, method="linear").tolist()
    q99 = np.quantile(x64, 0.99, axis=0, method="linear").tolist()
    return {
        "mean": x64.mean(0).tolist(),
        "std": x64.std(0).tolist(),
        "min": x64.min(0).tolist(),
        "max": x64.max(0).tolist(),
        "q01": q01,
        "q99": q99,
        "p01": q01,
        "p99": q99,
    }


def _histogram(x: np.ndarray) -> dict[str, list[float]]:
    lo, hi = float(np.min(x)), float(np.max(x))
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    counts, edges = np.histogram(x, bins=HIST_BINS, range=(lo, hi))
    return {"edges": edges.tolist(), "counts": counts.tolist()}


def _gripper_distribution(g: np.ndarray) -> dict[str, Any]:
    counts, edges = np.histogram(g, bins=10, range=(0.0, 1.0))
    return {
        "closed_share": float(np.mean(g == 0.0)),
        "open_share": float(np.mean(g == 1.0)),
        "binary": bool(np.all((g == 0.0) | (g == 1.0))),
        "histogram": {"edges": edges.tolist(), "counts": counts.tolist()},
    }
