"""Standardizers written as small TOML or YAML files, for datasets no built-in one knows.

Example (TOML)::

    name = "my_lab_pick_place"
    version = "0.1.0"
    robot = "UR5e with Robotiq gripper"
    sources = ["our lab's dataset README"]
    proprio = "observation/state[0:7]"
    language = "language_instruction"      # or "" / omitted for none

    [cameras]
    primary = "observation/image"
    wrist = "observation/wrist_image"

    [action]                               # encoding defaults to "eef_delta"
    translation = "action[0:3]"
    rotation = "quat_to_euler(action[3:7])"
    gripper = { source = "action[7]", rule = "clip_invert" }

    [motion]                               # optional: where the proprio holds the EEF pose
    position = [0, 1, 2]                   # proprio columns of x, y, z (oxe qa's motion check)
    rotation = { format = "quat_xyzw", start = 3 }
    gripper = { column = 7, polarity = "closed" }
    # or: why_not = "observation/state holds joint angles"

The same keys work in YAML. Every key is checked: a typo gets an error that names it and the
closest valid key. ``oxe convert NAME --src SRC --out DIR --spec FILE`` validates the file against
the source's features before any work starts.
"""

from __future__ import annotations

import os
from typing import Any

from oxe_pipeline.core.errors import SpecError
from oxe_pipeline.core.settings_files import check_keys, load_table
from standardizers.motion import pose_from_dict
from standardizers.spec import (
    ActionLayout,
    Cameras,
    Gripper,
    Standardizer,
    bimanual_joint_position,
    eef_delta,
    joint_position,
)

TOP_KEYS = {
    "name",
    "version",
    "robot",
    "sources",
    "notes",
    "cameras",
    "action",
    "proprio",
    "language",
    "drop_first_step",
    "drop_last_step",
    "keep_episode_if",
    "subsample",
    "depth",
    "motion",
}
CAMERA_KEYS = {"primary", "secondary", "wrist"}
ACTION_KEYS = {
    "eef_delta": {"encoding", "translation", "rotation", "gripper"},
    "joint_position": {"encoding", "joints", "gripper"},
    "bimanual_joint_position": {
        "encoding",
        "left_joints",
        "left_gripper",
        "right_joints",
        "right_gripper",
    },
}
GRIPPER_KEYS = {"source", "rule"}


def load_spec_file(path: str) -> Standardizer:
    """Read a TOML (.toml) or YAML (.yaml/.yml) standardizer file; SpecError names bad keys."""
    data = load_table(path, "spec file")
    return standardizer_from_dict(data, origin=path)


def standardizer_from_dict(data: Any, origin: str = "spec") -> Standardizer:
    """A plain dict (parsed TOML/YAML) -> a checked Standardizer."""
    if not isinstance(data, dict):
        raise SpecError(f"{origin}: the top level must be a table of keys")
    check_keys(data, TOP_KEYS, origin)
    for key in ("name", "cameras", "action"):
        if key not in data:
            raise SpecError(f"{origin}: missing required key {key!r}")
    name = _string(data, "name", origin)
    cameras = data["cameras"]
    if not isinstance(cameras, dict):
        raise SpecError(f"{origin}: [cameras] must be a table")
    check_keys(cameras, CAMERA_KEYS, f"{origin} [cameras]")
    action = data["action"]
    if not isinstance(action, dict):
        raise SpecError(f"{origin}: [action] must be a table")
    encoding = action.get("encoding", "eef_delta")
    if encoding not in ACTION_KEYS:
        raise SpecError(
            f"{origin} [action]: unknown encoding {encoding!r}; known: {', '.join(ACTION_KEYS)}"
        )
    check_keys(action, ACTION_KEYS[encoding], f"{origin} [action]")
    missing = ACTION_KEYS[encoding] - {"encoding"} - set(action)
    if missing:
        raise SpecError(f"{origin} [action]: missing {', '.join(sorted(missing))}")
    layout = _layout(encoding, action, origin)
    language = data.get("language") or None
    sources = data.get("sources", [f"user spec file {os.path.basename(origin)}"])
    if isinstance(sources, str):
        sources = [sources]
    std = Standardizer(
        name=name,
        version=str(data.get("version", "0.0.1")),
        robot=str(data.get("robot", "unspecified")),
        cameras=Cameras(**{k: (v or None) for k, v in cameras.items()}),
        action=layout,
        proprio=data.get("proprio") or None,
        language=language,
        sources=tuple(str(s) for s in sources),
        drop_first_step=bool(data.get("drop_first_step", False)),
        keep_episode_if=data.get("keep_episode_if"),
        drop_last_step=bool(data.get("drop_last_step", False)),
        subsample=int(data.get("subsample", 1)),
        depth=dict(data.get("depth", {})),
        notes=str(data.get("notes", "")),
        motion=pose_from_dict(data["motion"], origin) if "motion" in data else None,
    )
    try:
        std.check_definition()
        std.expressions()
    except SpecError as exc:
        raise SpecError(f"{origin}: {exc}") from None
    return std


def _layout(encoding: str, action: dict, origin: str) -> ActionLayout:
    def gripper(key: str) -> Gripper:
        value = action[key]
        if isinstance(value, str):
            return Gripper(None, value)  # a rule that needs no source, e.g. "constant_open"
        if not isinstance(value, dict):
            raise SpecError(f"{origin} [action]: {key} must be {{source = ..., rule = ...}}")
        check_keys(value, GRIPPER_KEYS, f"{origin} [action.{key}]")
        if "rule" not in value:
            raise SpecError(f"{origin} [action.{key}]: missing 'rule'")
        return Gripper(value.get("source") or None, value["rule"])

    if encoding == "eef_delta":
        return eef_delta(
            translation=action["translation"],
            rotation=action["rotation"],
            gripper=gripper("gripper"),
        )
    if encoding == "joint_position":
        return joint_position(joints=action["joints"], gripper=gripper("gripper"))
    return bimanual_joint_position(
        left_joints=action["left_joints"],
        left_gripper=gripper("left_gripper"),
        right_joints=action["right_joints"],
        right_gripper=gripper("right_gripper"),
    )


def _string(data: dict, key: str, origin: str) -> str:
    value = data[key]
    if not isinstance(value, str) or not value:
        raise SpecError(f"{origin}: {key!r} must be a non-empty string")
    return value
