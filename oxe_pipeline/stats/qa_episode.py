"""`oxe qa` per episode: the flags (each with a stable code and a severity) and the checks of
one read episode (``check_episode``); ``qa`` runs them over datasets and writes the reports."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import EpisodeError
from oxe_pipeline.io import image_codec
from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.stats import qa_frames, qa_near
from oxe_pipeline.stats.qa_dataset import FINDINGS_KEY, dataset_pass
from oxe_pipeline.stats.qa_flags import (  # re-exported: the flags are part of qa's contract
    DATASET_FLAGS,
    FLAG_CODES,
    FLAGS,
    SEVERITIES,
    episode_where,
    flags_at_least,
    reason,
)
from standardizers import registry
from standardizers.spec import Gripper, Standardizer

__all__ = [
    "DATASET_FLAGS",
    "FINDINGS_KEY",
    "FLAG_CODES",
    "FLAGS",
    "SEVERITIES",
    "EpisodeArrays",
    "EpisodeQA",
    "check_episode",
    "dataset_pass",
    "declared_design",
    "flags_at_least",
    "near_duplicates",
]


@dataclasses.dataclass
class EpisodeQA:
    """One episode's findings: the contract's fields plus the details the parquet table keeps
    (steps outside the action bounds, blank and frozen frames), the duplicate key, one reason
    per finding (``qa_flags.reason``), the step counts of the dataset-level flags and the
    near-duplicate signature with its bucket keys (``qa_near``)."""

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
    reasons: list[str] = dataclasses.field(default_factory=list)
    clipped_steps: int = 0
    jump_steps: int = 0
    frozen_proprio_steps: int = 0
    signature: bytes = b""
    near_keys: tuple[bytes, ...] = ()

    def as_json(self) -> dict[str, Any]:
        """The episode as ``oxe_qa.json`` lists it (flags in FLAGS order, reasons in the order
        the checks found them)."""
        return {
            "split": self.split,
            "index": self.index,
            "num_steps": self.num_steps,
            "flags": [f for f in FLAGS if f in self.flags],
            "idle_steps": [[s, e] for s, e in self.idle_steps],
            "duplicate_of": self.duplicate_of,
            "reasons": list(self.reasons),
        }


@dataclasses.dataclass
class EpisodeArrays:
    """What the dataset-level checks need of one episode, kept after its pass: the actions
    float32 [T, A], the proprio float32 [T, P] (None when the episode has none), the
    dataset's declared design ``check_episode`` was given, and the episode's idle and still
    masks bool [T] (``qa_checks.idle_mask`` at IDLE_MOTION_NORM and STILL_MOTION_NORM of these
    actions; None: ``dataset_pass`` computes them), so the pass need not compute them again."""

    action: np.ndarray
    proprio: np.ndarray | None = None
    declared: tuple[str, ...] = ()
    idle: np.ndarray | None = None
    still: np.ndarray | None = None


def near_duplicates(sig_a: bytes, sig_b: bytes) -> bool:
    """Whether two episodes' ``EpisodeQA.signature`` say they are one episode re-encoded or
    with its actions rounded or noised (``qa_near.close``); False when either is empty."""
    return bool(sig_a) and bool(sig_b) and qa_near.close(sig_a, sig_b)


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
    """What a dataset's standardizer declares it lacks (its conversion record, and the
    registry's standardizer it names): "no_language" (no instruction source: the language is
    blank on purpose, as Octo blanks it), "no_wrist_camera", "no_gripper" (every gripper of
    the action is a constant rule, ``Gripper(None, "constant_open")``) and "no_proprio".
    Reported once per dataset; never a defect of its episodes."""
    out = []
    if "language" in conversion and conversion["language"] is None:
        out.append("no_language")
    if conversion.get("cameras", {}).get("wrist", "") is None:
        out.append("no_wrist_camera")
    std = registry.entries().get(conversion.get("standardizer") or "")
    if isinstance(std, Standardizer):
        grippers = [p for _, p, _ in std.action.parts if isinstance(p, Gripper)]
        if grippers and all(p.source is None for p in grippers):
            out.append("no_gripper")
        if not std.proprio:
            out.append("no_proprio")
    return out


def _episode_reasons(record: EpisodeQA, name: str, texts: list) -> None:
    """The reasons of the flags ``check_episode`` set before the cameras."""
    where = episode_where(record.split, record.index, [(0, record.num_steps)])
    if "idle" in record.flags:
        long = [r for r in record.idle_steps if r[1] - r[0] >= checks.IDLE_MIN_RUN]
        text = f"{long[0][1] - long[0][0]} steps without motion (OpenVLA's no-op test)"
        at = episode_where(record.split, record.index, long)
        record.reasons.append(reason("idle", name, at, schema.ACTION_KEY, text))
    if "short" in record.flags:
        text = f"only {record.num_steps} step(s)"
        record.reasons.append(reason("short", name, where, schema.ACTION_KEY, text))
    if "placeholder_instruction" in record.flags:
        found = next((t for t in texts if checks.is_placeholder(t)), "")
        text = f"placeholder instruction {schema.as_text(found, errors='replace')!r}"
        if not texts:
            text = "no instruction"
        record.reasons.append(
            reason("placeholder_instruction", name, where, schema.LANGUAGE_KEY, text)
        )


def _cameras(record: EpisodeQA, name: str, steps, meta, still, key) -> np.ndarray | None:
    """Blank and frozen frames of the present cameras (``still``: bool [T], the steps whose
    motion a camera would not show), into the record and the content key. Out: the
    thumbnails of the first present camera's sampled frames (None without one)."""
    thumbs = None
    for role, present in (("primary", True), ("wrist", False)):
        field = schema.observation_image_key(role)
        if field not in steps or not bool(meta.get(schema.image_flag_path(role), present)):
            continue  # a padded or missing camera is not a defect
        try:
            seen = qa_frames.camera_findings(list(steps[field]), still, wrist=role == "wrist")
        except image_codec.ImageDecodeError as exc:
            raise _where(name, record.split, record.index, field, str(exc)) from None
        record.blank_frames += seen.blank_frames
        record.frozen_frames += seen.frozen_frames
        key.update(seen.signature)
        thumbs = seen.thumbs if thumbs is None else thumbs
        for flag, ranges, count in (
            ("blank_frames", seen.blank_ranges, seen.blank_frames),
            ("frozen_frames", seen.frozen_ranges, seen.frozen_frames),
        ):
            if ranges:
                record.flags.add(flag)
                where = episode_where(record.split, record.index, ranges)
                what = "blank (near-constant)" if flag == "blank_frames" else "frozen while moving"
                text = f"{count} frame(s) {what}"
                record.reasons.append(reason(flag, name, where, field, text))
    return thumbs


