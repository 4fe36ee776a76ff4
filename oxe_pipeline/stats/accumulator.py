"""Dataset statistics: exact, mergeable, computed without decoding a single image.

``StatsAccumulator`` collects per-episode values (action and proprio columns, lengths, language,
camera flags) and merges with others, so conversion computes statistics as a Beam combiner in
the same pipeline, shard by shard, and a standalone pass over any standardized dataset gives the
same numbers. ``finalize`` returns Octo's ``dataset_statistics.json`` keys (``action.mean`` ...
``proprio.q99``, ``num_transitions``, ``num_trajectories``) plus ours.

Quantiles are exact: every action/proprio value is kept (4 bytes x (A + P) per transition, about
0.1% of a dataset's size) and ``numpy.quantile`` with linear interpolation, Octo's own method,
runs over all of them. Mean/std are float64 over the same values (population std, ddof 0).

Any finite data gives finite, JSON-safe numbers: constant, nearly-constant (a few float32 ULPs
apart), huge (+-3.4e38) or tiny (subnormal) dimensions included (see ``_histogram`` for the bin
range rule). A NaN or Inf value is refused with a ValueError naming the field and dimensions.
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
            action, proprio = _concatenate(self.actions), _concatenate(self.proprios)
            self.actions = [] if action is None else [action]
            self.proprios = [] if proprio is None else [proprio]
        return self

    def finalize(self) -> dict[str, Any]:
        """The statistics dict (see module docstring)."""
        n_traj = len(self.lengths)
        out: dict[str, Any] = {
            "num_trajectories": n_traj,
            "num_skipped": self.num_skipped,
            "num_filtered": self.num_filtered,
        }
        action = _concatenate(self.actions)
        proprio = _concatenate(self.proprios)
        if action is None:  # no episodes, or only 0-step ones
            out.update({"num_transitions": 0})
            return out
        _check_finite("action", action)
        _check_finite("proprio", proprio)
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


def _concatenate(chunks: list[np.ndarray]) -> np.ndarray | None:
    """The chunks stacked; empty ones (a 0-step episode, even one given as a flat ``[]``) are
    left out so they cannot break the stacking. None when there is nothing to stack."""
    chunks = [c for c in chunks if len(c)]
    return np.concatenate(chunks) if chunks else None


def _check_finite(field: str, x: np.ndarray) -> None:
    bad = ~np.isfinite(x).all(axis=0)
    if bad.any():
        raise ValueError(
            f"statistics: {field} has NaN or Inf values (or values beyond float32 range) in "
            f"dimension(s) {np.flatnonzero(bad).tolist()}"
        )


def _moments(x: np.ndarray) -> dict[str, list[float]]:
    """Per-dimension moments of x [N, D] (N >= 1, finite). Quantiles are written twice: Octo's
    report and configs say q01/q99, its code (get_dataset_statistics, BOUNDS normalization) reads
    p01/p99. Mean and quantiles are clipped to [min, max] (a no-op but for float64 rounding), so
    that bound holds for any data; float64 holds the squares of float32's extremes (~1e77)."""
    x64 = x.astype(np.float64)
    lo, hi = x64.min(0), x64.max(0)
    q01 = np.clip(np.quantile(x64, 0.01, axis=0, method="linear"), lo, hi).tolist()
    q99 = np.clip(np.quantile(x64, 0.99, axis=0, method="linear"), lo, hi).tolist()
    return {
        "mean": np.clip(x64.mean(0), lo, hi).tolist(),
        "std": x64.std(0).tolist(),
        "min": lo.tolist(),
        "max": hi.tolist(),
        "q01": q01,
        "q99": q99,
        "p01": q01,
        "p99": q99,
    }


def _histogram(x: np.ndarray) -> dict[str, list[float]]:
    """HIST_BINS equal-width bins over the values x (1-D, finite): edges strictly increasing,
    counts summing to len(x), for any data.

    The range rule:
    1. the range is [min, max]; one narrower than 1e-12 (a constant) is widened to +-0.5;
    2. the bins are what ``np.histogram`` computes in x's own dtype (float32 for actions and
       proprio): ordinary data get exactly these numbers;
    3. where that dtype cannot hold them -- its HIST_BINS + 1 edges over the range do not strictly
       increase (values a few float32 ULPs apart; a constant above ~5e5, whose +-0.5 is under 30
       float32 ULPs) or the range's width overflows it (-3.4e38..3.4e38) -- edges and counts are
       computed in float64 instead (float32 data never overflow it), the range first widened
       symmetrically about its centre to at least HIST_BINS * 256 float64 ULPs of the data's
       magnitude, so every bin is >= 128 ULPs wide at its edges (only a constant above ~6e11,
       where +-0.5 is too narrow even for float64, is widened).
    """
    lo, hi = float(np.min(x)), float(np.max(x))
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    if _bins_fit(lo, hi, x.dtype):
        counts, edges = np.histogram(x, bins=HIST_BINS, range=(lo, hi))
    else:
        min_width = HIST_BINS * 256 * float(np.spacing(max(abs(lo), abs(hi))))
        if hi - lo < min_width:
            mid = lo + (hi - lo) / 2
            lo, hi = min(lo, mid - min_width / 2), max(hi, mid + min_width / 2)
        counts, edges = np.histogram(x.astype(np.float64), bins=HIST_BINS, range=(lo, hi))
    return {"edges": edges.tolist(), "counts": counts.tolist()}


def _bins_fit(lo: float, hi: float, dtype: np.dtype) -> bool:
    """Whether np.histogram's HIST_BINS bins over [lo, hi] are well formed in the dtype it bins
    ``dtype`` data in: the width hi - lo does not overflow it and the edges, computed as numpy
    computes them, strictly increase (numpy raises "Too many bins" otherwise)."""
    dt = np.dtype(dtype) if np.issubdtype(dtype, np.floating) else np.dtype(np.float64)
    with np.errstate(over="ignore"):
        if not np.isfinite(dt.type(hi) - dt.type(lo)):
            return False
    edges = np.linspace(lo, hi, HIST_BINS + 1, endpoint=True, dtype=dt)
    return bool(np.all(edges[:-1] < edges[1:]))


def _gripper_distribution(g: np.ndarray) -> dict[str, Any]:
    counts, edges = np.histogram(g, bins=10, range=(0.0, 1.0))
    return {
        "closed_share": float(np.mean(g == 0.0)),
        "open_share": float(np.mean(g == 1.0)),
        "binary": bool(np.all((g == 0.0) | (g == 1.0))),
        "histogram": {"edges": edges.tolist(), "counts": counts.tolist()},
    }
