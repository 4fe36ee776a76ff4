"""`oxe qa`'s checks that need a whole dataset (``dataset_pass``), run once its episodes are
checked: the per-episode flags whose bounds come from the dataset (outlier_action, clipped,
action_jump, frozen_proprio) set on the records in place, and the dataset findings reported
once (constant_dimension, statistics_mismatch)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.stats import qa_series as series
from oxe_pipeline.stats.qa_flags import FLAG_CODES, dim_name, episode_where, reason

if TYPE_CHECKING:
    from oxe_pipeline.stats.qa_episode import EpisodeArrays, EpisodeQA

FINDINGS_KEY = "dataset_findings"


def _finding(flag: str, field: str, dims: list[int], text: str, **extra) -> dict[str, Any]:
    code, severity = FLAG_CODES[flag]
    return {
        "flag": flag,
        "code": code,
        "severity": severity,
        "field": field,
        "dims": dims,
        "reason": text,
        **extra,
    }


def _proprios(arrays: Sequence[EpisodeArrays]) -> list[np.ndarray] | None:
    """Every episode's proprio [T, P] when all have one of the same width, else None."""
    ps = [a.proprio for a in arrays]
    if any(p is None for p in ps) or len({p.shape[1] for p in ps}) != 1:
        return None
    return ps


