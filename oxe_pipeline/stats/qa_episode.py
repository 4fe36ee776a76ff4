"""`oxe qa` per episode: the flags (each with a stable code and a severity) and the checks of
one read episode (``check_episode``); ``qa`` runs them over datasets and writes the reports."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import EpisodeError, OxeError
from oxe_pipeline.io import image_codec
from oxe_pipeline.stats import qa_checks as checks

FLAGS = (
    "idle",
    "duplicate",
    "outlier_action",
    "static_gripper",
    "blank_frames",
    "frozen_frames",
    "placeholder_instruction",
    "short",
)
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
}


def flags_at_least(summary: dict[str, Any], severity: str) -> dict[str, int]:
    """Episodes flagged with a severity of at least ``severity``, per flag, over a run's
    datasets (``run_qa``'s summary); empty when none."""
    floor = SEVERITIES.index(severity)
    out: dict[str, int] = {}
    for flag, (_, sev) in FLAG_CODES.items():
        n = summary["total"]["flagged"].get(flag, 0)
        if SEVERITIES.index(sev) >= floor and n:
            out[flag] = n
    return out


@dataclasses.dataclass
class EpisodeQA:
    """One episode's findings: the contract's fields plus the details the parquet table keeps
    (steps outside the action bounds, blank and frozen frames) and the duplicate key."""

    split: str
    index: int
    num_steps: int
    flags: set[str]
    idle_steps: list[tuple[int, int]]
    key: bytes
    blank_frames: int = 0
    frozen_frames: int = 0
    outlier_steps: int = 0
    duplicate_of: str | None = None

    def as_json(self) -> dict[str, Any]:
        """The episode as ``oxe_qa.json`` lists it (flags in FLAGS order)."""
        return {
            "split": self.split,
            "index": self.index,
            "num_steps": self.num_steps,
            "flags": [f for f in FLAGS if f in self.flags],
            "idle_steps": [[s, e] for s, e in self.idle_steps],
            "duplicate_of": self.duplicate_of,
        }


@dataclasses.dataclass
class EpisodeArrays:
    """What the dataset-level checks need of one episode, kept after its pass: the actions
    float32 [T, A] and the proprio float32 [T, P] (None when the episode has none)."""

    action: np.ndarray
    proprio: np.ndarray | None = None


def _where(name: str, split: str, index: int, field: str | None, reason: str) -> EpisodeError:
    return EpisodeError(reason, dataset=name, split=split, episode=str(index), field=field)


def _actions(steps: dict[str, Any], name: str, split: str, index: int) -> np.ndarray:
    """The episode's actions as float64 [T, A]; EpisodeError when missing, not 2-D numbers,
    or not finite."""
    if schema.ACTION_KEY not in steps:
        raise _where(name, split, index, schema.ACTION_KEY, "the episode has no actions")
    try:
        action = np.asarray(steps[schema.ACTION_KEY], np.float64)
    except (TypeError, ValueError):
        raise _where(name, split, index, schema.ACTION_KEY, "actions are not numbers") from None
    if action.ndim == 1:
        action = action[:, None]
    if action.ndim != 2:
        raise _where(name, split, index, schema.ACTION_KEY, f"actions of shape {action.shape}")
    bad = np.flatnonzero(~np.isfinite(action).all(axis=1))
    if bad.size:
        raise _where(
            name, split, index, schema.ACTION_KEY, f"non-finite action at step {int(bad[0])}"
        )
    return action


def declared_design(conversion: dict[str, Any]) -> list[str]:
    """What a dataset's standardizer declares it lacks (its conversion record): "no_language"
    (no instruction source: the language is blank on purpose, as Octo blanks it) and
    "no_wrist_camera". Reported once per dataset; never a defect of its episodes."""
    out = []
    if "language" in conversion and conversion["language"] is None:
        out.append("no_language")
    if conversion.get("cameras", {}).get("wrist", "") is None:
        out.append("no_wrist_camera")
    return out


def check_episode(
    episode: dict[str, dict[str, Any]],
    name: str,
    split: str,
    index: int,
    encoding: str | None,
    declared: Sequence[str] = (),
) -> tuple[EpisodeQA, EpisodeArrays]:
    """Run every per-episode check on one read episode (``rlds.iter_episodes`` form).

    Out: the findings (all flags but the dataset-level ones of ``dataset_pass`` and
    ``duplicate``, which needs the whole run) and the arrays ``dataset_pass`` needs. Raises
    EpisodeError naming the dataset, split, episode and field for unusable data."""
    steps, meta = episode["steps"], episode["episode_metadata"]
    action = _actions(steps, name, split, index)
    motion, grippers, absolute = checks.action_dims(encoding, action.shape[1])
    idle = checks.idle_mask(action, motion, grippers, absolute)
    ranges = checks.runs(idle)
    flags = set()
    if checks.has_idle_run(ranges):
        flags.add("idle")
    if checks.static_gripper(action, grippers):
        flags.add("static_gripper")
    if checks.is_short(len(action)):
        flags.add("short")
    texts = list(steps.get(schema.LANGUAGE_KEY, []))
    if "no_language" not in declared and checks.placeholder_instruction(texts):
        flags.add("placeholder_instruction")
    key = hashlib.blake2b(checks.action_digest(action), digest_size=16)
    record = EpisodeQA(split, index, len(action), flags, ranges, b"")
    for role, present in (("primary", True), ("wrist", False)):
        field = schema.observation_image_key(role)
        if field not in steps or not bool(meta.get(schema.image_flag_path(role), present)):
            continue  # a padded or missing camera is not a defect
        try:
            seen = checks.camera_findings(list(steps[field]), idle, wrist=role == "wrist")
        except image_codec.ImageDecodeError as exc:
            raise _where(name, split, index, field, str(exc)) from None
        record.blank_frames += seen.blank_frames
        record.frozen_frames += seen.frozen_frames
        key.update(seen.signature)
    if record.blank_frames:
        flags.add("blank_frames")
    if record.frozen_frames:
        flags.add("frozen_frames")
    record.key = key.digest()
    proprio = steps.get(schema.PROPRIO_KEY)
    if proprio is not None:
        proprio = np.asarray(proprio, np.float32).reshape(len(action), -1)
    return record, EpisodeArrays(action.astype(np.float32), proprio)


def dataset_pass(
    name: str, encoding: str | None, episodes: Sequence[EpisodeQA], arrays: Sequence[EpisodeArrays]
) -> dict[str, Any]:
    """The checks that need a whole dataset, run once its episodes are checked: flags steps
    outside the dataset's action bounds (``outlier_action``) on the records in place.
    episodes and arrays: one per episode, in the same order. Out: dataset-level findings
    (for the QA document). OxeError when the episodes' action widths differ."""
    if not arrays:
        return {}
    width = {a.action.shape[1] for a in arrays}
    if len(width) > 1:
        raise OxeError(f"dataset {name}: episodes have actions of widths {sorted(width)}")
    motion = checks.action_dims(encoding, width.pop())[0]
    lo, hi = checks.outlier_bounds(np.concatenate([a.action for a in arrays]), motion)
    for record, a in zip(episodes, arrays, strict=True):
        record.outlier_steps = checks.outlier_steps(a.action, lo, hi)
        if record.outlier_steps:
            record.flags.add("outlier_action")
    return {}
