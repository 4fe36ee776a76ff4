"""Does the action agree with the motion? Per dataset and dimension, from the proprio.

A standardized EEF action says "move by (dx, dy, dz), turn by (droll, dpitch, dyaw), gripper 1 =
open". Where the datasheet declares where its proprio holds the end-effector pose
(``standardizers.motion``), the motion the robot made is visible: dp[t] = p[t+1] - p[t] (the
rotation read as euler angles of ``standardizers.rotations``, its change wrapped to [-pi, pi),
the standard schema's convention, which the generator and bridge's relabelled actions follow).
For each of the six motion dimensions this fits the action against the observed motion at lags
-2..+2 (action[t] against dp[t + lag]): sign, scale (least-squares slope, action per unit of
motion), R^2 and the best lag, and which observed dimension each action dimension follows
best (a swapped or rotated frame); for the gripper, whether the command leads the measured
state and with which polarity.

Made to run at scale: ``motion_accumulator(layout)`` keeps, per lag, the count, mean and
co-moment matrix of the paired values (sufficient statistics, merged exactly by Chan's
formula), ``.add(arrays)`` takes one episode's ``EpisodeArrays`` (action [T, 7], proprio
[T, P]), ``.merge(other)`` combines accumulators of shards (picklable, for Beam);
``motion_report`` makes the JSON-able report; ``qa_motion_flags`` turns it into findings and a
plot. docs/qa_motion.md explains how to read them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import OxeError, SpecError
from oxe_pipeline.io import rlds
from standardizers import registry
from standardizers.motion import AXES, ProprioPose, pose_from_dict
from standardizers.rotations import wrap_angle
from standardizers.spec import Standardizer

if TYPE_CHECKING:
    from oxe_pipeline.stats.qa_episode import EpisodeArrays

LAGS = (-2, -1, 0, 1, 2)
DIMS = (*AXES, "roll", "pitch", "yaw")
GROUPS = {"translation": (0, 1, 2), "rotation": (3, 4, 5)}
# below this spread per step (metres, radians) a dimension does not move: encoder noise
MIN_MOTION_STD = {"translation": 1e-4, "rotation": 1e-3}
MIN_PAIRS = 10  # fewer paired steps fit nothing


@dataclasses.dataclass(frozen=True)
class MotionLayout:
    """What the check knows of a dataset: its name, action encoding, its standardizer's proprio
    pose declaration, and why it is not checkable ("" when it is)."""

    dataset: str
    encoding: str | None
    pose: ProprioPose | None
    reason: str = ""


def standardizer_layout(std: Standardizer, dataset: str | None = None) -> MotionLayout:
    """The MotionLayout a standardizer declares (``std.motion``) for ``dataset`` (default its
    name): not checkable for non-EEF actions, no proprio, or a declaration naming no column."""
    dataset = dataset or std.name
    encoding, pose = std.action.encoding, std.motion
    if encoding != "eef_delta":
        reason = f"action encoding {encoding}: no end-effector delta to compare"
    elif pose is None:
        reason = "the standardizer declares no proprio pose (Standardizer.motion)"
    elif not pose.columns():
        reason = pose.why_not or "the declaration names no proprio column"
    elif not std.proprio:
        reason = "the declaration names proprio columns, the standardizer has no proprio"
    else:
        reason = ""
    return MotionLayout(dataset, encoding, pose, reason)


def motion_layout(dataset_path: str) -> MotionLayout:
    """The MotionLayout of a standardized dataset DATA_DIR/NAME/VERSION: its conversion record
    names the standardizer, looked up in the registry (a declaration fixed later needs no
    reconversion); for one the registry lacks (a user spec file), the record's ``motion``
    (``ProprioPose.as_json``) where it has one. Not checkable otherwise, saying why."""
    dataset = files.basename(files.dirname(dataset_path.rstrip("/")))
    conv = rlds.read_conversion(dataset_path)
    name, encoding = conv.get("standardizer"), conv.get("action_encoding")
    entry = registry.entries().get(name) if name else None
    if isinstance(entry, Standardizer):
        return standardizer_layout(entry, dataset)
    if conv.get("motion"):
        pose = pose_from_dict(conv["motion"], f"{dataset_path} oxe_conversion.json")
        reason = "" if pose.columns() else pose.why_not or "no proprio column declared"
        if encoding != "eef_delta":
            reason = f"action encoding {encoding}: no end-effector delta to compare"
        return MotionLayout(dataset, encoding, pose, reason)
    why = f"standardizer {name} is not built in" if name else "no conversion record"
    return MotionLayout(dataset, encoding, None, f"{why} and no motion declaration is recorded")


@dataclasses.dataclass
class Moments:
    """Count, mean [k] and co-moment [k, k] of k-vectors, merged exactly (Chan et al.)."""

    n: int
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def empty(cls, k: int) -> Moments:
        """No vectors of width k yet."""
        return cls(0, np.zeros(k), np.zeros((k, k)))

    def add(self, rows: np.ndarray) -> None:
        """Vectors [n, k] (float64)."""
        if len(rows):
            centred = rows - rows.mean(axis=0)
            self.merge(Moments(len(rows), rows.mean(axis=0), centred.T @ centred))

    def merge(self, other: Moments) -> None:
        """Add another Moments of the same width in place."""
        if other.n == 0:
            return
        n = self.n + other.n
        delta = other.mean - self.mean
        self.m2 = self.m2 + other.m2 + np.outer(delta, delta) * (self.n * other.n / n)
        self.mean = self.mean + delta * (other.n / n)
        self.n = n

    def fit(self, i: int, j: int) -> dict[str, float | int] | None:
        """Column i (the action) against column j (the motion): pairs, their spreads, r, the
        slope of i on j and R^2; None with fewer than MIN_PAIRS pairs."""
        if self.n < MIN_PAIRS:
            return None
        var_i, var_j, cov = self.m2[i, i] / self.n, self.m2[j, j] / self.n, self.m2[i, j] / self.n
        sd_i, sd_j = float(np.sqrt(max(var_i, 0.0))), float(np.sqrt(max(var_j, 0.0)))
        r = cov / (sd_i * sd_j) if sd_i > 0 and sd_j > 0 else 0.0
        slope = cov / var_j if var_j > 0 else 0.0
        fit = {"pairs": self.n, "sd_action": sd_i, "sd_motion": sd_j, "r": float(r)}
        return {**fit, "slope": float(slope), "r2": float(r * r)}


def _pairs(x: np.ndarray, y: np.ndarray, lag: int) -> np.ndarray:
    """Rows [x[t], y[t + lag]] for every t where both exist."""
    start, stop = max(0, -lag), min(len(x), len(y) - lag)
    if stop <= start:
        return np.zeros((0, x.shape[1] + y.shape[1]))
    return np.concatenate([x[start:stop], y[start + lag : stop + lag]], axis=1)


@dataclasses.dataclass
class MotionAccumulator:
    """One dataset's mergeable motion statistics: per lag, the Moments of [action 0:6,
    observed motion 0:6] and of [gripper command, gripper state (larger = open)]; episodes and
    steps seen, episodes left out by reason. Picklable."""

    layout: MotionLayout
    motion: dict[int, Moments]
    gripper: dict[int, Moments]
    episodes: int = 0
    steps: int = 0
    skipped: dict[str, int] = dataclasses.field(default_factory=dict)

    def add(self, arrays: EpisodeArrays) -> None:
        """One episode: ``arrays.action`` [T, 7] and ``arrays.proprio`` [T, P] (or None)."""
        self.add_many([arrays])

    def add_many(self, episodes: Sequence[EpisodeArrays], chunk: int = 256) -> None:
        """Episodes in order, their rows pooled ``chunk`` episodes at a time into one Moments
        update per lag (one per episode costs more than the rows themselves)."""
        for lo in range(0, len(episodes), chunk):
            motion: dict[int, list] = {lag: [] for lag in LAGS}
            gripper: dict[int, list] = {lag: [] for lag in LAGS}
            for arrays in episodes[lo : lo + chunk]:
                rows = self._rows(arrays)
                if rows is None:
                    continue
                for lag in LAGS:
                    motion[lag].append(rows[0][lag])
                    if rows[1] is not None:
                        gripper[lag].append(rows[1][lag])
            for lag in LAGS:
                if motion[lag]:
                    self.motion[lag].add(np.concatenate(motion[lag]))
                if gripper[lag]:
                    self.gripper[lag].add(np.concatenate(gripper[lag]))

    def _rows(self, arrays: EpisodeArrays) -> tuple[dict, dict | None] | None:
        """One episode counted; its rows per lag ([action 0:6, motion 0:6] and, where the
        gripper state is known, [command, state]), or None when it is left out."""
        action = np.asarray(arrays.action, np.float64)
        self.episodes += 1
        self.steps += len(action)
        pose = self.layout.pose
        if self.layout.reason or pose is None:
            return None
        why = self._unusable(action, arrays.proprio)
        if why:
            self._skip(why)
            return None
        proprio = np.asarray(arrays.proprio, np.float64).reshape(len(action), -1)
        observed = np.zeros((len(action), 6))
        for axis, column in pose.positions(proprio).items():
            observed[:, AXES.index(axis)] = column
        try:
            euler = pose.euler(proprio)
        except ValueError as exc:
            self._skip(f"the rotation is unreadable: {exc}")
            return None
        if euler is not None:
            observed[:, 3:] = euler
        moved = np.diff(observed, axis=0)
        moved[:, 3:] = wrap_angle(moved[:, 3:])
        state = pose.gripper_open(proprio)
        motion = {lag: _pairs(action[:, :6], moved, lag) for lag in LAGS}
        if state is None:
            return motion, None
        return motion, {lag: _pairs(action[:, 6:7], state[:, None], lag) for lag in LAGS}

    def _skip(self, why: str) -> None:
        self.skipped[why] = self.skipped.get(why, 0) + 1

    def _unusable(self, action: np.ndarray, proprio) -> str:
        if proprio is None:
            return "the episode has no proprio"
        if action.ndim != 2 or action.shape[1] != 7:
            return f"actions of shape {action.shape}, not [T, 7]"
        try:
            self.layout.pose.check(self.layout.dataset, np.asarray(proprio).size // len(action))
        except SpecError as exc:
            return str(exc)
        return ""

    def merge(self, other: MotionAccumulator) -> MotionAccumulator:
        """Add another accumulator of the same dataset and layout in place; returns self."""
        if other.layout != self.layout:
            raise OxeError(
                f"motion accumulators of {self.layout.dataset} and {other.layout.dataset} "
                "have different layouts and cannot be merged"
            )
        for lag in LAGS:
            self.motion[lag].merge(other.motion[lag])
            self.gripper[lag].merge(other.gripper[lag])
        self.episodes += other.episodes
        self.steps += other.steps
        for why, n in other.skipped.items():
            self.skipped[why] = self.skipped.get(why, 0) + n
        return self


def motion_accumulator(layout: MotionLayout) -> MotionAccumulator:
    """An empty accumulator for one dataset (``motion_layout`` / ``standardizer_layout``)."""
    return MotionAccumulator(
        layout, {lag: Moments.empty(12) for lag in LAGS}, {lag: Moments.empty(2) for lag in LAGS}
    )


# ---------------------------------------------------------------------------------- the report

# another lag is taken over lag 0 when it leaves at most half of lag 0's unexplained variance
# (a smooth motion correlates with itself a step away, so R^2 alone barely tells the lags
# apart) and explains at least LAG_MIN_GAIN more of it (not float noise)
LAG_RESIDUAL = 0.5
LAG_MIN_GAIN = 0.01


def beats_lag_zero(r2: float, r2_zero: float) -> bool:
    """Whether a fit of R^2 ``r2`` at another lag explains the motion better than lag 0's."""
    return 1 - r2 <= LAG_RESIDUAL * (1 - r2_zero) and r2 >= r2_zero + LAG_MIN_GAIN


