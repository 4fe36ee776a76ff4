"""The stream's batch in the exact layout of Octo's own loader (``layout="octo"``), so Octo's
trainer takes it as it takes a batch of ``make_interleaved_dataset``.

Read from octo-models/octo at commit 241fb3514b7c40957a86d869fecb7c7fc353f540 (2024-07-30):
``octo/data/dataset.py`` (``make_dataset_from_rlds.restructure``: ``observation/timestep`` is
``tf.range(traj_len)``, int32; ``dataset_name`` and ``task/language_instruction`` are
``tf.string``, so bytes in numpy), ``octo/data/traj_transforms.py`` (``add_pad_mask_dict``: a
``pad_mask_dict`` per observation and task key, string keys "not empty", other keys all True;
``chunk_act_obs``: the history window repeats the first observation where it reaches before the
episode, ``timestep_pad_mask`` marks those steps, actions past the end repeat the last one,
``task_completed`` [W, H] and ``action_pad_mask`` = dimension mask and not ``task_completed``),
``octo/data/utils/goal_relabeling.py`` (``uniform``: the task dict is the observation at the goal
step, its ``timestep`` and ``pad_mask_dict`` included), ``octo/data/utils/task_augmentation.py``
(``delete_task_conditioning``: dropped keys become padding and their mask False; without the
goal image ``task/timestep`` is the last step) and ``octo/data/obs_transforms.py`` (padding
images decode to zeros at the resize size). The configuration is Octo's pretraining one
(``scripts/configs/config.py``, ``octo_pretrain_config.py``: ``load_proprio=False``, no depth,
uniform goals, ``delete_task_conditioning``), so the batch has no proprio; the flat "stream"
layout keeps it.

One batch of B samples, window W, chunk H, action dimension A, per streamed camera ``c``::

    observation: image_c uint8 [B, W, h, w, 3]; timestep int32 [B, W];
                 pad_mask_dict: {image_c bool [B, W], timestep bool [B, W]};
                 timestep_pad_mask bool [B, W]; task_completed bool [B, W, H]
    task:        language_instruction object [B] (bytes); image_c uint8 [B, h, w, 3];
                 timestep int32 [B];
                 pad_mask_dict: {language_instruction, image_c, timestep: bool [B]}
    action float32 [B, W, H, A]; action_pad_mask bool [B, W, H, A]; dataset_name object [B]

``task_completed`` is Octo's formula as written, goal - (t - (W + 1) + w + h) <= 0, which
leaves the action one step past the goal unmasked (the action there repeats the last one, as in
Octo). The random draws (goals, task choice, augmentation) are the stream's own, not
TensorFlow's: the batch is Octo's in keys, dtypes, shapes and the meaning of every index and
mask, not in its random values.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream.manifest import StreamSettings


def _episode_length(frame: dict[str, Any]) -> int:
    """The number of steps of a frame's episode (after QA trimming).

    A frame's action chunk is row t of its episode's chunk array [T, W, H, A] (a view), so T is
    the length of the array it views."""
    if "length" in frame:
        return int(frame["length"])
    base = frame["action"].base
    if base is None or base.ndim != 4 or base.shape[1:] != frame["action"].shape:
        raise OxeError(
            f"octo layout: the frame {frame['ref']} does not say its episode's length "
            "(its action chunk is not a view of the episode's chunks)"
        )
    return int(base.shape[0])


def row_info(rows: list) -> np.ndarray:
    """The drawn rows [(frame, draws)] -> int32 [B, 2]: per row its step t and its goal step
    (the goal image's step, or the episode's last when the goal image is dropped, as Octo's
    ``delete_task_conditioning`` sets it). Taken where the frames are whole, before decoding."""
    out = np.empty((len(rows), 2), np.int32)
    for i, (frame, _) in enumerate(rows):
        goal = frame["goal_index"] if frame["use_goal"] else _episode_length(frame) - 1
        out[i] = (frame["t"], goal)
    return out


def _fill_history(images: np.ndarray, mask: np.ndarray, has: np.ndarray) -> None:
    """Steps of the window before the episode start get the first step's image (in place), as
    Octo's history gather repeats the first observation."""
    first = np.argmax(mask, axis=1)  # the first step of each window that has the image
    for b in np.flatnonzero(has & (first > 0)):
        images[b, : first[b]] = images[b, first[b]]


