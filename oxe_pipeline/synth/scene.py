"""A tiny, learnable reach-and-grasp world that sample datasets are rendered from.

Each episode: a table seen from above with a coloured block (and optionally distractor blocks);
the instruction names it ("pick up the red block"). The end effector starts above the middle of
the table, moves straight towards the block (translation), turning in step with its approach so
it arrives at the block's yaw (rotation), closes the gripper on arrival and lifts. Blocks lie
pointing at the robot's base, which stands off the table's edge at x = BASE_X, so a block's yaw
is its bearing from the base. The table is lit unevenly (brighter along y, warmer along x), so
a spot on it can be told from its colour, as on a real table's texture. So the expert action
during the approach is a smooth function of where the block lies in the image, constant until
the last steps, and a small policy learns it within a thousand steps on a CPU. Everything is in
canonical units (metres, radians, gripper 1 = open);
``oxe_pipeline.samples`` writes it in each dataset's own raw conventions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

COLOURS = {
    "red": (220, 40, 40),
    "green": (40, 190, 60),
    "blue": (50, 80, 230),
    "yellow": (230, 210, 40),
    "purple": (150, 60, 200),
}
MAX_STEP = 0.05  # metres per step, translation
YAW_STEP = 0.15  # radians per step, the gripper's turn towards the block's yaw
TABLE = 0.5  # the blocks lie in [-TABLE, TABLE]^2
BASE_X = -1.0  # the robot's base, off the table's edge: blocks point at it
START_JITTER = 0.03  # the end effector starts within this of the table's middle (x, y)


@dataclasses.dataclass
class CanonicalEpisode:
    """One episode in canonical units.

    pose: [T, 6] end-effector xyz + roll/pitch/yaw; action: [T, 7] (pose[t+1] - pose[t] in
    dims 0-5 for t < T-1; the last row repeats the previous command) with dim 6 the ABSOLUTE
    gripper command (1 open); gripper_state: [T] measured opening (lags the command by a step);
    joints: [T, 7] a smooth joint-space trajectory (for joint-position datasets);
    blocks: [(name, xy, yaw)], target index, instruction; edit_frames: None, or
    ``f(frames uint8 [T, H, W, C], camera role or None) -> frames`` applied to each camera's
    rendered frames (planted camera defects, ``oxe_pipeline.synth.defects``).
    """

    pose: np.ndarray
    action: np.ndarray
    gripper_state: np.ndarray
    joints: np.ndarray
    blocks: list[tuple[str, np.ndarray, float]]
    target: int
    instruction: str
    edit_frames: Callable[[np.ndarray, str | None], np.ndarray] | None = None

    @property
    def length(self) -> int:
        return len(self.pose)

    def proprio(self) -> np.ndarray:
        """[T, 7] pose + gripper opening: the canonical proprio."""
        return np.concatenate([self.pose, self.gripper_state[:, None]], axis=1)


def make_episode(rng: np.random.Generator, length: int, distractors: int = 0) -> CanonicalEpisode:
    """Sample one episode of ``length`` steps (>= 1) with one target block and ``distractors``
    other blocks (then only the instruction or the goal image says which block to pick)."""
    n = 1 + distractors
    names = rng.choice(list(COLOURS), size=n, replace=False)
    xy = rng.uniform(-TABLE * 0.8, TABLE * 0.8, size=(n, 2))
    for i in range(1, n):
        while min(np.linalg.norm(xy[i] - xy[j]) for j in range(i)) < 0.3:
            xy[i] = rng.uniform(-TABLE * 0.8, TABLE * 0.8, size=2)
    yaws = np.arctan2(xy[:, 1], xy[:, 0] - BASE_X)  # each block points at the base
    blocks = [(str(names[i]), xy[i], float(yaws[i])) for i in range(n)]
    target = int(rng.integers(n))
    goal_xy, goal_yaw = xy[target], yaws[target]

    pose = np.zeros((length, 6))
    grip_cmd = np.ones(length)
    pose[0, :2] = rng.uniform(-START_JITTER, START_JITTER, size=2)
    pose[0, 2] = rng.uniform(0.35, 0.45)
    grasped = False
    for t in range(length - 1):
        p = pose[t].copy()
        if not grasped:
            to_goal = np.array([goal_xy[0] - p[0], goal_xy[1] - p[1], 0.05 - p[2]])
            step = to_goal * 0.5
            n = np.linalg.norm(step)
            if n > MAX_STEP:
                step *= MAX_STEP / n
            step += rng.normal(0, 0.001, size=3)
            if np.linalg.norm(to_goal) < 0.04:
                grasped = True
        else:
            step = np.array([0.0, 0.0, 0.03]) + rng.normal(0, 0.001, size=3)
        grip_cmd[t] = 0.0 if grasped else 1.0
        rot = np.array([0.0, 0.0, _yaw_step(goal_yaw - p[5], step, to_goal, grasped)])
        pose[t + 1, :3] = p[:3] + step
        pose[t + 1, 3:] = p[3:] + rot
    grip_cmd[-1] = grip_cmd[-2] if length > 1 else 1.0
    action = np.zeros((length, 7))
    action[:-1, :6] = pose[1:] - pose[:-1]
    if length > 1:
        action[-1, :6] = action[-2, :6]
    action[:, 6] = grip_cmd
    gripper_state = np.concatenate([[1.0], grip_cmd[:-1]])  # the opening lags the command a step
    joints = np.cumsum(rng.normal(0, 0.02, size=(length, 7)), axis=0) + rng.uniform(-1, 1, size=7)
    instruction = f"pick up the {blocks[target][0]} block"
    return CanonicalEpisode(pose, action, gripper_state, joints, blocks, target, instruction)


def _yaw_step(yaw_left: float, step: np.ndarray, to_goal: np.ndarray, grasped: bool) -> float:
    """The turn of one step: the share of the yaw left that the step covers of the way left, so
    the gripper arrives turned (a constant turn per step while the translation is); none once
    it has grasped. Roll and pitch never move."""
    dist = float(np.linalg.norm(to_goal))
    if grasped or dist < 1e-9:
        return 0.0
    share = min(1.0, float(np.linalg.norm(step)) / dist)
    return float(np.clip(yaw_left * share, -YAW_STEP, YAW_STEP))


def action_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low [6], high [6]): the range of this world's expert motion commands, up to their
    1 mm noise (translation within MAX_STEP per axis, roll and pitch never move, yaw within
    YAW_STEP)."""
    high = np.array([MAX_STEP, MAX_STEP, MAX_STEP, 0.0, 0.0, YAW_STEP])
    return -high, high


