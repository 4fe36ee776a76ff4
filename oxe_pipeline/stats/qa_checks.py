"""The checks of ``oxe qa``: small pure functions over one episode's arrays (or a dataset's
actions), each saying what goes in and what comes out. ``oxe_pipeline.stats.qa`` runs them.

The thresholds are module constants, recorded in every ``oxe_qa.json`` under "thresholds"."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from oxe_pipeline.core import schema

# idle: OpenVLA's no-op filter (regenerate_libero_dataset.py, is_noop): a step is a no-op when
# the norm of its action without the gripper is below 1e-4 and the gripper command equals the
# previous step's (the first step: the norm alone)
IDLE_MOTION_NORM = 1e-4
IDLE_MIN_RUN = 3  # an episode is flagged idle from a run of this many consecutive no-op steps
SHORT_MAX_STEPS = 2  # episodes of at most this many steps are `short`
# outlier_action: per normalized action dim, over all steps of the dataset, the bound is
# [q01 - K * R, q99 + K * R] with R = q99 - q01 (at least OUTLIER_MIN_RANGE). Not Tukey's
# IQR fences: robot actions are heavy-tailed (on a generated fractal the IQR of dx is 0.003
# while the ordinary approach moves reach 0.04), so q25/q75 +- 3 IQR would flag most clean
# episodes; the 1-99 range with K = 1 puts the bound at +-7 sigma for Gaussian actions
OUTLIER_QUANTILES = (1.0, 99.0)
OUTLIER_K = 1.0
OUTLIER_MIN_RANGE = 1e-6
# frames: checked on a grayscale thumbnail of this (h, w), area-averaged from the decoded frame
THUMB_SIZE = (32, 32)
BLANK_STD = 2.0  # a frame whose thumbnail's std (0-255 levels) is below this is blank
FRAME_STRIDE = 4  # frames decoded for the blank check and the duplicate hash: every 4th + last
FROZEN_MIN_FRAMES = 3  # a frozen run: this many byte-identical consecutive frames while moving
# still: a motion norm below a millimetre (or a milliradian) a step, ten times the no-op bound.
# A camera does not show it (a rendered view does not change for less: a pixel of a 64-pixel
# view of the generated table is 16 mm; a held arm's encoder tremble included), so frozen
# frames need more; and a change into or out of a still step is a stop or a start, no jump
STILL_MOTION_NORM = 1e-3
# duplicate: actions rounded to this many decimals; sampled frames downscaled to HASH_SIZE
# (h, w, RGB) and quantized to HASH_LEVELS levels per channel
ACTION_DECIMALS = 4
HASH_SIZE = (8, 8)
HASH_LEVELS = 16
# clipped: a continuous dim (at least CLIP_MIN_DISTINCT distinct values over the dataset) whose
# dataset min or max is held for CLIP_MIN_RUN consecutive steps of an episode, the same exact
# value being reached by CLIP_MIN_EPISODES episodes with different values of that dim. A limit
# belongs to the sensor or the controller, so it shows in every episode that reaches it; one
# episode holding its pose at the dataset's extreme (a robot that stops turning at its largest
# yaw, as the generated scene does through every lift) is no saturation. A continuous signal
# repeats an exact value 3 times in a row only when something holds it there.
CLIP_MIN_RUN = 3
CLIP_MIN_DISTINCT = 16
CLIP_MIN_EPISODES = 2
# action_jump: a step's change of a motion dim |a[t] - a[t-1]| beyond JUMP_K times the dim's
# typical largest change, the median over episodes of each episode's largest change (at least
# JUMP_RANGE_FLOOR of the dim's 1-99% range), between two steps that are not still and lie within
# the outlier bounds (a start, a stop or an outlier explains a large change). Every episode's largest change
# is its strongest ordinary manoeuvre (a start, the grasp); over 2000 generated episodes the
# largest is 2.9 times the median (yaw), 2.5 for translation.
JUMP_K = 4.0
JUMP_RANGE_FLOOR = 0.1
# frozen_proprio: the proprio (its dims that vary over the dataset) exactly repeated for
# FROZEN_MIN_FRAMES steps while the actions command motion: a sensor stream that stalled
# constant_dimension: a dim whose spread over the whole dataset is at most CONSTANT_TOL times
# max(1, its largest magnitude): below a micrometre (or microradian) nothing real moves
CONSTANT_TOL = 1e-6
# statistics_mismatch: a statistic of dataset_statistics.json off the data's own by more than
# STATS_RTOL of the dim's scale (max(range, |value|, STATS_MIN_SCALE)). Statistics of the same
# float32 data agree to ~1e-12 (float64 sums in another order), a file that stored them as
# float32 to 6e-8: 1e-4 leaves three orders of margin, while a change of the data by 0.01% of a
# dim's range shows.
STATS_RTOL = 1e-4
STATS_MIN_SCALE = 1e-6
STATS_KEYS = ("mean", "std", "min", "max")
# near_duplicate: see qa_near (the signature and its bucket keys)
NEAR_POINTS = 16  # the action trajectory resampled to this many points
NEAR_FRAMES = 6  # thumbnails of this many of the sampled frames, at fixed shares of the episode
NEAR_THUMB = (16, 16)  # each a grayscale thumbnail of this (h, w), from the THUMB_SIZE one
# two near copies: trajectories within NEAR_ACTION_TOL relative RMS (1 mm of noise on the
# generated world's 2 cm steps gives 0.05, rounding to a millimetre 0.02; unrelated episodes
# of the same length differ by 0.13 and more) and every thumbnail pixel within NEAR_THUMB_TOL
# gray levels (a JPEG round trip at quality 40 with a halving resize moves one by up to 21; a
# block a centimetre off changes the pixels on its edges by its contrast, 60 and more)
NEAR_ACTION_TOL = 0.1
NEAR_THUMB_TOL = 32.0
# bucket keys per episode (LSH bands, each over every coarse feature): with 12, on 80 generated
# episodes every re-encoded, noised copy shared a key with its original and none of the 3160
# unrelated pairs shared one (6 bands missed 9 copies)
NEAR_BANDS = 12
NEAR_BIN = 1.0  # the coarse features' bin width (each band shifts its grid at random)
# placeholder_instruction: an instruction that is, after stripping whitespace, surrounding
# quotes and trailing dots and lowercasing, one of these
PLACEHOLDERS = frozenset(
    {"", "n/a", "na", "none", "null", "nil", "nan", "placeholder", "todo", "tbd", "task", "-"}
)


def thresholds() -> dict[str, Any]:
    """The thresholds above as a JSON-ready dict (the "thresholds" of ``oxe_qa.json``)."""
    return {
        "idle_motion_norm": IDLE_MOTION_NORM,
        "idle_min_run": IDLE_MIN_RUN,
        "short_max_steps": SHORT_MAX_STEPS,
        "outlier_quantiles": list(OUTLIER_QUANTILES),
        "outlier_k": OUTLIER_K,
        "outlier_min_range": OUTLIER_MIN_RANGE,
        "thumb_size": list(THUMB_SIZE),
        "blank_std": BLANK_STD,
        "frame_stride": FRAME_STRIDE,
        "frozen_min_frames": FROZEN_MIN_FRAMES,
        "still_motion_norm": STILL_MOTION_NORM,
        "action_decimals": ACTION_DECIMALS,
        "hash_size": list(HASH_SIZE),
        "hash_levels": HASH_LEVELS,
        "placeholders": sorted(PLACEHOLDERS),
        "clip_min_run": CLIP_MIN_RUN,
        "clip_min_distinct": CLIP_MIN_DISTINCT,
        "clip_min_episodes": CLIP_MIN_EPISODES,
        "jump_k": JUMP_K,
        "jump_range_floor": JUMP_RANGE_FLOOR,
        "constant_tol": CONSTANT_TOL,
        "stats_rtol": STATS_RTOL,
        "stats_keys": list(STATS_KEYS),
        "near_points": NEAR_POINTS,
        "near_frames": NEAR_FRAMES,
        "near_thumb": list(NEAR_THUMB),
        "near_action_tol": NEAR_ACTION_TOL,
        "near_thumb_tol": NEAR_THUMB_TOL,
        "near_bands": NEAR_BANDS,
        "near_bin": NEAR_BIN,
    }


# ----------------------------------------------------------------------------------- actions


def action_dims(encoding: str | None, dim: int) -> tuple[list[int], list[int], bool]:
    """Which dims of an ``encoding``'s A-D action move the robot and which are grippers.

    In: the action encoding name (``schema.ACTION_ENCODINGS``; None or unknown: eef_delta-like)
    and A. Out: (motion dims, gripper dims, absolute) where ``absolute`` says the motion dims
    hold positions (joint encodings), so motion is their change from the previous step. An
    encoding whose A differs from ``dim`` falls back to: all dims but the last move, the last
    is the gripper, deltas."""
    spec = schema.ACTION_ENCODINGS.get(encoding or "eef_delta")
    if spec is None or spec["dim"] != dim:
        return list(range(max(dim - 1, 0))), [dim - 1] if dim else [], False
    mask = spec["normalize_mask"]
    motion = [d for d in range(dim) if mask[d]]
    grippers = [d for d in range(dim) if not mask[d]]
    return motion, grippers, encoding not in (None, "eef_delta")


def as_matrix(values, dtype=np.float64) -> np.ndarray:
    """Per-step values as [T, A] (a [T] vector becomes [T, 1]; T may be 0)."""
    a = np.asarray(values, dtype)
    if a.ndim == 1:
        return a[:, None]
    return a if a.ndim == 2 else a.reshape(a.shape[0], int(np.prod(a.shape[1:])))


def idle_mask(
    action: np.ndarray,
    motion: Sequence[int],
    grippers: Sequence[int],
    absolute: bool = False,
    norm: float = IDLE_MOTION_NORM,
) -> np.ndarray:
    """OpenVLA's no-op test per step. In: action [T, A] (any real dtype), the motion and gripper
    dims of ``action_dims``. Out: bool [T], True where the motion part's norm is below ``norm``
    (IDLE_MOTION_NORM; STILL_MOTION_NORM: what a camera shows, what stops) and every gripper dim equals
    the previous step's (step 0: the norm only). ``absolute``: the motion is the change of the
    motion dims from the previous step (step 0 never idle)."""
    a = as_matrix(action)
    moving = a[:, list(motion)]
    if absolute:
        moving = np.diff(moving, axis=0, prepend=np.full((1, moving.shape[1]), np.inf))
    with np.errstate(over="ignore", invalid="ignore"):
        still = np.linalg.norm(moving, axis=1) < norm if moving.shape[1] else True
    still = np.broadcast_to(still, (len(a),)).copy()
    g = a[:, list(grippers)]
    same = np.ones(len(a), bool)
    same[1:] = np.all(g[1:] == g[:-1], axis=1)
    return still & same


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of True in a bool [T] mask as [start, end) pairs, in order."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2], strict=True)]


def has_idle_run(ranges: Sequence[tuple[int, int]]) -> bool:
    """Whether any [start, end) run of idle steps is at least IDLE_MIN_RUN long."""
    return any(e - s >= IDLE_MIN_RUN for s, e in ranges)


def is_short(num_steps: int) -> bool:
    """An episode of at most SHORT_MAX_STEPS (two) steps."""
    return num_steps <= SHORT_MAX_STEPS


def static_gripper(action: np.ndarray, grippers: Sequence[int]) -> bool:
    """In: action [T, A], the gripper dims. Out: True when no gripper dim ever changes over an
    episode longer than SHORT_MAX_STEPS (a short episode is flagged `short` instead); False
    when there is no gripper dim."""
    a = as_matrix(action, None)
    if not len(grippers) or is_short(len(a)):
        return False
    g = a[:, list(grippers)]
    return bool(np.all(g == g[:1]))


def first_gripper_change(action: np.ndarray, grippers: Sequence[int]) -> int | None:
    """In: action [T, A], the gripper dims. Out: the first step t >= 1 whose gripper command
    differs from step t-1's, or None when it never changes (or there is no gripper dim)."""
    g = as_matrix(action, None)[:, list(grippers)]
    if not g.shape[1] or len(g) < 2:
        return None
    changed = np.flatnonzero(np.any(g[1:] != g[:-1], axis=1))
    return int(changed[0]) + 1 if changed.size else None


