"""The thin trajectory layer (our replacement for dlimp): cheap, pure, per-trajectory transforms.

A *trajectory* is a dict of arrays with a leading time axis T: ``action`` [T, A], ``proprio``
[T, P], ``image_<role>`` [T] encoded JPEG bytes (never decoded here), ``language`` (str), and the
flags ``has_<role>`` / ``has_language``. Each transform takes one and returns new arrays; none
touches pixels. ``stream.py`` composes them in one place, in this order:

    normalize -> goal indices -> task augmentation -> history window -> action chunks -> subsample

The frame-level, costly steps (decode, resize, augment) live in ``frames.py`` and run after the
shuffle buffer.
"""

from __future__ import annotations

from typing import Any

import numpy as np

EPS = 1e-8


def normalize(
    x: np.ndarray, stats: dict[str, Any], mode: str, mask: list[bool] | None = None
) -> np.ndarray:
    """x [T, D] -> normalized [T, D] with one dataset's statistics.

    mode "normal": (x - mean) / std; mode "bounds": 2 (x - q01) / (q99 - q01) - 1, clipped to
    [-1, 1] (Octo's two modes). Dims where ``mask`` is False (the gripper) pass through
    unchanged. Zero-variance dims map to 0 (normal) as their value is constant."""
    x = np.asarray(x, np.float32)
    mask = np.ones(x.shape[-1], bool) if mask is None else np.asarray(mask, bool)[: x.shape[-1]]
    if mode == "normal":
        mean = np.asarray(stats["mean"], np.float32)
        std = np.asarray(stats["std"], np.float32)
        out = (x - mean) / (std + EPS)
    elif mode == "bounds":
        lo = np.asarray(stats["q01"], np.float32)
        hi = np.asarray(stats["q99"], np.float32)
        out = np.clip(2.0 * (x - lo) / (hi - lo + EPS) - 1.0, -1.0, 1.0)
    elif mode == "none":
        return x
    else:
        raise ValueError(f"unknown normalization {mode!r}: use normal, bounds or none")
    return np.where(mask, out, x).astype(np.float32)


def unnormalize(
    x: np.ndarray, stats: dict[str, Any], mode: str, mask: list[bool] | None = None
) -> np.ndarray:
    """The inverse of ``normalize`` (exact for "normal"; for "bounds", inside [q01, q99])."""
    x = np.asarray(x, np.float32)
    mask = np.ones(x.shape[-1], bool) if mask is None else np.asarray(mask, bool)[: x.shape[-1]]
    if mode == "normal":
        out = x * (np.asarray(stats["std"], np.float32) + EPS) + np.asarray(
            stats["mean"], np.float32
        )
    elif mode == "bounds":
        lo = np.asarray(stats["q01"], np.float32)
        hi = np.asarray(stats["q99"], np.float32)
        out = (x + 1.0) / 2.0 * (hi - lo + EPS) + lo
    elif mode == "none":
        return x
    else:
        raise ValueError(f"unknown normalization {mode!r}")
    return np.where(mask, out, x).astype(np.float32)


def uniform_goal_indices(length: int, rng: np.random.Generator) -> np.ndarray:
    """Hindsight goal relabelling: for each step t, a goal index drawn uniformly from [t, T-1]."""
    t = np.arange(length)
    return t + np.floor(rng.random(length) * (length - t)).astype(np.int64)


def task_choice(
    length: int,
    has_language: bool | np.ndarray,
    rng: np.random.Generator,
    keep_both: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Per step, whether the task keeps its goal image and its language: (use_goal [T], use_lang [T]).

    ``has_language`` is one flag for the episode or one per step [T]. A step with language keeps
    one of the two at random (never neither), or both with probability ``keep_both``; a step
    without language keeps the goal image."""
    has = np.broadcast_to(np.asarray(has_language, bool), (length,))
    if not has.any():
        return np.ones(length, bool), np.zeros(length, bool)
    u = rng.random(length)
    both = u < keep_both
    goal_only = (u >= keep_both) & (u < keep_both + (1 - keep_both) / 2)
    use_goal = both | goal_only | ~has
    use_lang = (both | ~goal_only) & has
    return use_goal, use_lang


def history_indices(length: int, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Observation history: (indices [T, W], pad_mask [T, W]). Row t holds t-W+1 ... t; indices
    before the episode start are clamped to 0 and masked False."""
    offsets = np.arange(-window + 1, 1)
    idx = np.arange(length)[:, None] + offsets[None, :]
    return np.maximum(idx, 0), idx >= 0


def action_chunks(
    action: np.ndarray, history: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Action chunks for every history step: (chunks [T, W, H, A], pad_mask [T, W, H, A]).

    The chunk of step s holds actions s ... s+H-1; steps past the episode end are zero and masked
    False (so the loss ignores them)."""
    length, dim = action.shape
    idx = history[:, :, None] + np.arange(horizon)[None, None, :]
    valid = idx < length
    chunks = action[np.minimum(idx, length - 1)]
    chunks = np.where(valid[..., None], chunks, 0.0).astype(np.float32)
    mask = np.broadcast_to(valid[..., None], chunks.shape).copy()
    return chunks, mask


def subsample_steps(length: int, max_steps: int | None, rng: np.random.Generator) -> np.ndarray:
    """At most ``max_steps`` distinct steps of an episode, in time order (the report's fix for
    long episodes crowding the shuffle buffer); all steps when it is short enough."""
    if max_steps is None or length <= max_steps:
        return np.arange(length)
    return np.sort(rng.choice(length, size=max_steps, replace=False))
