"""Findings of the motion check (``qa_motion.motion_report``) and its plot.

Each finding is dataset-level, with a stable code and a severity (as ``qa_episode.FLAG_CODES``;
codes never change meaning). The thresholds come from the physics of a tracked command, not
from any planted error (docs/qa_motion.md says why):

- R2_MIN 0.5: the action explains at least half of the observed motion's variance; below it
  neither a sign nor a scale is trusted. A correct delta of a position-controlled arm explains
  most of it (0.9+ on real arms; exactly 1 for actions relabelled from the state).
- SCALE_TOLERANCE 2: a controller that tracks its command realizes between half and all of it
  per step (lag, compliance, contact); a slope outside [1/2, 2] is units or a normalization
  (degrees 57.3, centimetres 100, millimetres 1000, a velocity per second at 5-30 Hz).
- R2_UNRELATED 0.1: an action explaining under a tenth of a moving dimension's variance does
  not drive it.
- FRAME_MARGIN 0.1: an action dimension follows another observed dimension when that one
  explains R2_MIN and at least this much more than its own.
- GRIPPER_R_MIN 0.5: a command and a state that agree (or disagree) on most steps.
- a lag other than 0 (``qa_motion.beats_lag_zero``) must halve lag 0's unexplained variance:
  a smooth motion correlates with itself a step away, so the wrong lag still fits well.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from oxe_pipeline.core import figures, schema
from oxe_pipeline.stats.qa_flags import MOTION_FLAG_CODES
from oxe_pipeline.stats.qa_motion import DIMS, LAG_MIN_GAIN, LAG_RESIDUAL, beats_lag_zero

R2_MIN = 0.5
SCALE_TOLERANCE = 2.0
R2_UNRELATED = 0.1
FRAME_MARGIN = 0.1
GRIPPER_R_MIN = 0.5
UNIT_FACTORS = {
    57.29578: "degrees for radians?",
    1 / 57.29578: "radians for degrees?",
    100.0: "centimetres for metres?",
    1000.0: "millimetres for metres?",
}


def thresholds() -> dict[str, float]:
    """The thresholds the findings use, for the QA document."""
    return {
        "r2_min": R2_MIN,
        "scale_tolerance": SCALE_TOLERANCE,
        "r2_unrelated": R2_UNRELATED,
        "frame_margin": FRAME_MARGIN,
        "lag_residual": LAG_RESIDUAL,
        "lag_min_gain": LAG_MIN_GAIN,
        "gripper_r_min": GRIPPER_R_MIN,
    }


def _finding(flag: str, dataset: str, dimension: str, text: str) -> dict[str, Any]:
    """One finding in the form of qa's dataset findings (flag, code, severity, field, dims,
    reason) plus the dataset and the motion dimension by name."""
    code, severity = MOTION_FLAG_CODES[flag]
    column = (*DIMS, "gripper").index(dimension)
    name = schema.ACTION_ENCODINGS["eef_delta"]["layout"][column]
    return {
        "flag": flag,
        "code": code,
        "severity": severity,
        "field": schema.ACTION_KEY,
        "dims": [column],
        "dataset": dataset,
        "dimension": dimension,
        "reason": f"{code} {flag}: dataset {dataset}, field {schema.ACTION_KEY}[{column}] "
        f"({name}): {text}",
    }


def _suspect(slope: float) -> str:
    for factor, what in UNIT_FACTORS.items():
        if abs(abs(slope) / factor - 1) < 0.1:
            return f" ({what})"
    return ""


def _dim_findings(dataset: str, name: str, d: dict[str, Any]) -> list[dict[str, Any]]:
    """The findings of one checkable motion dimension, the frame first (it explains the rest)."""
    r2, follows = d["r2"], d["follows"]
    theirs = d["correlations"][follows] ** 2
    if follows != name and theirs >= R2_MIN and theirs > r2 + FRAME_MARGIN:
        r = d["correlations"][follows]
        return [
            _finding(
                "action_frame",
                dataset,
                name,
                f"the action follows the observed {follows} (r = {r:+.2f}), not {name} "
                f"(r = {d['r']:+.2f}): a swapped or rotated frame",
            )
        ]
    if r2 < R2_UNRELATED:
        why = f"the action explains R^2 = {r2:.2f} of the observed motion (sd {d['sd_motion']:.2g})"
        return [_finding("action_unexplained", dataset, name, why)]
    out = []
    if r2 >= R2_MIN and d["r"] < 0:
        why = (
            f"the action moves against the observed motion (slope {d['slope']:+.3g}, R^2 {r2:.2f})"
        )
        out.append(_finding("action_sign_flipped", dataset, name, why))
    scale = abs(d["slope"])
    if r2 >= R2_MIN and not 1 / SCALE_TOLERANCE <= scale <= SCALE_TOLERANCE:
        why = f"{scale:.3g}x the observed motion{_suspect(scale)} (R^2 {r2:.2f})"
        out.append(_finding("action_scale", dataset, name, why))
    if d["lag"] != 0 and r2 >= R2_MIN:
        r2_zero = d["r2_by_lag"][len(d["r2_by_lag"]) // 2]
        why = (
            f"the action matches the motion {d['lag']:+d} step(s) later (R^2 {r2:.2f}, "
            f"{r2_zero:.2f} at lag 0)"
        )
        out.append(_finding("action_lag", dataset, name, why))
    return out


def _gripper_findings(dataset: str, g: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    if g["r"] <= -GRIPPER_R_MIN:
        why = f"the command (1 = open) runs against the measured opening (r = {g['r']:+.2f})"
        out.append(_finding("gripper_inverted", dataset, "gripper", why))
    r2_zero = g["r2_by_lag"][len(g["r2_by_lag"]) // 2]
    if not g["leads"] and abs(g["r"]) >= GRIPPER_R_MIN and beats_lag_zero(g["r"] ** 2, r2_zero):
        why = f"the command follows the measured state by {-g['lag']} step(s) instead of leading it"
        out.append(_finding("action_lag", dataset, "gripper", why))
    return out


def motion_flags(report: dict[str, Any]) -> list[dict[str, Any]]:
    """A ``motion_report`` -> its findings: [{"flag", "code", "severity", "field": "action",
    "dims": [column], "dataset", "dimension" (x..yaw, gripper), "reason" (one line)}], in DIMS
    order then the gripper; empty when nothing is checkable."""
    if not report["checkable"]:
        return []
    out = []
    for name in DIMS:
        d = report["dims"][name]
        if d["checkable"]:
            out += _dim_findings(report["dataset"], name, d)
    if report["gripper"]["checkable"]:
        out += _gripper_findings(report["dataset"], report["gripper"])
    return out


COLUMNS = (*DIMS, "gripper")
COLOURS = {"ok": "#b7e1b0", "warning": "#f6c86b", "error": "#ee8a80", None: "#ececec"}


def _cell(report: dict[str, Any], column: str, worst: dict[str, str]) -> tuple[str, str]:
    """(text, colour) of one dataset's column: slope and R^2 (r and lag for the gripper); no
    text where it is not checkable."""
    part = report["gripper"] if column == "gripper" else report["dims"].get(column)
    if not report["checkable"] or not part or not part["checkable"]:
        return "", COLOURS[None]
    if column == "gripper":
        text = f"r {part['r']:+.2f}, lag {part['lag']:+d}"
    else:
        text = f"{part['slope']:+.3g}, R² {part['r2']:.2f}"
    return text, COLOURS[worst.get(column, "ok")]


def plot_motion(reports: Sequence[dict[str, Any]], path: str) -> str:
    """A PNG grid, one row per dataset and one column per dimension (x..yaw, gripper): the
    slope of the action on the observed motion and R^2 (the gripper: r and its lag), coloured
    by the worst finding (green none, orange warning, red error, grey not checkable). Same
    reports, same bytes. Returns path."""
    from matplotlib.colors import to_rgb  # lazily, with pyplot

    plt = figures.pyplot()
    rows = list(reports)
    grid = np.zeros((len(rows), len(COLUMNS), 3))
    fig, ax = plt.subplots(figsize=(1.15 * len(COLUMNS) + 3.0, 0.26 * len(rows) + 1.0))
    for y, report in enumerate(rows):
        worst: dict[str, str] = {}
        for f in motion_flags(report):
            if worst.get(f["dimension"]) != "error":
                worst[f["dimension"]] = f["severity"]
        for x, column in enumerate(COLUMNS):
            text, colour = _cell(report, column, worst)
            grid[y, x] = to_rgb(colour)
            if text:
                ax.text(x, y, text, ha="center", va="center", fontsize=6)
    ax.imshow(grid, aspect="auto", interpolation="nearest")
    ax.set_xticks(range(len(COLUMNS)), COLUMNS, fontsize=8)
    ax.set_xticks(np.arange(len(COLUMNS)) + 0.5, minor=True)
    ax.set_yticks(np.arange(len(rows)) + 0.5, minor=True)
    ax.grid(which="minor", color="white", linewidth=1.5)
    ax.xaxis.tick_top()
    names = [r["dataset"].replace("_converted_externally_to_rlds", "") for r in rows]
    ax.set_yticks(range(len(rows)), names, fontsize=6.5)
    ax.tick_params(which="both", length=0)
    ax.set_title("action vs observed motion: slope, R² per dimension", fontsize=9, pad=14)
    return figures.save_figure(fig, path)
