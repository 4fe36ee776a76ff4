"""The frame stage, after the shuffle (worker threads): decode, augment and write samples into
preallocated numpy batches in Octo's layout."""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.stream import frames
from oxe_pipeline.stream.manifest import StreamSettings


def allocate_batch(
    settings: StreamSettings, batch: int, action_dim: int, proprio_dim: int, horizon: int
) -> dict[str, np.ndarray]:
    w = settings.window
    dtype = np.float32 if settings.image_format == "float" else np.uint8
    out: dict[str, Any] = {}
    for role in schema.STREAMED_CAMERA_ROLES:
        if role not in settings.image_sizes:
            continue
        h, wd = settings.image_sizes[role]
        out[schema.observation_image_key(role)] = np.zeros((batch, w, h, wd, 3), dtype)
        out[schema.task_image_key(role)] = np.zeros((batch, h, wd, 3), dtype)
        out[schema.observation_mask_key(role)] = np.zeros((batch, w), bool)
        out[schema.task_mask_key(role)] = np.zeros(batch, bool)
    out[schema.PROPRIO_KEY] = np.zeros((batch, w, proprio_dim), np.float32)
    out["observation/pad_mask_dict/proprio"] = np.zeros((batch, w), bool)
    out["observation/timestep_pad_mask"] = np.zeros((batch, w), bool)
    out["task/language_instruction"] = np.empty(batch, object)
    out["task/pad_mask_dict/language_instruction"] = np.zeros(batch, bool)
    out["action"] = np.zeros((batch, w, horizon, action_dim), np.float32)
    out["action_pad_mask"] = np.zeros((batch, w, horizon, action_dim), bool)
    out["dataset_name"] = np.empty(batch, object)
    return out


def _store(dst: np.ndarray, img: np.ndarray, size, aug, as_float: bool) -> None:
    if as_float:
        done = frames.process_image(img, size, aug)
        np.multiply(done, np.float32(2.0 / 255.0), out=dst, casting="unsafe")
        dst -= 1.0
    else:
        frames.process_image(img, size, aug, out=dst)


def materialize(
    frame: dict[str, Any],
    draws: np.ndarray,
    b: int,
    out: dict[str, np.ndarray],
    settings: StreamSettings,
    names: list[str],
) -> None:
    """Decode, augment and write one sample into row ``b`` of a batch (runs in worker threads).

    draws: ``SAMPLE_DRAWS`` uniforms from the producer, which fix the sample's augmentation."""
    as_float = settings.image_format == "float"
    cache: dict[int, np.ndarray] = {}

    def decoded(data: bytes) -> np.ndarray:
        key = id(data)
        if key not in cache:
            cache[key] = frames.decode(data)
        return cache[key]

    k = frames.AUGMENT_DRAWS
    for c, role in enumerate(schema.STREAMED_CAMERA_ROLES):
        if role not in settings.image_sizes:
            continue
        size = settings.image_sizes[role]
        crop = role == "primary"
        window, goal = frame["obs"][role], frame["goal"][role]
        # every camera owns fixed slices of the draws, so skipping an absent one changes nothing
        obs_aug = (
            frames.augment_params(draws[2 * c * k : (2 * c + 1) * k], crop=crop)
            if settings.augment and window is not None
            else None
        )
        goal_aug = (
            frames.augment_params(draws[(2 * c + 1) * k : (2 * c + 2) * k], crop=crop)
            if settings.augment and goal is not None
            else None
        )
        if window is not None:
            for j, data in enumerate(window):
                if data is not None:
                    _store(
                        out[schema.observation_image_key(role)][b, j],
                        decoded(data),
                        size,
                        obs_aug,
                        as_float,
                    )
                    out[schema.observation_mask_key(role)][b, j] = True
        if goal is not None:
            _store(out[schema.task_image_key(role)][b], decoded(goal), size, goal_aug, as_float)
            out[schema.task_mask_key(role)][b] = True
    out[schema.PROPRIO_KEY][b] = frame["proprio"]
    out["observation/pad_mask_dict/proprio"][b] = frame["timestep_pad_mask"]
    out["observation/timestep_pad_mask"][b] = frame["timestep_pad_mask"]
    out["task/language_instruction"][b] = frame["language"]
    out["task/pad_mask_dict/language_instruction"][b] = frame["use_lang"]
    out["action"][b] = frame["action"]
    out["action_pad_mask"][b] = frame["action_pad_mask"]
    out["dataset_name"][b] = names[frame["dataset"]]
