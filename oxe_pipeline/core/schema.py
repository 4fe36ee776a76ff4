"""The standard RLDS schema every standardized dataset is written in, defined once.

One episode is ``{"steps": Dataset(step), "episode_metadata": {...}}``. Per step:

========================================  =========================  ===============================
key                                       type                       meaning
========================================  =========================  ===============================
``observation/image_primary``             JPEG uint8 [H, W, 3]       third-person camera (256x256)
``observation/image_wrist``               JPEG uint8 [h, w, 3]       wrist camera (128x128)
``observation/proprio``                   float32 [P]                per-dataset proprio layout
``action``                                float32 [A]                EEF delta: A = 7, see below
``language_instruction``                  string                     "" when the dataset has none
``is_first`` / ``is_last``                bool                       episode boundaries (always set)
``is_terminal``                           bool                       as the source says
``reward`` / ``discount``                 float32                    as the source says (1.0 default)
========================================  =========================  ===============================

``action`` for ``action_encoding == "eef_delta"`` is ``[dx, dy, dz, droll, dpitch, dyaw, gripper]``
with the gripper ABSOLUTE: 1 = open, 0 = closed (the Octo convention, report section "Training
data"). A missing camera is stored as a black frame of the target size and flagged False in
``episode_metadata/has_image_*``, so every image decodes; readers must use the flag.

Optional extra cameras (``image_secondary``) appear only when a standardizer maps one.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def as_text(value: Any, errors: str = "strict") -> str:
    """A string feature value as str: UTF-8 bytes (how TFDS hands them out) or already str."""
    return value.decode("utf-8", errors) if isinstance(value, bytes) else str(value)


# files an oxe-pipeline conversion writes next to the TFDS files of its output
CONVERSION_FILE = "oxe_conversion.json"  # how it was made: source, standardizer, options, counts
BAD_EPISODES_FILE = "bad_episodes.json"  # --on-bad-episode skip: what was skipped and why
FILTERED_EPISODES_FILE = "filtered_episodes.json"  # episodes a standardizer's filter left out
RECORD_INDEX_FILE = "record_index.json"  # every shard's (record offset, length): random access
# on an object store, written last: a dataset prefix without it is not (yet) a dataset
COMMIT_FILE = "oxe_complete.json"

SCHEMA_VERSION = "1.0.0"

GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = 0.0

# Camera roles in the order the model sees them; the default size of each role's frames.
CAMERA_ROLES = ("primary", "secondary", "wrist")
DEFAULT_IMAGE_SIZES: dict[str, tuple[int, int]] = {
    "primary": (256, 256),
    "secondary": (256, 256),
    "wrist": (128, 128),
}
JPEG_QUALITY = 95

# Action encodings a standardizer may declare, with their dimension and which dims get normalized.
ACTION_ENCODINGS: dict[str, dict[str, Any]] = {
    "eef_delta": {
        "dim": 7,
        "layout": ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"],
        "normalize_mask": [True] * 6 + [False],
    },
    "joint_position": {
        "dim": 8,
        "layout": [f"q{i}" for i in range(7)] + ["gripper"],
        "normalize_mask": [True] * 7 + [False],
    },
    "bimanual_joint_position": {
        "dim": 14,
        "layout": [f"left_q{i}" for i in range(6)]
        + ["left_gripper"]
        + [f"right_q{i}" for i in range(6)]
        + ["right_gripper"],
        "normalize_mask": [True] * 6 + [False] + [True] * 6 + [False],
    },
}

# The cameras the training stream delivers, in batch order (a secondary camera is converted
# when asked for, never streamed).
STREAMED_CAMERA_ROLES = ("primary", "wrist")

# Keys as flat ``/``-joined paths, the way io.rlds hands an episode out (``{"steps": {...},
# "episode_metadata": {...}}``); conversion writes them, statistics, stream and evaluation read them.
ACTION_KEY = "action"
PROPRIO_KEY = "observation/proprio"
LANGUAGE_KEY = "language_instruction"
HAS_LANGUAGE_PATH = "episode_metadata/has_language"


def image_key(role: str) -> str:
    """Key of a camera role inside ``observation``, e.g. ``image_key("wrist") -> "image_wrist"``."""
    if role not in CAMERA_ROLES:
        raise ValueError(f"unknown camera role {role!r}; known: {', '.join(CAMERA_ROLES)}")
    return f"image_{role}"


def observation_image_key(role: str) -> str:
    """Step key (and batch key) of a camera's frames: ``"observation/image_primary"``."""
    return f"observation/{image_key(role)}"