def outlier_bounds(actions: np.ndarray, dims: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The robust range of each action dim over a dataset. In: every step's action [N, A] and
    the dims to check. Out: (lo, hi), float64 [A] each: [q01 - K*R, q99 + K*R] with
    R = max(q99 - q01, OUTLIER_MIN_RANGE) on ``dims``, (-inf, inf) elsewhere and when N = 0."""
    a = as_matrix(actions)
    lo = np.full(a.shape[1], -np.inf)
    hi = np.full(a.shape[1], np.inf)
    dims = [d for d in dims if d < a.shape[1]]
    if len(a) and dims:
        q_lo, q_hi = np.percentile(a[:, dims], OUTLIER_QUANTILES, axis=0)
        spread = np.maximum(q_hi - q_lo, OUTLIER_MIN_RANGE)
        lo[dims] = q_lo - OUTLIER_K * spread
        hi[dims] = q_hi + OUTLIER_K * spread
    return lo, hi


def outlier_steps(action: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """In: action [T, A] and the bounds of ``outlier_bounds``. Out: how many steps have a dim
    outside [lo, hi]."""
    a = as_matrix(action)
    return int(np.sum(np.any((a < lo) | (a > hi), axis=1)))


def action_digest(action: np.ndarray) -> bytes:
    """In: action [T, A]. Out: a 16-byte digest of the actions rounded to ACTION_DECIMALS
    (with their shape), equal for episodes whose actions agree to that precision."""
    a = np.round(np.asarray(action, np.float64), ACTION_DECIMALS) + 0.0  # -0.0 -> 0.0
    h = hashlib.blake2b(str(a.shape).encode(), digest_size=16)
    h.update(np.ascontiguousarray(a).tobytes())
    return h.digest()


# -------------------------------------------------------------------------------- language


def is_placeholder(text: str | bytes) -> bool:
    """Whether one instruction (str or UTF-8 bytes) is missing in all but name: empty,
    whitespace, or one of PLACEHOLDERS ignoring case, surrounding quotes and trailing dots."""
    s, before = schema.as_text(text, errors="replace"), None
    while s != before:  # quotes and dots in any order: ' "N/A". ', "'none'."
        before, s = s, s.strip().strip("\"'`").rstrip(".")
    return s.lower() in PLACEHOLDERS


def placeholder_instruction(texts: Sequence[str | bytes]) -> bool:
    """In: an episode's per-step instructions [T]. Out: True when any step's is a placeholder
    (an episode with no steps or no instruction at all counts as missing)."""
    return len(texts) == 0 or any(is_placeholder(t) for t in texts)


# ---------------------------------------------------------------------------------- frames


def stalled_runs(
    repeated: np.ndarray, idle: np.ndarray, min_len: int = FROZEN_MIN_FRAMES
) -> list[tuple[int, int]]:
    """Runs of a signal that stays the same while the robot moves, wherever they lie.

    In: bool [T] (step t repeats step t-1) and ``idle_mask`` bool [T]. A repeat at t counts
    when step t-1 was not idle (the motion commanded at t-1 should have changed step t). Out:
    the step ranges [start, end) of at least ``min_len`` steps linked by such repeats."""
    rep = np.asarray(repeated, bool)
    suspicious = rep.copy()
    suspicious[1:] &= ~np.asarray(idle, bool)[: len(rep) - 1]
    suspicious[:1] = False
    return [(s - 1, e) for s, e in runs(suspicious) if e - s + 1 >= min_len]
