"""The registry of `oxe qa`'s flags: each name with its stable code and severity, and the one
way a finding's reason is written (one line naming the dataset, the episode, the step range and
the field)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from oxe_pipeline.core import schema

# per-episode flags, in the order documents list them (new flags are appended, never renamed)
FLAGS = (
    "idle",
    "duplicate",
    "outlier_action",
    "static_gripper",
    "blank_frames",
    "frozen_frames",
    "placeholder_instruction",
    "short",
    "clipped",
    "action_jump",
    "frozen_proprio",
    "near_duplicate",
)
# findings about a whole dataset, reported once per dataset ("dataset_findings"), never per
# episode
# the action-motion check's dataset-level flags (qa_motion_flags) -> (stable code, severity);
# "error": the action means something else than its schema says (normalization cannot fix
# it); "warning": a curator should look
MOTION_FLAG_CODES = {
    "action_sign_flipped": ("QA101", "error"),
    "action_scale": ("QA102", "warning"),
    "action_frame": ("QA103", "error"),
    "gripper_inverted": ("QA104", "error"),
    "action_lag": ("QA105", "warning"),
    "action_unexplained": ("QA106", "warning"),
}
DATASET_FLAGS = ("constant_dimension", "statistics_mismatch")  # and the motion flags above
# each flag's stable code and severity ("error": unusable for training as it is; "warning":
# a curator should look; "info": often the data's nature), for reports and CI gating
# (`oxe qa --fail-on SEVERITY`). Codes never change meaning; new flags get new codes.
SEVERITIES = ("info", "warning", "error")
FLAG_CODES = {
    "idle": ("QA001", "warning"),
    "duplicate": ("QA002", "warning"),
    "outlier_action": ("QA003", "warning"),
    "static_gripper": ("QA004", "info"),
    "blank_frames": ("QA005", "error"),
    "frozen_frames": ("QA006", "warning"),
    "placeholder_instruction": ("QA007", "warning"),
    "short": ("QA008", "error"),
    "clipped": ("QA009", "warning"),
    "action_jump": ("QA010", "warning"),
    "frozen_proprio": ("QA011", "warning"),
    "constant_dimension": ("QA012", "info"),
    "statistics_mismatch": ("QA013", "error"),
    "near_duplicate": ("QA014", "warning"),
    **MOTION_FLAG_CODES,
}


def flags_at_least(summary: dict[str, Any], severity: str) -> dict[str, int]:
    """Episodes (for a dataset-level flag: datasets' findings) flagged with a severity of at
    least ``severity``, per flag, over a run's datasets (``run_qa``'s summary); empty when
    none."""
    floor = SEVERITIES.index(severity)
    out: dict[str, int] = {}
    total = summary["total"]
    for flag, (_, sev) in FLAG_CODES.items():
        n = total["flagged"].get(flag, 0) + total.get("dataset_flagged", {}).get(flag, 0)
        if SEVERITIES.index(sev) >= floor and n:
            out[flag] = n
    return out


def steps_text(start: int, end: int) -> str:
    """Step range [start, end) as a reason names it: "step 4" or "steps 4-9" (inclusive)."""
    return f"step {start}" if end - start <= 1 else f"steps {start}-{end - 1}"


def dim_name(field: str, dim: int, encoding: str | None = None, width: int = 0) -> str:
    """A dim of "action" or "proprio" as a reason names it: "action[1] (dy)" when the action
    encoding's layout names it (``width``: the action's A), else "observation/proprio[1]"."""
    if field == "action":
        spec = schema.ACTION_ENCODINGS.get(encoding or "eef_delta")
        if spec is not None and spec["dim"] == width and dim < width:
            return f"{schema.ACTION_KEY}[{dim}] ({spec['layout'][dim]})"
        return f"{schema.ACTION_KEY}[{dim}]"
    return f"{schema.PROPRIO_KEY}[{dim}]"


def reason(flag: str, dataset: str, where: str, field: str, text: str) -> str:
    """One finding as one line: "QA009 clipped: dataset NAME, WHERE, field FIELD: TEXT".
    ``where``: "episode train/3, steps 4-9" or "all 24 episodes"."""
    code = FLAG_CODES[flag][0]
    return f"{code} {flag}: dataset {dataset}, {where}, field {field}: {text}"


def episode_where(split: str, index: int, ranges: Sequence[tuple[int, int]]) -> str:
    """ "episode SPLIT/INDEX, steps S-E" for the first range (", and N more" when more)."""
    out = f"episode {split}/{index}"
    if ranges:
        out += ", " + steps_text(*ranges[0])
        if len(ranges) > 1:
            out += f" and {len(ranges) - 1} more range{'s' if len(ranges) > 2 else ''}"
    return out
