"""Where a standardizer's proprio holds the end effector: the declaration motion QA reads.

A datasheet says, beside its proprio expression, which proprio columns are the end effector's
position (x, y, z; None for an axis the proprio lacks), which its rotation and in which format
(``ROTATION_FORMATS``), and which the gripper state and its polarity (``POLARITIES``)::

    motion=ProprioPose(position=(0, 1, 2), rotation=Rotation("quat_xyzw", 3),
                       gripper=GripperState(7, "closed"))
    motion=not_checkable("observation/state holds joint angles (TFDS description)")

``why_not`` says what the declaration leaves out and why (joint angles, an unpublished layout):
``oxe_pipeline.stats.qa_motion`` prints it as "not checkable: <why>" instead of a finding. The
columns are those of the *standardized* proprio (after the proprio expression). ``proprio_of``
lays a canonical pose out in the declared formats, so generated samples hold what the real
dataset holds (a quaternion where it stores one).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from oxe_pipeline.core.errors import SpecError
from oxe_pipeline.core.settings_files import check_keys
from standardizers import rotations

# format -> width; every format is read as euler angles of standardizers.rotations (the
# standard schema's rotation delta is the next-step change of those angles)
ROTATION_FORMATS = {
    "euler": 3,  # roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll) (rotations.py)
    "quat_xyzw": 4,  # scalar last, as tensorflow_graphics and rotations.py
    "quat_wxyz": 4,  # scalar first, as SAPIEN (ManiSkill) poses
    "axis_angle": 3,  # rotation vector, axis * angle (bc_z's present/axis_angle)
}
POLARITIES = {
    "open": "a larger value is more open (an opening width, or 1 = open)",
    "closed": "a larger value is more closed (1 = closed)",
}
AXES = ("x", "y", "z")


@dataclasses.dataclass(frozen=True)
class Rotation:
    """The rotation's format (a ROTATION_FORMATS key) and its first proprio column."""

    format: str
    start: int

    @property
    def columns(self) -> tuple[int, ...]:
        return tuple(range(self.start, self.start + ROTATION_FORMATS[self.format]))


@dataclasses.dataclass(frozen=True)
class GripperState:
    """The proprio column of the measured gripper state and what a larger value means."""

    column: int
    polarity: str = "open"


@dataclasses.dataclass(frozen=True)
class ProprioPose:
    """Where the standardized proprio holds the end-effector pose (see the module docstring)."""

    position: tuple[int | None, int | None, int | None] | None = None
    rotation: Rotation | None = None
    gripper: GripperState | None = None
    why_not: str = ""

    def check(self, name: str, proprio_dim: int | None = None) -> None:
        """SpecError naming the dataset for an unknown format or polarity, a column used twice,
        or (given the proprio's width P) a column >= P."""
        if self.rotation is not None and self.rotation.format not in ROTATION_FORMATS:
            raise SpecError(
                f"{name}: motion: unknown rotation format {self.rotation.format!r}; known: "
                f"{', '.join(ROTATION_FORMATS)}"
            )
        if self.gripper is not None and self.gripper.polarity not in POLARITIES:
            raise SpecError(
                f"{name}: motion: unknown gripper polarity {self.gripper.polarity!r}; known: "
                f"{', '.join(POLARITIES)}"
            )
        used = self.columns()
        if len(set(used)) != len(used) or any(c < 0 for c in used):
            raise SpecError(f"{name}: motion: proprio columns {used} repeat or are negative")
        if proprio_dim is not None and used and max(used) >= proprio_dim:
            raise SpecError(
                f"{name}: motion declares proprio column {max(used)}, the proprio has "
                f"{proprio_dim} column(s)"
            )

    def columns(self) -> list[int]:
        """Every proprio column the declaration names."""
        out = [c for c in (self.position or ()) if c is not None]
        out += list(self.rotation.columns) if self.rotation else []
        return out + ([self.gripper.column] if self.gripper else [])

    def positions(self, proprio: np.ndarray) -> dict[str, np.ndarray]:
        """Axis name -> its position [T] (float64) for the axes the proprio holds."""
        cols = self.position or (None, None, None)
        return {
            a: np.asarray(proprio[:, c], np.float64)
            for a, c in zip(AXES, cols, strict=True)
            if c is not None
        }

    def euler(self, proprio: np.ndarray) -> np.ndarray | None:
        """The rotation as euler angles [T, 3] (roll, pitch, yaw), None when undeclared;
        ValueError for a zero quaternion."""
        if self.rotation is None:
            return None
        value = np.asarray(proprio[:, list(self.rotation.columns)], np.float64)
        fmt = self.rotation.format
        if fmt == "euler":
            return value
        if fmt == "axis_angle":
            return rotations.axis_angle_to_euler(value)
        return rotations.quat_to_euler(value if fmt == "quat_xyzw" else np.roll(value, -1, axis=1))

    def gripper_open(self, proprio: np.ndarray) -> np.ndarray | None:
        """The gripper state [T] signed so that larger is more open; None when undeclared."""
        if self.gripper is None:
            return None
        value = np.asarray(proprio[:, self.gripper.column], np.float64)
        return value if self.gripper.polarity == "open" else -value

    def proprio_of(self, canonical: np.ndarray, width: int) -> np.ndarray:
        """A canonical proprio [T, 7] (xyz, roll/pitch/yaw, gripper 1 = open) -> [T, width]:
        its columns padded or cut to ``width``, then the declared parts rewritten at their
        columns in their formats (a quaternion, a rotation vector, 1 - opening for "closed")."""
        canonical = np.asarray(canonical, np.float64)
        out = np.zeros((len(canonical), width))
        out[:, : min(width, 7)] = canonical[:, :width]
        for axis, col in enumerate(self.position or ()):
            if col is not None:
                out[:, col] = canonical[:, axis]
        if self.rotation is not None:
            out[:, list(self.rotation.columns)] = _encode(canonical[:, 3:6], self.rotation.format)
        if self.gripper is not None:
            opening = canonical[:, 6]
            out[:, self.gripper.column] = (
                opening if self.gripper.polarity == "open" else 1 - opening
            )
        return out

    def as_json(self) -> dict[str, Any]:
        """The declaration as JSON (the form ``pose_from_dict`` reads back)."""
        return {
            "position": None if self.position is None else list(self.position),
            "rotation": dataclasses.asdict(self.rotation) if self.rotation else None,
            "gripper": dataclasses.asdict(self.gripper) if self.gripper else None,
            "why_not": self.why_not,
        }