def motion_report(acc: MotionAccumulator) -> dict[str, Any]:
    """The JSON-able report of one dataset: {"dataset", "checkable", "reason" (why not, else
    None), "declaration", "episodes", "steps", "skipped": {why: episodes}, "lags", "dims":
    {x..yaw: {"group", "checkable", "reason", "lag", "pairs", "slope", "r", "r2", "r2_by_lag",
    "correlations": {dim: r}, "follows", "sd_action", "sd_motion"}}, "gripper": {"checkable",
    "reason", "lag", "pairs", "r", "r_by_lag", "r2_by_lag", "polarity", "leads"}}. A motion
    dimension's numbers are at the lag taken (0 unless another ``beats_lag_zero``), the
    gripper's at its best lag."""
    layout = acc.layout
    doc: dict[str, Any] = {
        "dataset": layout.dataset,
        "checkable": False,
        "reason": layout.reason or None,
        "declaration": layout.pose.as_json() if layout.pose else None,
        "episodes": acc.episodes,
        "steps": acc.steps,
        "skipped": dict(acc.skipped),
        "lags": list(LAGS),
        "dims": {},
        "gripper": None,
    }
    if layout.reason or layout.pose is None:
        return doc
    if acc.motion[0].n == 0 and acc.gripper[0].n == 0:
        common = max(acc.skipped, key=acc.skipped.get) if acc.skipped else "no episode"
        doc["reason"] = f"no usable episode ({common})"
        return doc
    doc["dims"] = {DIMS[i]: _dim_report(acc, layout.pose, i) for i in range(6)}
    doc["gripper"] = _gripper_report(acc, layout.pose)
    parts = [*doc["dims"].values(), doc["gripper"]]
    doc["checkable"] = any(p["checkable"] for p in parts)
    if not doc["checkable"]:
        doc["reason"] = "; ".join(dict.fromkeys(p["reason"] for p in parts))
    return doc