class _Pass:
    """One dataset's pass: its name, action layout and arrays, and the records it flags."""

    def __init__(self, name, encoding, episodes, arrays, declared):
        self.name, self.encoding = name, encoding
        self.episodes, self.arrays = episodes, arrays
        self.declared = set(declared).union(*(a.declared for a in arrays))
        width = {a.action.shape[1] for a in arrays}
        if len(width) > 1:
            raise OxeError(f"dataset {name}: episodes have actions of widths {sorted(width)}")
        self.width = width.pop()
        self.motion, self.grippers, absolute = checks.action_dims(encoding, self.width)
        self.actions = np.concatenate([a.action for a in arrays])
        dims = (self.motion, self.grippers, absolute)
        self.idle = [
            a.idle if a.idle is not None else checks.idle_mask(a.action, *dims) for a in arrays
        ]
        still = checks.STILL_MOTION_NORM
        self.still = [
            a.still if a.still is not None else checks.idle_mask(a.action, *dims, still)
            for a in arrays
        ]
        self.proprios = _proprios(arrays)
        self.findings: list[dict[str, Any]] = []

    def field(self, field: str, dim: int) -> str:
        return dim_name(field, dim, self.encoding, self.width)

    def flag(self, record: EpisodeQA, flag: str, ranges, field: str, text: str) -> None:
        """Flag ``record`` with ``flag`` and its reason (steps ``ranges``, ``field``, ``text``)."""
        where = episode_where(record.split, record.index, ranges)
        record.flags.add(flag)
        record.reasons.append(reason(flag, self.name, where, field, text))

    def outliers(self) -> tuple[np.ndarray, np.ndarray]:
        """outlier_action: steps outside the dataset's robust action range."""
        lo, hi = checks.outlier_bounds(self.actions, self.motion)
        for record, a in zip(self.episodes, self.arrays, strict=True):
            record.outlier_steps = checks.outlier_steps(a.action, lo, hi)
            if record.outlier_steps:
                bad = (a.action < lo) | (a.action > hi)
                t, d = (int(x[0]) for x in np.nonzero(bad))
                text = (
                    f"{record.outlier_steps} step(s) outside [{lo[d]:.4g}, {hi[d]:.4g}], "
                    f"the first {a.action[t, d]:.4g}"
                )
                self.flag(record, "outlier_action", [(t, t + 1)], self.field("action", d), text)
        return lo, hi

    def static_gripper(self) -> None:
        """static_gripper: the gripper command never changes in an episode that lasts past the
        step where the dataset's episodes first move theirs (the median over those that do; an
        episode that ends before cannot be expected to use it). None declared: no flag."""
        if "no_gripper" in self.declared or not self.grippers:
            return
        firsts = [checks.first_gripper_change(a.action, self.grippers) for a in self.arrays]
        moved = [f for f in firsts if f is not None]
        reach = float(np.median(moved)) if moved else None
        for record, a, first in zip(self.episodes, self.arrays, firsts, strict=True):
            if first is not None or not checks.static_gripper(a.action, self.grippers):
                continue
            if reach is not None and len(a.action) <= reach:
                continue
            field = self.field("action", self.grippers[0])
            value = a.action[0, self.grippers[0]]
            text = f"the gripper command stays {value:.4g} throughout"
            if reach is not None:
                text += f" (the dataset's episodes first change it by step {reach:.0f})"
            self.flag(record, "static_gripper", [(0, len(a.action))], field, text)

    def constant(self) -> tuple[list[int], list[int]]:
        """constant_dimension: per field, the dims that never vary (once per dataset). Out:
        the constant action and proprio dims (declared ones included)."""
        out = []
        fields = [
            ("action", self.actions, set(self.grippers) if "no_gripper" in self.declared else set())
        ]
        if self.proprios is not None:
            skip = set(range(self.proprios[0].shape[1])) if "no_proprio" in self.declared else set()
            fields.append(("proprio", np.concatenate(self.proprios), skip))
        for field, values, declared in fields:
            dims = series.constant_dims(values)
            out.append(dims)
            shown = [d for d in dims if d not in declared]
            if shown:
                names = ", ".join(f"{self.field(field, d)} = {values[0, d]:.6g}" for d in shown)
                where = f"all {len(self.arrays)} episodes"
                text = f"never varies: {names}"
                self.findings.append(
                    _finding(
                        "constant_dimension",
                        field,
                        shown,
                        reason("constant_dimension", self.name, where, field, text),
                    )
                )
        return out[0], out[1] if len(out) > 1 else []

    def clipped(self, constant_action: list[int], constant_proprio: list[int]) -> None:
        """clipped: runs of steps held at a limit of the dataset (``series.clip_limits``)."""
        fields = [
            (
                "action",
                [a.action for a in self.arrays],
                [d for d in self.motion if d not in constant_action],
            )
        ]
        if self.proprios is not None:
            fields.append(("proprio", self.proprios, list(range(self.proprios[0].shape[1]))))
        count = {id(r): 0 for r in self.episodes}
        for field, per_episode, dims in fields:
            values = np.concatenate(per_episode)
            skip = (
                constant_proprio
                if field == "proprio"
                else [d for d in range(values.shape[1]) if d not in dims]
            )
            limits = series.clip_limits(per_episode, series.continuous_dims(values, skip))
            for record, v in zip(self.episodes, per_episode, strict=True):
                for run in series.clipped_runs(v, limits):
                    count[id(record)] += run.end - run.start
                    n = run.end - run.start
                    text = f"{n} steps at the dataset's {run.side} {run.value:.6g}"
                    at = [(run.start, run.end)]
                    self.flag(record, "clipped", at, self.field(field, run.dim), text)
        for record in self.episodes:
            record.clipped_steps = count[id(record)]

    def jumps(self, lo: np.ndarray, hi: np.ndarray, constant_action: list[int]) -> None:
        """action_jump: a step's change far beyond the dim's typical largest change."""
        dims = [d for d in self.motion if d not in constant_action]
        changes = [
            series.action_changes(a.action, still, lo, hi)
            for a, still in zip(self.arrays, self.still, strict=True)
        ]
        scale = series.change_scale(changes, self.actions, dims)
        for record, c in zip(self.episodes, changes, strict=True):
            found = series.jump_steps(c, scale)
            record.jump_steps = len({t for _, t in found})
            for d, t in found[:3]:
                text = (
                    f"changes by {c[t - 1, d]:.4g} in one step, {c[t - 1, d] / scale[d]:.1f} "
                    f"times the dataset's typical largest change {scale[d]:.4g}"
                )
                self.flag(record, "action_jump", [(t - 1, t + 1)], self.field("action", d), text)

    def frozen_proprio(self, constant_proprio: list[int]) -> None:
        """frozen_proprio: the proprio repeated exactly while the actions command motion."""
        if self.proprios is None:
            return
        dims = [d for d in range(self.proprios[0].shape[1]) if d not in constant_proprio]
        for record, p, idle in zip(self.episodes, self.proprios, self.idle, strict=True):
            ranges = series.frozen_proprio_runs(p, idle, dims)
            record.frozen_proprio_steps = sum(e - s for s, e in ranges)
            if ranges:
                n = ranges[0][1] - ranges[0][0]
                text = f"{n} steps the same while the actions move the robot"
                self.flag(record, "frozen_proprio", ranges, schema.PROPRIO_KEY, text)

    def statistics(self, doc: Mapping[str, Any]) -> None:
        """statistics_mismatch: dataset_statistics.json against the data's own numbers."""
        data: dict[str, tuple[list, list, int]] = {}
        for i, (record, a) in enumerate(zip(self.episodes, self.arrays, strict=True)):
            acts, props, n = data.get(record.split, ([], [], 0))
            proprio = (
                self.proprios[i] if self.proprios is not None else np.zeros((len(a.action), 0))
            )
            data[record.split] = (acts + [a.action], props + [proprio], n + 1)
        stacked = {s: (np.concatenate(x), np.concatenate(p), n) for s, (x, p, n) in data.items()}
        groups: dict[tuple[str, str], list[dict]] = {}
        for m in series.statistics_mismatches(doc, stacked):
            groups.setdefault((m["split"], m["field"]), []).append(m)
        for (split, field), found in sorted(groups.items()):
            parts = []
            for m in found[:4]:
                if "actual" in m:
                    dims = f"[{m['dims'][0]}]" if m["dims"] else ""
                    parts.append(
                        f"{m['key']}{dims} states {m['stated']:.6g}, the data {m['actual']:.6g}"
                    )
                else:
                    parts.append(f"{m['key']}")
            more = f" and {len(found) - 4} more" if len(found) > 4 else ""
            text = "; ".join(parts) + more
            dims = sorted({d for m in found for d in m["dims"]})
            self.findings.append(
                _finding(
                    "statistics_mismatch",
                    field,
                    dims,
                    reason(
                        "statistics_mismatch",
                        self.name,
                        f"split {split}",
                        f"dataset_statistics.json {field}",
                        text,
                    ),
                    split=split,
                    mismatches=found,
                )
            )