def check_episode(
    episode: dict[str, dict[str, Any]],
    name: str,
    split: str,
    index: int,
    encoding: str | None,
    declared: Sequence[str] = (),
) -> tuple[EpisodeQA, EpisodeArrays]:
    """Run every per-episode check on one read episode (``rlds.iter_episodes`` form).

    Out: the findings (all flags but those of ``dataset_pass`` (static_gripper among them) and
    ``duplicate`` / ``near_duplicate``, which need the whole run, for which the record carries
    its content key, near-duplicate signature and bucket keys) and the arrays
    ``dataset_pass`` needs. ``declared``: ``declared_design`` of the dataset (no language: no
    placeholder_instruction). Raises EpisodeError naming the
    dataset, split, episode and field for unusable data."""
    steps, meta = episode["steps"], episode["episode_metadata"]
    action = _actions(steps, name, split, index)
    stored = action.astype(np.float32)  # the standard schema's dtype, as the arrays keep it
    motion, grippers, absolute = checks.action_dims(encoding, action.shape[1])
    idle = checks.idle_mask(stored, motion, grippers, absolute)
    ranges = checks.runs(idle)
    flags = set()
    if checks.has_idle_run(ranges):
        flags.add("idle")
    if checks.is_short(len(action)):
        flags.add("short")
    texts = list(steps.get(schema.LANGUAGE_KEY, []))
    if "no_language" not in declared and checks.placeholder_instruction(texts):
        flags.add("placeholder_instruction")
    key = hashlib.blake2b(checks.action_digest(action), digest_size=16)
    record = EpisodeQA(split, index, len(action), flags, ranges, b"")
    _episode_reasons(record, name, texts)
    still = checks.idle_mask(stored, motion, grippers, absolute, checks.STILL_MOTION_NORM)
    thumbs = _cameras(record, name, steps, meta, still, key)
    record.key = key.digest()
    if len(action):
        record.signature = qa_near.signature(action, motion, thumbs)
        record.near_keys = qa_near.near_keys(record.signature)
    proprio = steps.get(schema.PROPRIO_KEY)
    if proprio is not None:
        proprio = np.asarray(proprio, np.float32).reshape(len(action), -1)
    return record, EpisodeArrays(stored, proprio, tuple(declared), idle, still)
