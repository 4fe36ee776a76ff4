"""Edits of one canonical episode that plant a data-quality defect (``defects`` plans which
episode gets which, at which level). Each edit says what it changes; none reads a detector or
its thresholds: the amounts come from the generated world (``scene``: metres, radians, gray
levels) and the sensors a real robot has.

Edits of the proprio go through ``PlantedEpisode.edit_proprio`` (the proprio is computed from
the pose, which the cameras also show: a stalled sensor must not move the rendered robot)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import image_codec
from oxe_pipeline.synth import scene


@dataclasses.dataclass
class PlantedEpisode(scene.CanonicalEpisode):
    """A canonical episode whose proprio is edited: ``edit_proprio(proprio [T, 7]) -> [T, 7]``
    (None: the pose and gripper opening as they are)."""

    edit_proprio: Callable[[np.ndarray], np.ndarray] | None = None

    def proprio(self) -> np.ndarray:
        """[T, 7] pose + gripper opening, through ``edit_proprio``."""
        out = super().proprio()
        return out if self.edit_proprio is None else self.edit_proprio(out)


def planted(ep: scene.CanonicalEpisode, **changes) -> PlantedEpisode:
    """``ep`` as a PlantedEpisode with ``changes`` (dataclass fields) applied."""
    fields = {f.name: getattr(ep, f.name) for f in dataclasses.fields(scene.CanonicalEpisode)}
    fields["edit_proprio"] = getattr(ep, "edit_proprio", None)
    fields.update(changes)
    return PlantedEpisode(**fields)


def then(first: Callable | None, second: Callable) -> Callable:
    """The composition x -> second(first(x)) of two array edits (``first`` may be None)."""
    return second if first is None else (lambda x: second(first(x)))


def with_proprio_edit(ep, edit: Callable[[np.ndarray], np.ndarray]) -> PlantedEpisode:
    """``ep`` with ``edit`` applied to its proprio after any edit it has."""
    return planted(ep, edit_proprio=then(getattr(ep, "edit_proprio", None), edit))


# --------------------------------------------------------------------------- actions, pose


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


def with_idle(ep, start: int, steps: int, jitter: float = 0.0, rng=None) -> PlantedEpisode:
    """The pose of step ``start`` (>= 1) held for ``steps`` extra steps: actions
    start..start+steps-1 become zero (or, with ``jitter`` metres, the pose trembles by that
    much per axis of translation, as a held arm's encoders do) with the gripper command of step
    start-1. T grows by ``steps``."""
    if not 1 <= start < ep.length - 1:
        raise OxeError(f"idle stretch at step {start} of a {ep.length}-step episode")
    hold = np.repeat(ep.pose[start : start + 1], steps, axis=0)
    if jitter:
        hold[:, :3] += rng.normal(0.0, jitter, size=(steps, 3))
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
    return planted(
        ep,
        pose=pose,
        action=_actions_from_pose(pose, grip),
        gripper_state=_commands_to_state(grip),
        joints=joints,
    )


def truncated(ep, steps: int) -> PlantedEpisode:
    """The first ``steps`` steps of an episode."""
    return planted(
        ep,
        pose=ep.pose[:steps],
        action=ep.action[:steps],
        gripper_state=ep.gripper_state[:steps],
        joints=ep.joints[:steps],
    )


def with_static_gripper(ep, opening: float = 1.0) -> PlantedEpisode:
    """The gripper commanded (and seen) at ``opening`` (1 open, 0 closed) at every step."""
    action = ep.action.copy()
    action[:, 6] = opening
    return planted(ep, action=action, gripper_state=np.full(ep.length, opening))


def with_action(ep, step: int, dim: int, value: float) -> PlantedEpisode:
    """Action ``dim`` of one ``step`` set to ``value`` (pose and images unchanged): an outlier
    far out, or a one-step jump inside the range."""
    action = ep.action.copy()
    action[step, dim] = value
    return planted(ep, action=action)


def with_action_held(ep, start: int, stop: int, dim: int, value: float) -> PlantedEpisode:
    """Action ``dim`` of steps [start, stop) held at ``value`` (a command clipped at its
    limit; pose and images unchanged)."""
    action = ep.action.copy()
    action[start:stop, dim] = value
    return planted(ep, action=action)


def with_action_noise(ep, sigma: float, rng, decimals: int | None = None) -> PlantedEpisode:
    """The translation commands (dims 0-2) with sensor noise of ``sigma`` metres added, and
    every action rounded to ``decimals`` (None: not rounded)."""
    action = ep.action.copy()
    if sigma:
        action[:, :3] += rng.normal(0.0, sigma, size=(ep.length, 3))
    if decimals is not None:
        action = np.round(action, decimals)
    return planted(ep, action=action)


def with_random_actions(ep: scene.CanonicalEpisode, rng: np.random.Generator):
    """Dims 0-5 replaced by noise drawn uniformly over the whole world's action range
    (``scene.action_bounds``, the same for every episode: dims that never move stay still), the
    gripper commands shuffled; pose and images unchanged. Nothing in the episode predicts these
    actions: not the images, nor (as noise over the episode's own range would) its direction."""
    low, high = scene.action_bounds()
    action = ep.action.copy()
    action[:, :6] = low + rng.uniform(0.0, 1.0, size=(ep.length, 6)) * (high - low)
    action[:, 6] = rng.permutation(ep.action[:, 6])
    return planted(ep, action=action)


# ---------------------------------------------------------------------------------- proprio


def held_rows(start: int, stop: int, jitter: float = 0.0, seed: int = 0) -> Callable:
    """A proprio edit: rows [start, stop) all equal to row ``start`` (a sensor that stopped
    publishing: the last reading repeated), plus ``jitter`` of noise when the stale reading is
    re-published through a lossy path."""

    def edit(p: np.ndarray) -> np.ndarray:
        p = p.copy()
        p[start:stop] = p[start]
        if jitter:
            noise = np.random.default_rng(seed).normal(0.0, jitter, size=p[start:stop].shape)
            p[start:stop] += noise
        return p

    return edit


def held_column(dim: int, value: float, start: int = 0, stop: int | None = None, flicker=0.0):
    """A proprio edit: column ``dim`` at ``value`` over rows [start, stop) (all rows by
    default): a sensor stuck, or saturated at its range's end. ``flicker``: the reading
    alternates by that much (one count of its converter)."""

    def edit(p: np.ndarray) -> np.ndarray:
        p = p.copy()
        end = len(p) if stop is None else stop
        p[start:end, dim] = value
        if flicker:
            p[start:end, dim] += flicker * (np.arange(start, end) % 2)
        return p

    return edit


# ----------------------------------------------------------------------------------- frames


def frame_edit(role: str, start: int, stop: int, mode: str, amount: float = 0.0, seed: int = 0):
    """A ``CanonicalEpisode.edit_frames`` hook on frames [start, stop) of camera ``role``:
    mode "blank" (black), "dark" (scaled to ``amount`` of their brightness, with one level of
    sensor noise), "flat" (contrast scaled to ``amount`` about the frame's mean), "frozen" (all
    equal to frame ``start``; ``amount`` > 0 adds that many levels of noise, as a stale frame
    re-encoded), "reencode" (a JPEG round trip at quality ``amount``, then half size and back:
    a copy of the episode that went through another encoder)."""

    def edit(frames: np.ndarray, camera: str | None) -> np.ndarray:
        if camera != role:
            return frames
        frames = frames.copy()
        part = frames[start:stop].astype(np.float64)
        rng = np.random.default_rng(seed)
        if mode == "blank":
            part[:] = 0
        elif mode == "dark":
            part = part * amount + rng.normal(0.0, 1.0, part.shape)
        elif mode == "flat":
            mean = part.mean(axis=(1, 2, 3), keepdims=True)
            part = mean + (part - mean) * amount
        elif mode == "frozen":
            part[:] = part[0]
            part += rng.normal(0.0, amount, part.shape) if amount else 0.0
        elif mode == "reencode":
            part = np.stack([_reencoded(f.astype(np.uint8), int(amount)) for f in part])
        frames[start:stop] = np.clip(np.rint(part), 0, 255).astype(np.uint8)
        return frames

    return edit


def _reencoded(frame: np.ndarray, quality: int) -> np.ndarray:
    """uint8 [H, W, C] through JPEG at ``quality`` and half its size, back to [H, W, C]."""
    h, w = frame.shape[:2]
    rgb = frame[..., :3] if frame.shape[-1] >= 3 else np.repeat(frame, 3, axis=-1)
    img = image_codec.decode(image_codec.encode_jpeg(np.ascontiguousarray(rgb), quality))
    img = image_codec.resize(image_codec.resize(img, (max(h // 2, 1), max(w // 2, 1))), (h, w))
    out = frame.copy()
    out[..., :3] = img if frame.shape[-1] >= 3 else img[..., :1]
    return out


def with_frames(ep, role: str, start: int, stop: int, mode: str, amount: float = 0.0, seed=0):
    """``ep`` with ``frame_edit(role, start, stop, mode, amount, seed)`` on its frames."""
    return planted(ep, edit_frames=frame_edit(role, start, stop, mode, amount, seed))
