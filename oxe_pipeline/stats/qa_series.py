"""The dataset-level checks of ``oxe qa`` over action and proprio series: small pure functions
over a dataset's per-episode arrays, each saying what goes in and what comes out
(``qa_episode.dataset_pass`` runs them). Their thresholds live in ``qa_checks`` with the others
(every ``oxe_qa.json`` records them under "thresholds")."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from oxe_pipeline.stats import qa_checks as checks


def _values(per_episode: Sequence[np.ndarray], width: int) -> np.ndarray:
    """The episodes' [T_i, D] arrays stacked to [N, D] (an empty [0, width] when none)."""
    parts = [np.asarray(a) for a in per_episode if len(a)]
    return np.concatenate(parts) if parts else np.zeros((0, width))


# -------------------------------------------------------------------------- constant dims


def constant_dims(values: np.ndarray) -> list[int]:
    """In: every step's values [N, D] of a dataset (any real dtype). Out: the dims whose spread
    max - min is at most CONSTANT_TOL * max(1, largest magnitude); [] when N = 0."""
    v = checks.as_matrix(values)
    if not len(v):
        return []
    lo, hi = v.min(axis=0), v.max(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        spread = hi - lo
        tol = checks.CONSTANT_TOL * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
    return [int(d) for d in np.flatnonzero(spread <= tol)]


def continuous_dims(values: np.ndarray, skip: Sequence[int] = ()) -> list[int]:
    """In: every step's values [N, D]. Out: the dims not in ``skip`` taking at least
    CLIP_MIN_DISTINCT distinct values (a gripper or a flag takes a few: never clipped)."""
    v = checks.as_matrix(values, None)
    return [
        d
        for d in range(v.shape[1])
        if d not in set(skip) and len(np.unique(v[:, d])) >= checks.CLIP_MIN_DISTINCT
    ]


# ---------------------------------------------------------------------------------- clipped


@dataclasses.dataclass(frozen=True)
class BoundRun:
    """Steps [start, end) of one episode holding dim ``dim`` at the dataset's ``side``
    ("minimum" or "maximum"), whose value is ``value``."""

    dim: int
    start: int
    end: int
    side: str
    value: float


def clip_limits(
    per_episode: Sequence[np.ndarray], dims: Sequence[int]
) -> dict[tuple[int, str], float]:
    """The dataset's extremes that act as limits. In: each episode's values [T_i, D] (one
    field, as stored) and the dims to check (``continuous_dims``). Out: (dim, side) -> value for
    each min or max of a dim that at least CLIP_MIN_EPISODES episodes with different series of
    that dim reach (exact copies count once)."""
    arrays = [checks.as_matrix(a, None) for a in per_episode]
    width = arrays[0].shape[1] if arrays else 0
    cat = _values(arrays, width)
    out: dict[tuple[int, str], float] = {}
    if not len(cat):
        return out
    episode_of_row = np.repeat(np.arange(len(arrays)), [len(a) for a in arrays])
    for d in dims:
        for side, value in (("minimum", cat[:, d].min()), ("maximum", cat[:, d].max())):
            reaching = np.unique(episode_of_row[cat[:, d] == value])
            if len(reaching) < checks.CLIP_MIN_EPISODES:
                continue
            series = {
                hashlib.blake2b(
                    np.ascontiguousarray(arrays[i][:, d]).tobytes(), digest_size=8
                ).digest()
                for i in reaching
            }
            if len(series) >= checks.CLIP_MIN_EPISODES:
                out[(int(d), side)] = float(value)
    return out


def clipped_runs(values: np.ndarray, limits: Mapping[tuple[int, str], float]) -> list[BoundRun]:
    """In: one episode's values [T, D] (the same field and dtype ``clip_limits`` saw) and its
    limits. Out: the runs of at least CLIP_MIN_RUN steps exactly at a limit, by dim and start."""
    v = checks.as_matrix(values, None)
    found = []
    for (d, side), value in sorted(limits.items()):
        for s, e in checks.runs(v[:, d] == v.dtype.type(value)):
            if e - s >= checks.CLIP_MIN_RUN:
                found.append(BoundRun(d, s, e, side, value))
    return sorted(found, key=lambda r: (r.dim, r.start))


# ------------------------------------------------------------------------------------ jumps


def action_changes(
    action: np.ndarray, still: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """In: one episode's actions [T, A], its still steps bool [T] (``idle_mask`` with
    STILL_MOTION_NORM), the ``outlier_bounds`` (lo, hi) [A]. Out: float64 [T-1, A],
    |a[t] - a[t-1]| at row t-1, NaN where step t or t-1 is still (a stop or a start) or
    outside the bounds in that dim (an outlier, flagged as such)."""
    a = checks.as_matrix(action)
    if len(a) < 2:
        return np.zeros((0, a.shape[1]))
    with np.errstate(over="ignore", invalid="ignore"):
        change = np.abs(np.diff(a, axis=0))
    inside = (a >= lo) & (a <= hi)
    moving = ~np.asarray(still, bool)
    keep = inside[1:] & inside[:-1] & (moving[1:] & moving[:-1])[:, None]
    return np.where(keep & np.isfinite(change), change, np.nan)


def change_scale(
    changes: Sequence[np.ndarray], values: np.ndarray, dims: Sequence[int]
) -> np.ndarray:
    """The typical largest change of each dim. In: each episode's ``action_changes``, every
    step's actions [N, A] and the dims to check. Out: float64 [A]: the median over episodes
    (with a kept change) of their largest change, at least JUMP_RANGE_FLOOR times the dim's
    robust range (its OUTLIER_QUANTILES, so outliers do not widen it); inf on other dims and
    where no episode has a kept change."""
    v = checks.as_matrix(values)
    out = np.full(v.shape[1], np.inf)
    for d in dims:
        largest = [np.nanmax(c[:, d]) for c in changes if len(c) and np.isfinite(c[:, d]).any()]
        if largest and len(v):
            with np.errstate(over="ignore", invalid="ignore"):
                q_lo, q_hi = np.percentile(v[:, d], checks.OUTLIER_QUANTILES)
                floor = checks.JUMP_RANGE_FLOOR * (q_hi - q_lo)
            out[d] = max(float(np.median(largest)), float(np.nan_to_num(floor)))
    return out


def jump_steps(changes: np.ndarray, scale: np.ndarray) -> list[tuple[int, int]]:
    """In: one episode's ``action_changes`` [T-1, A] and ``change_scale`` [A]. Out: (dim, step)
    of each change beyond JUMP_K * scale, the step being the later of the two, in step order."""
    c = np.asarray(changes, np.float64)
    if not len(c):
        return []
    with np.errstate(invalid="ignore", over="ignore"):
        big = np.nan_to_num(c, nan=-np.inf) > checks.JUMP_K * np.asarray(scale)[None, :]
    rows, dims = np.nonzero(big)
    return sorted((int(d), int(t) + 1) for t, d in zip(rows, dims, strict=True))


# --------------------------------------------------------------------------- frozen proprio


def frozen_proprio_runs(
    proprio: np.ndarray, idle: np.ndarray, dims: Sequence[int]
) -> list[tuple[int, int]]:
    """In: one episode's proprio [T, P], ``idle_mask`` bool [T] and the dims that vary over the
    dataset. Out: the step ranges [start, end) of at least FROZEN_MIN_FRAMES steps whose
    proprio on ``dims`` repeats exactly while the actions command motion (``stalled_runs``);
    [] without dims."""
    p = checks.as_matrix(proprio, None)[:, list(dims)]
    if not p.shape[1] or len(p) < 2:
        return []
    repeated = np.zeros(len(p), bool)
    repeated[1:] = np.all(p[1:] == p[:-1], axis=1)
    return checks.stalled_runs(repeated, idle, checks.FROZEN_MIN_FRAMES)


# ------------------------------------------------------------------------------- statistics


def moments(values: np.ndarray) -> dict[str, np.ndarray]:
    """Every step's values [N, D] (N >= 1) -> float64 [D] mean, std (ddof 0), min, max, as
    dataset_statistics.json states them."""
    v = checks.as_matrix(values)
    return {"mean": v.mean(0), "std": v.std(0), "min": v.min(0), "max": v.max(0)}


def _field_mismatches(where: str, field: str, stated: Any, values: np.ndarray) -> list[dict]:
    """What of one field's stated statistics {mean, std, min, max: [D]} the values [N, D]
    contradict: one entry per key with the dims, stated and actual numbers."""
    v = checks.as_matrix(values)
    if not len(v):
        return []
    if not isinstance(stated, Mapping):
        return [{"split": where, "field": field, "key": "missing", "dims": [], "stated": None}]
    actual = moments(v)
    scale = np.maximum(actual["max"] - actual["min"], checks.STATS_MIN_SCALE)
    out = []
    for key in checks.STATS_KEYS:
        try:
            said = np.asarray(stated[key], np.float64).reshape(-1)
        except (KeyError, TypeError, ValueError):
            said = np.zeros(0)
        if said.shape != actual[key].shape:
            out.append({"split": where, "field": field, "key": key, "dims": [], "stated": None})
            continue
        tol = checks.STATS_RTOL * np.maximum(scale, np.abs(actual[key]))
        with np.errstate(invalid="ignore", over="ignore"):
            bad = ~(np.abs(said - actual[key]) <= tol)
        for d in np.flatnonzero(bad):
            out.append(
                {
                    "split": where,
                    "field": field,
                    "key": key,
                    "dims": [int(d)],
                    "stated": float(said[d]),
                    "actual": float(actual[key][d]),
                }
            )
    return out


def statistics_mismatches(
    doc: Mapping[str, Any], data: Mapping[str, tuple[np.ndarray, np.ndarray, int]]
) -> list[dict]:
    """Where a dataset_statistics.json disagrees with the data.

    In: the statistics document (``stats.dataset``: every split under "splits", the top level
    for its "split_basis"; a document without "splits" states all the data) and split ->
    (actions [N, A], proprios [N, P], number of episodes) of the data. Out: one entry per
    disagreement {split, field, key, dims, stated, actual}: a statistic off by more than
    STATS_RTOL of its dim's scale, a count (num_transitions, num_trajectories) not the data's,
    a split stated but absent or present but not stated."""
    parts: list[tuple[str, Any, list[str]]] = []
    splits = doc.get("splits")
    if isinstance(splits, Mapping):
        parts += [(s, splits[s], [s]) for s in sorted(splits)]
        missing = sorted(set(data) - set(splits))
        basis = str(doc.get("split_basis") or "+".join(sorted(data)))
        parts.append((f"top level ({basis})", doc, basis.split("+")))
    else:
        missing = []
        parts.append(("top level (all splits)", doc, sorted(data)))
    out = [{"split": s, "field": "split", "key": "missing", "dims": []} for s in missing]
    for where, stated, names in parts:
        if not set(names) <= set(data) or not isinstance(stated, Mapping):
            out.append({"split": where, "field": "split", "key": "absent", "dims": []})
            continue
        actions = _values([data[s][0] for s in names], 0)
        proprios = _values([data[s][1] for s in names], 0)
        counts = {
            "num_transitions": len(actions),
            "num_trajectories": sum(data[s][2] for s in names),
        }
        for key, n in counts.items():
            if key in stated and stated[key] != n:
                out.append(
                    {
                        "split": where,
                        "field": key,
                        "key": "count",
                        "dims": [],
                        "stated": stated[key],
                        "actual": n,
                    }
                )
        out += _field_mismatches(where, "action", stated.get("action"), actions)
        out += _field_mismatches(where, "proprio", stated.get("proprio"), proprios)
    return out