def _as_bytes(texts: np.ndarray) -> np.ndarray:
    out = np.empty(len(texts), object)
    out[:] = [str(x).encode() for x in texts]
    return out


def _task_completed(info: np.ndarray, window: int, horizon: int) -> np.ndarray:
    """Octo's ``chunk_act_obs``: bool [B, W, H], goal - (t - (W + 1) + w + h) <= 0."""
    t, goal = info[:, 0, None, None], info[:, 1, None, None]
    w = np.arange(window)[None, :, None]
    h = np.arange(horizon)[None, None, :]
    return goal - (t - (window + 1) + w + h) <= 0


def _octo_actions(batch: dict[str, np.ndarray], completed: np.ndarray) -> tuple[np.ndarray, ...]:
    """Actions past the episode end repeat the last one (in place); the mask is the dimension
    mask and not ``task_completed`` -> (action [B, W, H, A], action_pad_mask [B, W, H, A])."""
    action, mask = batch["action"], batch["action_pad_mask"]
    valid = mask.any(axis=-1)  # [B, W, H]: the chunk's step lies in the episode
    for h in range(1, action.shape[2]):  # valid steps are a prefix of each chunk
        past = ~valid[:, :, h]
        action[:, :, h][past] = action[:, :, h - 1][past]
    dims = mask[:, -1, 0, :]  # the current step's own action is always in the episode
    return action, dims[:, None, None, :] & ~completed[..., None]


def to_octo(
    batch: dict[str, np.ndarray], info: np.ndarray, settings: StreamSettings
) -> dict[str, Any]:
    """A decoded batch in the stream's flat layout (``batches.allocate_batch``) and its
    ``row_info`` [B, 2] -> the same batch in Octo's nested layout (module docstring); image
    arrays are reused (their history padding filled in place), not copied."""
    window, horizon = settings.window, settings.action_horizon
    n = len(info)
    t = info[:, 0]
    obs: dict[str, Any] = {"pad_mask_dict": {}}
    task: dict[str, Any] = {"pad_mask_dict": {}}
    task["language_instruction"] = _as_bytes(batch["task/language_instruction"])
    task["pad_mask_dict"]["language_instruction"] = batch["task/pad_mask_dict/language_instruction"]
    for role in schema.STREAMED_CAMERA_ROLES:
        if role not in settings.image_sizes:
            continue
        images, mask = (
            batch[schema.observation_image_key(role)],
            batch[schema.observation_mask_key(role)],
        )
        has = mask.any(axis=1)
        _fill_history(images, mask, has)
        obs[f"image_{role}"] = images
        obs["pad_mask_dict"][f"image_{role}"] = np.repeat(has[:, None], window, axis=1)
        task[f"image_{role}"] = batch[schema.task_image_key(role)]
        task["pad_mask_dict"][f"image_{role}"] = batch[schema.task_mask_key(role)]
    obs["timestep"] = np.maximum(t[:, None] - (window - 1) + np.arange(window), 0).astype(np.int32)
    obs["pad_mask_dict"]["timestep"] = np.ones((n, window), bool)
    obs["timestep_pad_mask"] = batch["observation/timestep_pad_mask"]
    obs["task_completed"] = _task_completed(info, window, horizon)
    task["timestep"] = info[:, 1].astype(np.int32)
    task["pad_mask_dict"]["timestep"] = np.ones(n, bool)
    action, action_mask = _octo_actions(batch, obs["task_completed"])
    return {
        "observation": obs,
        "task": task,
        "action": action,
        "action_pad_mask": action_mask,
        "dataset_name": _as_bytes(batch["dataset_name"]),
    }
