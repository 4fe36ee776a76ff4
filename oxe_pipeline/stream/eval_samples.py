"""Offline-evaluation samples: every step of standardized episodes as model-ready observations
and tasks (decoded, resized, no augmentation), with the recorded action, built with the stream's
frame and trajectory ops so they match what training saw.

One sample: ``{"obs": {"timestep_pad_mask": bool [W], "image_<role>": uint8 [W, h, w, 3]},
"task": {"language_instruction": str, "image_<role>": uint8 [h, w, 3] (goal, only without an
instruction)}, "action": float32 [A], "episode": source episode id, "t": step index}``; cameras
an episode does not have (flagged False) are left out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.io import rlds
from oxe_pipeline.stream import frames, trajectory


def episodes_as_samples(path: str, spec, *, max_steps: int | None = None) -> list[dict[str, Any]]:
    """Every step of every episode of a standardized dataset's train split -> model-ready
    samples (see the module docstring) for ``spec`` (a ModelSpec: cameras with their (h, w),
    ``window``); ``max_steps`` evenly spaced steps per episode instead of all."""
    sizes = dict(spec.cameras)
    out = []
    for ep in rlds.iter_episodes(path):
        steps, meta = ep["steps"], ep["episode_metadata"]
        n = len(steps[schema.ACTION_KEY])
        images = _episode_images(steps, meta, sizes)
        text = schema.as_text(steps[schema.LANGUAGE_KEY][0])
        history, history_pad = trajectory.history_indices(n, spec.window)
        for t in (
            range(n) if max_steps is None else np.linspace(0, n - 1, min(n, max_steps)).astype(int)
        ):
            obs, task = _window(images, text, history[t], history_pad[t])
            out.append(
                {
                    "obs": obs,
                    "task": task,
                    "action": steps[schema.ACTION_KEY][t],
                    "episode": meta["episode_metadata/source_episode"],
                    "t": t,
                }
            )
    return out


def _episode_images(
    steps: dict[str, Any], meta: dict[str, Any], sizes: dict[str, tuple[int, int]]
) -> dict[str, list[np.ndarray] | None]:
    """role -> the episode's frames decoded and resized to ``sizes[role]`` (uint8 [h, w, 3]
    each), None for a camera the episode does not have."""
    images = {}
    for role, size in sizes.items():
        has = bool(meta.get(schema.image_flag_path(role), False))
        raw = steps.get(schema.observation_image_key(role))
        images[role] = (
            [frames.process_image(frames.decode(b), size, None) for b in raw]
            if has and raw is not None
            else None
        )
    return images


def _window(
    images: dict[str, list[np.ndarray] | None], text: str, window: np.ndarray, pad: np.ndarray
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The (observation, task) of one step: frames at the ``window`` indices [W] with ``pad``."""
    # one task at a time, as in training (task augmentation keeps one of the two):
    # the instruction when there is one, else the episode's last frame as the goal
    obs, task = {"timestep_pad_mask": pad}, {schema.LANGUAGE_KEY: text}
    for role, frames_of_role in images.items():
        if frames_of_role is not None:
            obs[schema.image_key(role)] = np.stack([frames_of_role[i] for i in window])
            if not text:
                task[schema.image_key(role)] = frames_of_role[-1]
    return obs, task
