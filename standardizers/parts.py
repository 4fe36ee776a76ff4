"""The parts a datasheet is built from: the gripper's source and rule, the action layout (the
end-effector delta, joint positions, two arms) and the camera roles; ``spec.Standardizer``
holds them (and re-exports them: datasheets import them from ``standardizers.spec``)."""

from __future__ import annotations

import dataclasses

from oxe_pipeline.core.schema import CAMERA_ROLES


@dataclasses.dataclass(frozen=True)
class Gripper:
    """Where the raw gripper signal is (an expression of width 1, or None) and its rule name."""

    source: str | None
    rule: str

    def __str__(self) -> str:
        return f"{self.rule}({self.source})" if self.source else self.rule


@dataclasses.dataclass(frozen=True)
class ActionLayout:
    """Action components in output order: (name, expression or Gripper, width)."""

    encoding: str
    parts: tuple[tuple[str, str | Gripper, int], ...]

    @property
    def dim(self) -> int:
        return sum(w for _, _, w in self.parts)

    @property
    def grippers(self) -> list[tuple[int, Gripper]]:
        """(output column, Gripper) for every gripper component."""
        out, col = [], 0
        for _, part, width in self.parts:
            if isinstance(part, Gripper):
                out.append((col, part))
            col += width
        return out


def eef_delta(*, translation: str, rotation: str, gripper: Gripper) -> ActionLayout:
    """7-D end-effector delta: translation [3], rotation as euler deltas [3], absolute gripper [1]."""
    return ActionLayout(
        "eef_delta",
        (("translation", translation, 3), ("rotation", rotation, 3), ("gripper", gripper, 1)),
    )


def joint_position(*, joints: str, gripper: Gripper) -> ActionLayout:
    """8-D joint position target: 7 joints and an absolute gripper."""
    return ActionLayout("joint_position", (("joints", joints, 7), ("gripper", gripper, 1)))


def bimanual_joint_position(
    *, left_joints: str, left_gripper: Gripper, right_joints: str, right_gripper: Gripper
) -> ActionLayout:
    """14-D bimanual joint targets: 6 joints + gripper per arm (ALOHA layout)."""
    return ActionLayout(
        "bimanual_joint_position",
        (
            ("left_joints", left_joints, 6),
            ("left_gripper", left_gripper, 1),
            ("right_joints", right_joints, 6),
            ("right_gripper", right_gripper, 1),
        ),
    )


@dataclasses.dataclass(frozen=True)
class Cameras:
    """Raw step keys (e.g. ``observation/image_0``) per camera role; None = no such camera."""

    primary: str | None = None
    secondary: str | None = None
    wrist: str | None = None

    def items(self) -> list[tuple[str, str | None]]:
        return [(role, getattr(self, role)) for role in CAMERA_ROLES]