def _missing(pose: ProprioPose, i: int) -> str:
    """Why the proprio shows no motion in dimension i ("" when it does)."""
    why = f" ({pose.why_not})" if pose.why_not else ""
    if i < 3 and (pose.position is None or pose.position[i] is None):
        return f"the proprio holds no {DIMS[i]} position{why}"
    if i >= 3 and pose.rotation is None:
        return f"the proprio holds no rotation{why}"
    return ""


def _still(fit: dict, mean: float, floor: float) -> str:
    """Why a fit says nothing: a constant action or a motion below ``floor`` ("" otherwise)."""
    if fit["sd_action"] <= 1e-12 + 1e-7 * abs(mean):
        return f"the action is constant ({mean:.3g})"
    if fit["sd_motion"] < floor:
        return f"the observed motion does not move (sd {fit['sd_motion']:.2g} per step)"
    return ""


def _best(fits: list[dict | None]) -> int:
    """Index into LAGS of the best fit by R^2 (the nearer to lag 0 on a tie)."""
    return max(range(len(LAGS)), key=lambda i: (fits[i]["r2"] if fits[i] else -1.0, -abs(LAGS[i])))


def _dim_report(acc: MotionAccumulator, pose: ProprioPose, i: int) -> dict[str, Any]:
    group = "translation" if i < 3 else "rotation"
    out: dict[str, Any] = {"group": group, "checkable": False, "reason": _missing(pose, i)}
    if out["reason"]:
        return out
    fits = [acc.motion[lag].fit(i, 6 + i) for lag in LAGS]
    zero = fits[LAGS.index(0)]
    if zero is None:
        return {**out, "reason": f"fewer than {MIN_PAIRS} paired steps"}
    out["reason"] = _still(zero, float(acc.motion[0].mean[i]), MIN_MOTION_STD[group])
    if out["reason"]:
        return out
    k = _best(fits)
    k = k if beats_lag_zero(fits[k]["r2"], zero["r2"]) else LAGS.index(0)
    lag, fit = LAGS[k], fits[k]
    corr = {}
    for j in GROUPS[group]:
        other = acc.motion[lag].fit(i, 6 + j)
        if not _missing(pose, j) and other["sd_motion"] >= MIN_MOTION_STD[group]:
            corr[DIMS[j]] = other["r"]
    return {
        **out,
        "checkable": True,
        "reason": None,
        "lag": lag,
        **fit,
        "r2_by_lag": [f["r2"] if f else None for f in fits],
        "correlations": corr,
        "follows": max(corr, key=lambda d: abs(corr[d])),
    }