def dataset_pass(
    name: str,
    encoding: str | None,
    episodes: Sequence[EpisodeQA],
    arrays: Sequence[EpisodeArrays],
    statistics: Mapping[str, Any] | None = None,
    declared: Sequence[str] = (),
    proprio_bounded: Sequence[int] = (),
) -> dict[str, Any]:
    """The checks that need a whole dataset, run once its episodes are checked.

    In: one record and one EpisodeArrays per episode, in the same order; ``statistics``: the
    dataset's dataset_statistics.json content (None: not compared); ``declared``: the design
    its standardizer declares (``declared_design``; what ``check_episode`` was given is in
    the arrays too): a declared gripper gets no static_gripper, a declared gripper or proprio
    that never varies is no finding; ``proprio_bounded``: the proprio columns its motion
    declaration names as the gripper's state or the rotation, which rest at the bounds of what
    they measure by design (fully open or closed; a unit quaternion's w is 1 at no rotation),
    so no clipped there. Flags outlier_action, static_gripper, clipped,
    action_jump and frozen_proprio on the records in place, with their reasons and step
    counts. Out: {"dataset_findings": [{flag, code, severity, field, dims, reason, ...}]}
    (constant_dimension, statistics_mismatch), for the QA document. OxeError when the
    episodes' action widths differ."""
    if not arrays:
        return {FINDINGS_KEY: []}
    run = _Pass(name, encoding, episodes, arrays, declared)
    lo, hi = run.outliers()
    run.static_gripper()
    constant_action, constant_proprio = run.constant()
    run.clipped(constant_action, [*constant_proprio, *proprio_bounded])
    run.jumps(lo, hi, constant_action)
    run.frozen_proprio(constant_proprio)
    if statistics is not None:
        run.statistics(statistics)
    return {FINDINGS_KEY: run.findings}