def image_flag_key(role: str) -> str:
    """Episode-metadata key of a camera's presence flag: ``"has_image_wrist"``."""
    return f"has_{image_key(role)}"


def image_flag_path(role: str) -> str:
    """The same flag as a flat path of a read episode: ``"episode_metadata/has_image_wrist"``."""
    return f"episode_metadata/{image_flag_key(role)}"


# Batch keys of the training stream (Octo's layout) that are not step keys.
def task_image_key(role: str) -> str:
    """The goal image of a camera in a batch: ``"task/image_primary"``."""
    return f"task/{image_key(role)}"


def observation_mask_key(role: str) -> str:
    """Per-timestep presence mask of a camera in a batch."""
    return f"observation/pad_mask_dict/{image_key(role)}"


def task_mask_key(role: str) -> str:
    """Presence mask of a camera's goal image in a batch."""
    return f"task/pad_mask_dict/{image_key(role)}"


@dataclasses.dataclass(frozen=True)
class StandardLayout:
    """The shape parameters of one standardized dataset.

    image_sizes: role -> (height, width) for every camera stored (primary and wrist always).
    proprio_dim: P, the length of ``observation/proprio``.
    action_encoding: a key of ACTION_ENCODINGS; fixes A.
    """

    image_sizes: dict[str, tuple[int, int]]
    proprio_dim: int
    action_encoding: str = "eef_delta"

    @property
    def action_dim(self) -> int:
        return ACTION_ENCODINGS[self.action_encoding]["dim"]

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(r for r in CAMERA_ROLES if r in self.image_sizes)


def standard_features(layout: StandardLayout):
    """Build the TFDS FeaturesDict of the standard schema for one layout.

    In: a StandardLayout. Out: ``tfds.features.FeaturesDict`` with ``steps`` (a Dataset of step
    dicts) and ``episode_metadata``.
    """
    import numpy as np
    import tensorflow_datasets as tfds

    f = tfds.features
    observation = {
        image_key(role): f.Image(shape=(*layout.image_sizes[role], 3), encoding_format="jpeg")
        for role in layout.cameras
    }
    observation["proprio"] = f.Tensor(shape=(layout.proprio_dim,), dtype=np.float32)
    step = {
        "observation": f.FeaturesDict(observation),
        "action": f.Tensor(shape=(layout.action_dim,), dtype=np.float32),
        "language_instruction": f.Text(),
        "is_first": f.Scalar(dtype=np.bool_),
        "is_last": f.Scalar(dtype=np.bool_),
        "is_terminal": f.Scalar(dtype=np.bool_),
        "reward": f.Scalar(dtype=np.float32),
        "discount": f.Scalar(dtype=np.float32),
    }
    metadata = {image_flag_key(role): f.Scalar(dtype=np.bool_) for role in layout.cameras}
    metadata.update(
        {
            "has_language": f.Scalar(dtype=np.bool_),
            "source_dataset": f.Text(),
            "source_split": f.Text(),
            "source_episode": f.Text(),
            "source_index": f.Scalar(dtype=np.int64),
            "standardizer": f.Text(),
            "standardizer_version": f.Text(),
            "action_encoding": f.Text(),
        }
    )
    return f.FeaturesDict(
        {"steps": f.Dataset(f.FeaturesDict(step)), "episode_metadata": f.FeaturesDict(metadata)}
    )