def _gripper_report(acc: MotionAccumulator, pose: ProprioPose) -> dict[str, Any]:
    out: dict[str, Any] = {"checkable": False, "reason": ""}
    if pose.gripper is None:
        why = f" ({pose.why_not})" if pose.why_not else ""
        return {**out, "reason": f"the proprio holds no gripper state{why}"}
    fits = [acc.gripper[lag].fit(0, 1) for lag in LAGS]
    zero = fits[LAGS.index(0)]
    if zero is None:
        return {**out, "reason": f"fewer than {MIN_PAIRS} paired steps"}
    if zero["sd_action"] == 0:
        return {**out, "reason": "the gripper command never changes"}
    if zero["sd_motion"] == 0:
        return {**out, "reason": "the gripper state never changes"}
    k = _best(fits)  # a step signal's lag is exact; the findings compare it with lag 0
    r = fits[k]["r"]
    return {
        "checkable": True,
        "reason": None,
        "lag": LAGS[k],
        "pairs": fits[k]["pairs"],
        "r": r,
        "r_by_lag": [f["r"] if f else None for f in fits],
        "r2_by_lag": [f["r2"] if f else None for f in fits],
        "polarity": "agrees" if r >= 0 else "inverted",
        "leads": LAGS[k] >= 0,
    }
