"""Planted data-quality defects: generated datasets whose flaws are known, for `oxe qa`'s tests
and the demo's bad dataset.

Defects are planted on the canonical episode (``scene.CanonicalEpisode``) before the generator
writes it in a dataset's raw schema, so they survive conversion wherever the standardizer keeps
the raw actions (fractal20220817_data, taco_play, kuka; not bridge_dataset, whose actions are
relabelled from the state). Each kind, and the `oxe qa` flags it should raise:

=================  =========================================================  ==================
kind               what is planted                                            expected flags
=================  =========================================================  ==================
duplicate          the same canonical content as an earlier clean episode     duplicate
idle               the pose held for 4-6 steps mid-episode (zero deltas,      idle
                   gripper unchanged)
blank_frames       a camera's frames black for 4-8 steps                      blank_frames
frozen_frames      the primary camera repeats one frame for 4-6 moving        frozen_frames
                   steps; a wrist camera repeats its first frame throughout
placeholder_...    the instruction "", "n/a", "None", "  ", "TODO", ...       placeholder_...
short              the episode cut to 1 or 2 steps                            short
outlier_action     one step's dx, dy or dz set to +-1.0 (20x the largest      outlier_action
                   step)
static_gripper     the gripper stays open the whole episode                   static_gripper
random_actions     the motion replaced by uniform noise over the world's      (none: QA cannot
                   action range, the gripper commands shuffled (images kept)  see it; Re-Mix can)
=================  =========================================================  ==================

``generate_with_defects(name, out_dir, plan)`` writes the dataset and ``planted_defects.json``
(the ground truth) next to its shards; ``plan_defects`` picks which episodes get what.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Sequence

import numpy as np

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.synth import samples, scene

TRUTH_FILE = "planted_defects.json"
EXPECTED_FLAGS: dict[str, frozenset[str]] = {
    "duplicate": frozenset({"duplicate"}),
    "idle": frozenset({"idle"}),
    "blank_frames": frozenset({"blank_frames"}),
    "frozen_frames": frozenset({"frozen_frames"}),
    "placeholder_instruction": frozenset({"placeholder_instruction"}),
    "short": frozenset({"short"}),
    "outlier_action": frozenset({"outlier_action"}),
    "static_gripper": frozenset({"static_gripper"}),
    "random_actions": frozenset(),
}
KINDS = tuple(EXPECTED_FLAGS)
PLACEHOLDER_TEXTS = ("", "n/a", "None", "  ", "TODO", "placeholder", "null", "Task.")


@dataclasses.dataclass(frozen=True)
class Defect:
    """One planted defect: its kind (a key of EXPECTED_FLAGS) and, for a duplicate, the
    (split, index) of the clean episode it copies."""

    kind: str
    source: tuple[str, int] | None = None


# ------------------------------------------------------------------ defects of one episode


def _with(ep: scene.CanonicalEpisode, **changes) -> scene.CanonicalEpisode:
    return dataclasses.replace(ep, **changes)


def _commands_to_state(grip: np.ndarray) -> np.ndarray:
    """The measured gripper opening [T] from the commands [T]: it lags them by a step."""
    return np.concatenate([[1.0], grip[:-1]]) if len(grip) else grip


def _actions_from_pose(pose: np.ndarray, grip: np.ndarray) -> np.ndarray:
    """Action [T, 7] of a pose [T, 6] and absolute gripper commands [T], as the scene makes it."""
    action = np.zeros((len(pose), 7))
    action[:-1, :6] = pose[1:] - pose[:-1]
    if len(pose) > 1:
        action[-1, :6] = action[-2, :6]
    action[:, 6] = grip
    return action


def with_idle(ep: scene.CanonicalEpisode, start: int, steps: int) -> scene.CanonicalEpisode:
    """The pose of step ``start`` (>= 1) held for ``steps`` extra steps: actions
    start..start+steps-1 become zero with the gripper command of step start-1. T grows by
    ``steps``; the frames of the held steps are identical (a still robot in a still scene)."""
    if not 1 <= start < ep.length - 1:
        raise OxeError(f"idle stretch at step {start} of a {ep.length}-step episode")
    hold = np.repeat(ep.pose[start : start + 1], steps, axis=0)
    pose = np.concatenate([ep.pose[: start + 1], hold, ep.pose[start + 1 :]])
    grip = ep.action[:, 6]
    grip = np.concatenate([grip[:start], np.full(steps, grip[start - 1]), grip[start:]])
    joints = np.concatenate(
        [
            ep.joints[: start + 1],
            np.repeat(ep.joints[start : start + 1], steps, 0),
            ep.joints[start + 1 :],
        ]
    )
    return _with(
        ep,
        pose=pose,
        action=_actions_from_pose(pose, grip),
        gripper_state=_commands_to_state(grip),
        joints=joints,
    )


def truncated(ep: scene.CanonicalEpisode, steps: int) -> scene.CanonicalEpisode:
    """The first ``steps`` steps of an episode."""
    return _with(
        ep,
        pose=ep.pose[:steps],
        action=ep.action[:steps],
        gripper_state=ep.gripper_state[:steps],
        joints=ep.joints[:steps],
    )


def with_static_gripper(ep: scene.CanonicalEpisode) -> scene.CanonicalEpisode:
    """The gripper commanded (and seen) open at every step."""
    action = ep.action.copy()
    action[:, 6] = 1.0
    return _with(ep, action=action, gripper_state=np.ones(ep.length))


def with_outlier(
    ep: scene.CanonicalEpisode, step: int, dim: int, value: float
) -> scene.CanonicalEpisode:
    """Action ``dim`` of one ``step`` set to ``value`` (pose and images unchanged)."""
    action = ep.action.copy()
    action[step, dim] = value
    return _with(ep, action=action)


def with_random_actions(ep: scene.CanonicalEpisode, rng: np.random.Generator):
    """Dims 0-5 replaced by noise drawn uniformly over the whole world's action range
    (``scene.action_bounds``, the same for every episode: dims that never move stay still), the
    gripper commands shuffled; pose and images unchanged. Nothing in the episode predicts these
    actions: not the images, nor (as noise over the episode's own range would) its direction."""
    low, high = scene.action_bounds()
    action = ep.action.copy()
    action[:, :6] = low + rng.uniform(0.0, 1.0, size=(ep.length, 6)) * (high - low)
    action[:, 6] = rng.permutation(ep.action[:, 6])
    return _with(ep, action=action)


def _frame_edit(role: str, start: int, stop: int, mode: str):
    """A ``CanonicalEpisode.edit_frames`` hook: frames [start, stop) of camera ``role`` black
    (mode "blank") or all equal to frame ``start`` (mode "frozen")."""

    def edit(frames: np.ndarray, camera: str | None) -> np.ndarray:
        if camera != role:
            return frames
        frames = frames.copy()
        frames[start:stop] = 0 if mode == "blank" else frames[start]
        return frames

    return edit


def with_blank_frames(ep, role: str, start: int, stop: int) -> scene.CanonicalEpisode:
    """Frames [start, stop) of camera ``role`` ("primary", "wrist") black."""
    return _with(ep, edit_frames=_frame_edit(role, start, stop, "blank"))


def with_frozen_frames(ep, role: str, start: int, stop: int) -> scene.CanonicalEpisode:
    """Frames [start, stop) of camera ``role`` all showing frame ``start``."""
    return _with(ep, edit_frames=_frame_edit(role, start, stop, "frozen"))


# ---------------------------------------------------------------------------------- a plan


def plan_defects(
    episodes: dict[str, int],
    counts: dict[str, int],
    *,
    seed: int = 0,
    keep_clean: int = 2,
) -> dict[tuple[str, int], Defect]:
    """Which episodes get which defect. In: split -> episode count (as ``generate_dataset``
    takes it, the first split first), kind -> how many episodes. The first ``keep_clean``
    episodes of the first split stay clean: they are what duplicates copy (in turn). Out:
    (split, index) -> Defect, deterministic by seed. OxeError when there are too few episodes."""
    unknown = sorted(set(counts) - set(KINDS))
    if unknown:
        raise OxeError(f"unknown defect kind(s) {', '.join(unknown)}; known: {', '.join(KINDS)}")
    first = next(iter(episodes))
    slots = [(s, i) for s, n in episodes.items() for i in range(n) if s != first or i >= keep_clean]
    wanted = sum(counts.values())
    if wanted > len(slots) or (counts.get("duplicate") and keep_clean < 1):
        raise OxeError(f"{wanted} defects need more than {len(slots)} plantable episodes")
    order = np.random.default_rng([seed, 16]).permutation(len(slots))
    plan, k, copies = {}, 0, 0
    for kind in KINDS:
        for _ in range(counts.get(kind, 0)):
            slot = slots[int(order[k])]
            k += 1
            source = (first, copies % keep_clean) if kind == "duplicate" else None
            copies += kind == "duplicate"
            plan[slot] = Defect(kind, source)
    return plan


class DefectPlanter:
    """The ``plant`` hook of ``samples.generate_dataset`` for a plan: called with each
    canonical episode in generation order, returns it with its planted defect. ``roles``: the
    cameras camera defects take turns on. ``truth``: (split, index) -> expected QA flags of
    every planted episode."""

    def __init__(
        self,
        plan: dict[tuple[str, int], Defect],
        *,
        seed: int = 0,
        roles: Sequence[str] = ("primary",),
    ):
        self.plan = dict(plan)
        self.seed = seed
        self.roles = tuple(roles)
        self._clean: dict[tuple[str, int], scene.CanonicalEpisode] = {}
        self._turn = {"blank_frames": 0, "frozen_frames": 0}

    @property
    def truth(self) -> dict[tuple[str, int], set[str]]:
        """(split, index) -> the flags `oxe qa` should give each planted episode."""
        return {slot: set(EXPECTED_FLAGS[d.kind]) for slot, d in self.plan.items()}

    def _role(self, kind: str) -> str:
        role = self.roles[self._turn[kind] % len(self.roles)]
        self._turn[kind] += 1
        return role

    def __call__(self, ep: scene.CanonicalEpisode, split: str, index: int):
        defect = self.plan.get((split, index))
        if defect is None:
            self._clean[(split, index)] = ep
            return ep
        rng = np.random.default_rng([self.seed, zlib.crc32(split.encode()), index, 17])
        t = ep.length
        kind = defect.kind
        if kind == "duplicate":
            if defect.source not in self._clean:
                raise OxeError(f"duplicate {split}/{index}: source {defect.source} not seen yet")
            return self._clean[defect.source]
        if kind == "idle":
            return with_idle(ep, int(rng.integers(2, t - 3)), int(rng.integers(4, 7)))
        if kind == "blank_frames":
            start = int(rng.integers(0, t - 8))
            return with_blank_frames(ep, self._role(kind), start, start + int(rng.integers(4, 9)))
        if kind == "frozen_frames":
            role = self._role(kind)
            if role == "wrist":
                return with_frozen_frames(ep, role, 0, t)
            start = int(rng.integers(1, t - 7))
            return with_frozen_frames(ep, role, start, start + int(rng.integers(4, 7)))
        if kind == "placeholder_instruction":
            return _with(ep, instruction=PLACEHOLDER_TEXTS[index % len(PLACEHOLDER_TEXTS)])
        if kind == "short":
            return truncated(ep, 1 + index % 2)
        if kind == "outlier_action":
            value = float(rng.choice([-1.0, 1.0]))
            return with_outlier(ep, int(rng.integers(0, t)), int(rng.integers(0, 3)), value)
        if kind == "static_gripper":
            return with_static_gripper(ep)
        return with_random_actions(ep, rng)


def write_truth(path: str, plan: dict[tuple[str, int], Defect]) -> str:
    """Write the ground truth of a plan to ``path/planted_defects.json``: a list of {split,
    index, defect, source, flags} sorted by (split, index). Returns the file's path."""
    rows = [
        {
            "split": s,
            "index": i,
            "defect": d.kind,
            "source": list(d.source) if d.source else None,
            "flags": sorted(EXPECTED_FLAGS[d.kind]),
        }
        for (s, i), d in sorted(plan.items())
    ]
    target = files.join(path, TRUTH_FILE)
    files.write_json_atomically(target, rows)
    return target


def read_truth(path: str) -> dict[tuple[str, int], set[str]]:
    """The ground truth ``write_truth`` left in dataset dir ``path``: (split, index) -> flags."""
    rows = files.read_json(files.join(path, TRUTH_FILE))
    return {(r["split"], int(r["index"])): set(r["flags"]) for r in rows}


def generate_with_defects(
    name: str,
    out_dir: str,
    plan: dict[tuple[str, int], Defect],
    *,
    roles: Sequence[str] = ("primary",),
    seed: int = 0,
    **generate_kwargs,
) -> tuple[str, dict[tuple[str, int], set[str]]]:
    """``samples.generate_dataset(name, out_dir, ...)`` with the plan's defects planted, and its
    ground truth written beside the shards. Out: (dataset path, (split, index) -> flags)."""
    planter = DefectPlanter(plan, seed=seed, roles=roles)
    path = samples.generate_dataset(name, out_dir, seed=seed, plant=planter, **generate_kwargs)
    write_truth(path, plan)
    return path, planter.truth