def _encode(euler: np.ndarray, fmt: str) -> np.ndarray:
    """Euler angles [T, 3] -> the same rotations in ``fmt``."""
    if fmt == "euler":
        return euler
    q = rotations.euler_to_quat(euler)
    if fmt == "quat_xyzw":
        return q
    if fmt == "quat_wxyz":
        return np.roll(q, 1, axis=1)
    sin = np.linalg.norm(q[:, :3], axis=1, keepdims=True)
    angle = 2.0 * np.arctan2(sin, q[:, 3:4])
    return np.where(sin < 1e-12, 0.0, q[:, :3] * angle / np.where(sin < 1e-12, 1.0, sin))


def not_checkable(why: str) -> ProprioPose:
    """A declaration that the proprio holds no usable end-effector pose, and why."""
    return ProprioPose(why_not=why)


def unpublished(feature: str = "observation/state") -> ProprioPose:
    """Not checkable: the layout of the proprio's ``feature`` is in no published source."""
    return not_checkable(f"the layout of {feature} is not published")


NO_PROPRIO = not_checkable("no proprio (one zero column, as Octo)")
JOINT_ACTIONS = not_checkable("joint-position actions: no end-effector delta to compare")
POSE_KEYS = {"position", "rotation", "gripper", "why_not"}


def pose_from_dict(data: Any, origin: str) -> ProprioPose:
    """A ``[motion]`` table of a user spec file (or ``as_json``'s form) -> a ProprioPose.

    position: a list of the x[, y[, z]] columns (JSON may hold null for an axis) or a table
    {x = 0, y = 1}; rotation: {format, start}; gripper: {column, polarity}; why_not: text.
    SpecError names the bad key."""
    if not isinstance(data, dict):
        raise SpecError(f"{origin}: [motion] must be a table")
    check_keys(data, POSE_KEYS, f"{origin} [motion]")
    position = data.get("position")
    if isinstance(position, dict):
        check_keys(position, set(AXES), f"{origin} [motion.position]")
        position = [position.get(a) for a in AXES]
    if position is not None:
        if not isinstance(position, list) or not 1 <= len(position) <= 3:
            raise SpecError(f"{origin} [motion]: position must list the x[, y[, z]] columns")
        position = tuple(_int_or_none(v, origin) for v in [*position, None, None][:3])
    rotation, gripper = data.get("rotation"), data.get("gripper")
    for key, allowed in (("rotation", {"format", "start"}), ("gripper", {"column", "polarity"})):
        table = data.get(key)
        if table is not None and not isinstance(table, dict):
            raise SpecError(f"{origin} [motion]: {key} must be a table of {', '.join(allowed)}")
        check_keys(table or {}, allowed, f"{origin} [motion.{key}]")
    try:
        pose = ProprioPose(
            position=position,
            rotation=Rotation(**rotation) if rotation else None,
            gripper=GripperState(**gripper) if gripper else None,
            why_not=str(data.get("why_not", "")),
        )
    except TypeError as exc:
        raise SpecError(f"{origin} [motion]: {exc}") from None
    pose.check(origin)
    return pose


def _int_or_none(value: Any, origin: str) -> int | None:
    if value is None or (isinstance(value, int) and not isinstance(value, bool)):
        return value
    raise SpecError(f"{origin} [motion]: position columns must be integers, not {value!r}")
