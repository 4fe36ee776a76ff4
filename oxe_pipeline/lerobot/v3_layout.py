"""The LeRobotDataset v3.0 layout, as this project writes it: paths, features, info.json, the
episodes and tasks tables, and stats.json.

What a v3.0 directory holds (huggingface/lerobot at v0.4.4, commit
8fff0fde7c79f23a93d845d1a50e985de01f8b8a: src/lerobot/datasets/utils.py for the paths and
``create_empty_dataset_info``, src/lerobot/datasets/lerobot_dataset.py for what
``save_episode`` writes; checked against a dataset made by that release's
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``)::

    meta/info.json                         codebase_version "v3.0", fps, features, totals, splits
    meta/stats.json                        per feature: min, max, mean, std, count, quantiles
    meta/tasks.parquet                     a pandas frame indexed by task text: task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, where its
                                           rows (dataset_from_index/to_index) and video spans
                                           (videos/KEY/from_timestamp, to_timestamp) are
    data/chunk-000/file-000.parquet        one row per frame: the non-video features, timestamp,
                                           frame_index, episode_index, index, task_index
    videos/KEY/chunk-000/file-000.mp4      the frames of several episodes back to back

A file index runs 0..chunks_size-1 within a chunk. Vectors are stored as fixed-size lists, the
way ``datasets.Sequence(length=n)`` writes them.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from oxe_pipeline.core import schema

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
MIXTURE_PATH = "meta/oxe_export.json"  # ours: sources, weights, options (LeRobot ignores it)

STATE_KEY = "observation.state"
ACTION_KEY = "action"
CAMERA_PRESENT_KEY = "observation.camera_present"  # ours: 1.0 where the episode has the camera
INDEX_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)

ACTION_UNITS = {
    "eef_delta": ["m", "m", "m", "rad", "rad", "rad", "1 open, 0 closed"],
    "joint_position": ["rad"] * 7 + ["1 open, 0 closed"],
    "bimanual_joint_position": (["rad"] * 6 + ["1 open, 0 closed"]) * 2,
}


def camera_key(role: str) -> str:
    """The LeRobot feature of a camera role: ``observation.images.primary``."""
    return f"observation.images.{role}"


def file_location(file_number: int) -> dict[str, int]:
    """A file's number across the dataset -> its {chunk_index, file_index}."""
    return {"chunk_index": file_number // CHUNKS_SIZE, "file_index": file_number % CHUNKS_SIZE}


def action_names(encodings: list[str], dim: int) -> tuple[list[str], list[str]]:
    """Names and units of the action's ``dim`` columns: the standard layout's names when every
    exported dataset has the same encoding, else ``a0..``; padding columns are ``pad``."""
    if len(set(encodings)) == 1 and encodings[0] in schema.ACTION_ENCODINGS:
        names = list(schema.ACTION_ENCODINGS[encodings[0]]["layout"])
        units = list(ACTION_UNITS[encodings[0]])
    else:
        names, units = [f"a{i}" for i in range(dim)], ["see meta/oxe_export.json"] * dim
    names += [f"pad{i}" for i in range(len(names), dim)]
    units += ["padding"] * (dim - len(units))
    return names[:dim], units[:dim]


def features(
    cameras: dict[str, tuple[int, int]],
    action_dim: int,
    proprio_dim: int,
    encodings: list[str],
    *,
    video: dict[str, Any] | None,
) -> dict[str, dict[str, Any]]:
    """info.json's ``features``: each camera (``video`` holds the codec facts, None: stored as
    images), observation.state [P], action [A] with names and units, the camera mask, and
    LeRobot's index columns."""
    out: dict[str, dict[str, Any]] = {}
    for role, (h, w) in cameras.items():
        ft: dict[str, Any] = {
            "dtype": "video" if video else "image",
            "shape": [h, w, 3],
            "names": ["height", "width", "channels"],
        }
        if video:
            ft["info"] = {
                "video.height": h,
                "video.width": w,
                "video.codec": video["codec"],
                "video.pix_fmt": video["pix_fmt"],
                "video.is_depth_map": False,
                "video.fps": video["fps"],
                "video.channels": 3,
                "has_audio": False,
            }
        out[camera_key(role)] = ft
    names, units = action_names(encodings, action_dim)
    out[STATE_KEY] = {
        "dtype": "float32",
        "shape": [proprio_dim],
        "names": [f"proprio_{i}" for i in range(proprio_dim)],
        "units": "as the source dataset's proprio (see its standardizer)",
    }
    out[ACTION_KEY] = {"dtype": "float32", "shape": [action_dim], "names": names, "units": units}
    out[CAMERA_PRESENT_KEY] = {"dtype": "float32", "shape": [len(cameras)], "names": list(cameras)}
    for key, dtype in INDEX_FEATURES.items():
        out[key] = {"dtype": dtype, "shape": [1], "names": None}
    return out


def info(
    feats: dict[str, dict[str, Any]],
    *,
    fps: int,
    robot_type: str,
    episodes: int,
    frames: int,
    tasks: int,
    splits: dict[str, str],
    video: bool,
) -> dict[str, Any]:
    """The meta/info.json document (LeRobot's ``create_empty_dataset_info``, filled in)."""
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": splits,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if video else None,
        "features": feats,
    }


def vector_stats(x: np.ndarray) -> dict[str, list]:
    """LeRobot's per-feature statistics of values x [N, d]: min, max, mean, std, count and the
    q01..q99 quantiles (linear interpolation)."""
    x = np.asarray(x, np.float64)
    out = {
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "count": [int(len(x))],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0).tolist()
    return out


def stats_from_project(doc: dict[str, Any], field: str) -> dict[str, list]:
    """One field (``action`` / ``proprio``) of this project's finalized statistics
    (``StatsAccumulator.finalize``) in stats.json's keys."""
    st = doc[field]
    out = {k: list(st[k]) for k in ("min", "max", "mean", "std", "q01", "q99")}
    out["count"] = [int(doc["num_transitions"])]
    return out


def tasks_table(tasks: list[str]):
    """meta/tasks.parquet as LeRobot reads it (``pandas.read_parquet``): task text as the
    index, ``task_index`` the column; written without pandas, its index recorded in the
    schema's pandas metadata."""
    import pyarrow as pa

    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), pa.int64()),
            "__index_level_0__": pa.array(tasks, pa.string()),
        }
    )
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