def _grid(h: int, w: int):
    ys = (np.arange(h) + 0.5) / h
    xs = (np.arange(w) + 0.5) / w
    return np.meshgrid(xs, ys)


def render(
    episode: CanonicalEpisode, shape: tuple[int, ...], *, view: str, tint: tuple[int, int, int]
) -> np.ndarray:
    """Frames of one camera: uint8 [T, H, W, C] for ``shape`` (H, W, C).

    view "top": the whole table from above; "wrist": a close view centred on the gripper;
    "side": the table from the side (x horizontal, height vertical).
    """
    h, w, c = (list(shape) + [3])[:3]
    gx, gy = _grid(h, w)
    base = np.empty((h, w, 3), np.float32)
    base[:] = np.asarray(tint, np.float32)
    base *= (0.85 + 0.15 * gy)[..., None]  # brighter along y
    base[..., 0] += 50 * (gx - 0.5)  # warmer along x
    base[..., 2] -= 50 * (gx - 0.5)
    frames = np.empty((episode.length, h, w, 3), np.uint8)
    for t in range(episode.length):
        img = base.copy()
        ee = episode.pose[t]
        if view == "wrist":
            centre, span = ee[:2], 0.35
        else:
            centre, span = np.zeros(2), 1.0

        def to_px(xy, centre=centre, span=span):
            return (xy[0] - centre[0]) / span + 0.5, (xy[1] - centre[1]) / span + 0.5

        lifted = episode.target if episode.gripper_state[t] < 0.5 else None
        for i, (name, xy, yaw) in enumerate(episode.blocks):
            pos = ee[:2] if i == lifted else xy
            if view == "side":
                u, v = (pos[0] + 0.5) / 1.0, 0.85 - (ee[2] if i == lifted else 0.0)
            else:
                u, v = to_px(pos)
            size = 0.1 / span
            du, dv = gx - u, gy - v
            cos, sin = np.cos(yaw), np.sin(yaw)
            ru, rv = cos * du + sin * dv, -sin * du + cos * dv
            mask = (np.abs(ru) < size) & (np.abs(rv) < size * 0.6)
            img[mask] = COLOURS[name]
        if view == "side":
            u, v, radius = (ee[0] + 0.5) / 1.0, 0.85 - ee[2], 0.05
        elif view == "wrist":
            u, v, radius = 0.5, 0.5, 0.1
        else:
            u, v = to_px(ee[:2])
            radius = 0.04 + 0.06 * ee[2]
        d = np.hypot(gx - u, gy - v)
        is_open = episode.gripper_state[t] >= 0.5
        # open gripper: a white ring; closed: a black disc
        img[(d < radius) & (d > radius * 0.5) if is_open else (d < radius)] = (
            (250, 250, 250) if is_open else (15, 15, 15)
        )
        # a yaw pointer so rotation is visible
        pu, pv = u + np.cos(ee[5]) * radius * 1.6, v + np.sin(ee[5]) * radius * 1.6
        img[np.hypot(gx - pu, gy - pv) < radius * 0.4] = (
            (20, 20, 20) if is_open else (250, 250, 250)
        )
        frames[t] = np.clip(img, 0, 255).astype(np.uint8)
    if c == 1:
        return frames.mean(axis=-1, keepdims=True).astype(np.uint8)
    if c == 4:
        return np.concatenate([frames, np.full((*frames.shape[:3], 1), 255, np.uint8)], axis=-1)
    return frames
