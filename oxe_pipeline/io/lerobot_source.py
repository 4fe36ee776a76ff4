"""A LeRobot dataset (v3.0 or v2.1) as a conversion source: laid out once as a raw TFDS/RLDS
dataset that ``oxe convert`` then reads like any other source.

The layout keeps LeRobot's feature names as step features (``steps/observation.images.top``,
``steps/action``, ``steps/observation.state``), adds ``steps/task`` (the frame's task text, from
meta/tasks), the RLDS flags ``is_first`` / ``is_last`` / ``is_terminal`` and
``episode_metadata/episode_index``; LeRobot's index columns (timestamp, frame_index, index,
task_index) are left out. A spec file names those features, e.g.
``primary = "observation.images.top"``, ``language = "task"``. Video frames are decoded once
(PyAV, ``video_codec.decode``) and stored as PNG, so the only lossy step after LeRobot's codec is
the standard schema's JPEG; image features pass through as stored.

Where each episode's files are is ``lerobot_files``' part. Every file is read through
``core.files``, so the dataset may be on a bucket; the layout is
written under the output's data dir, in ``.lerobot_sources/``, with ``lerobot_source.json``
(the dataset's fps and origin) beside it. Its ``dataset_info.json`` is written last: a layout
that has it is complete and is reused while info.json and the episode tables are unchanged.
Each video file is decoded forward once, holding only the current episode's frames.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from typing import Any

import numpy as np

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import SourceError
from oxe_pipeline.io import lerobot_files, rlds, video_codec

LEROBOT_SOURCE_FILE = "lerobot_source.json"  # export_plan.control_fps reads it back
LAYOUT_DIR = ".lerobot_sources"
INFO = "meta/info.json"
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
TASK_FEATURE = "task"
VERSIONS = ("v3.0", "v2.1")


def is_lerobot_dataset(path: str) -> bool:
    """Whether ``path`` (a folder, local or on a bucket) holds a LeRobot dataset's meta/info.json
    and no TFDS metadata."""
    return files.exists(files.join(path, INFO)) and not files.exists(
        files.join(path, "dataset_info.json")
    )


def hub_cache_snapshot(repo_id: str, cache: str | None = None) -> str | None:
    """A hub dataset ``ORG/NAME`` already in the local Hugging Face cache -> its newest snapshot
    folder (HF_HUB_CACHE, else HF_HOME/hub, else ~/.cache/huggingface/hub); None when absent."""
    if not re.fullmatch(r"[\w.-]+/[\w.-]+", repo_id):
        return None
    home = os.environ.get("HF_HOME", os.path.expanduser("~/.cache/huggingface"))
    cache = cache or os.environ.get("HF_HUB_CACHE") or os.path.join(home, "hub")
    repo = os.path.join(cache, "datasets--" + repo_id.replace("/", "--"))
    ref = os.path.join(repo, "refs", "main")
    if os.path.exists(ref):
        with open(ref) as f:
            snap = os.path.join(repo, "snapshots", f.read().strip())
        if os.path.isdir(snap):
            return snap
    snaps = os.path.join(repo, "snapshots")
    if not os.path.isdir(snaps):
        return None
    found = sorted(os.listdir(snaps), key=lambda d: os.path.getmtime(os.path.join(snaps, d)))
    return os.path.join(snaps, found[-1]) if found else None


def resolve(src: str) -> str | None:
    """The LeRobot dataset folder ``src`` names (a folder, or ``hf://datasets/ORG/NAME`` /
    ``ORG/NAME`` in the local hub cache); None when ``src`` is no LeRobot dataset."""
    src = os.fspath(src)
    if files.is_url(src) or os.path.exists(src):
        return src if files.isdir(src) and is_lerobot_dataset(src) else None
    snap = hub_cache_snapshot(src.removeprefix("hf://datasets/"))
    return snap if snap and is_lerobot_dataset(snap) else None


def prepare(root: str, data_dir: str, version: str) -> str:
    """Lay the LeRobot dataset at ``root`` out as a raw TFDS dataset of ``version`` under
    ``data_dir/.lerobot_sources/`` (reused when complete and the episode tables are unchanged);
    out: its path."""
    info = files.read_json(files.join(root, INFO))
    name = _dataset_name(root)
    code = info.get("codebase_version")
    if code not in VERSIONS:
        raise SourceError(
            f"LeRobot dataset {root}: codebase_version {code!r} is not supported "
            f"(supported: {', '.join(VERSIONS)})"
        )
    tokens = [files.change_token(p) for p in lerobot_files.episode_tables(root, info)]
    key = hashlib.sha256(
        json.dumps([files.absolute(root), info, version, tokens], sort_keys=True).encode()
    ).hexdigest()[:12]
    out = files.join(data_dir, LAYOUT_DIR, f"{name}-{key}", version)
    if files.exists(files.join(out, "dataset_info.json")):
        return out
    files.makedirs(out)
    _write_layout(root, info, name, version, out)
    return out


def _dataset_name(root: str) -> str:
    parts = [p for p in re.split(r"[\\/]", files.absolute(root).rstrip("/")) if p]
    if len(parts) >= 3 and parts[-2] == "snapshots":  # the hub cache: datasets--ORG--NAME
        parts = [parts[-3].removeprefix("datasets--")]
    slug = re.sub(r"[^a-z0-9]+", "_", parts[-1].lower()).strip("_") or "dataset"
    return f"lerobot_{slug}"


def _write_layout(root: str, info: dict, name: str, version: str, out: str) -> None:
    """Write the shards (one per split), lerobot_source.json, then the TFDS metadata."""
    feats = {k: v for k, v in info["features"].items() if k not in INDEX_COLUMNS}
    features = _tfds_features(feats)
    tasks = lerobot_files.task_texts(root, info)
    episodes = lerobot_files.episode_files(root, info)
    reader = _Reader(root, info, feats, tasks)
    split_shards = {}
    try:
        for split, indices in _splits(info, len(episodes)).items():
            raw = (reader.episode(episodes[i]) for i in indices)
            records = (rlds.serialize_episode(features, ep) for ep in raw)
            path = files.join(out, rlds.shard_filename(name, split, 0, 1))
            num_bytes = rlds.write_records_atomically(path, records)
            split_shards[split] = [(len(indices), num_bytes)]
    finally:
        reader.close()
    files.write_json_atomically(
        files.join(out, LEROBOT_SOURCE_FILE),
        {
            "fps": info["fps"],
            "source": root,
            "codebase_version": info["codebase_version"],
            "robot_type": info.get("robot_type"),
            "features": sorted(feats),
        },
    )
    rlds.write_dataset_metadata(
        out,
        name=name,
        version=version,
        features=features,
        split_shards=split_shards,
        description=f"LeRobot dataset {root} ({info['codebase_version']}), laid out as RLDS.",
    )


def _tfds_features(feats: dict[str, dict]):
    """LeRobot's features -> the layout's tfds FeaturesDict."""
    import tensorflow_datasets as tfds

    f = tfds.features
    steps: dict[str, Any] = {}
    for key, ft in feats.items():
        shape = tuple(int(s) for s in ft["shape"])
        if ft["dtype"] in ("video", "image"):
            steps[key] = f.Image(shape=_hwc(ft), encoding_format="png")
        elif ft["dtype"] in ("string",):
            steps[key] = f.Text()
        else:
            steps[key] = f.Tensor(shape=shape, dtype=np.dtype(ft["dtype"]))
    steps[TASK_FEATURE] = f.Text()
    for flag in ("is_first", "is_last", "is_terminal"):
        steps[flag] = f.Scalar(dtype=np.bool_)
    return f.FeaturesDict(
        {
            "steps": f.Dataset(f.FeaturesDict(steps)),
            "episode_metadata": f.FeaturesDict({"episode_index": f.Scalar(dtype=np.int64)}),
        }
    )


def _hwc(ft: dict) -> tuple[int, int, int]:
    """A camera feature's (height, width, channels), whichever order its ``names`` give."""
    shape, names = [int(s) for s in ft["shape"]], list(ft.get("names") or [])
    if len(names) == 3 and set(names) == {"height", "width", "channels"}:
        return tuple(shape[names.index(n)] for n in ("height", "width", "channels"))
    return tuple(shape) if shape[-1] in (1, 3) else (shape[1], shape[2], shape[0])


def _splits(info: dict, num_episodes: int) -> dict[str, list[int]]:
    """info.json's splits ("0:3") as episode indices, train first; every episode otherwise."""
    out = {}
    for split, span in (info.get("splits") or {}).items():
        a, b = (int(x) for x in str(span).split(":"))
        out[split] = list(range(a, min(b, num_episodes)))
    out = {k: v for k, v in sorted(out.items(), key=lambda kv: kv[0] != "train") if v}
    return out or {"train": list(range(num_episodes))}


class _VideoCursor:
    """One video file decoded forward once: ``take(numbers)`` gives the frames with those numbers
    (round(t * fps)) as PNG, decoding on from where the last call stopped, so only an episode's
    frames are held; the file is reopened only when an earlier frame is asked for."""

    def __init__(self, path: str, fps: float):
        self.path, self.fps = path, fps
        self._file: Any = None
        self._decoded: Any = None
        self._next = 0  # the number of the next frame the decoder gives

    def close(self) -> None:
        """Close the decoder and the file."""
        if self._decoded is not None:
            self._decoded.close()
            self._file.close()
        self._file = self._decoded = None

    def take(self, numbers: list[int]) -> dict[int, bytes]:
        """{number: PNG bytes} of the wanted frames the file has (a missing one is left out)."""
        import cv2

        wanted = set(numbers)
        if not wanted:
            return {}
        if self._decoded is None or min(wanted) < self._next:
            self.close()
            self._file = files.open_read(self.path)
            self._decoded, self._next = video_codec.decode(self._file), 0
        out, last = {}, max(wanted)
        for t, frame in self._decoded:
            number = round(t * self.fps)
            self._next = number + 1
            if number in wanted:
                out[number] = cv2.imencode(".png", frame[..., ::-1])[1].tobytes()
            if number >= last:
                break
        return out


class _Reader:
    """Reads episodes of one LeRobot dataset into raw RLDS episodes, keeping the data file and
    the decoded video file (per camera) it read last."""

    def __init__(self, root: str, info: dict, feats: dict[str, dict], tasks: dict[int, str]):
        self.root, self.fps, self.feats, self.tasks = root, float(info["fps"]), feats, tasks
        self._data: tuple[str, Any] | None = None
        self._video: dict[str, _VideoCursor] = {}

    def _fail(self, ep: int, field: str, what: str) -> SourceError:
        return SourceError(f"LeRobot dataset {self.root}, episode {ep}, field {field!r}: {what}")

    def _rows(self, ep: lerobot_files.EpisodeFiles):
        if self._data is None or self._data[0] != ep.data_file:
            if not files.exists(ep.data_file):
                raise self._fail(ep.index, "data", f"data file {ep.data_file} is missing")
            self._data = (ep.data_file, lerobot_files.read_table(ep.data_file))
        table = self._data[1]
        index = np.asarray(table.column("episode_index").to_numpy())
        picked = np.flatnonzero(index == ep.index)
        if not len(picked):
            raise self._fail(ep.index, "episode_index", f"no rows in {ep.data_file}")
        return table.take(picked)

    def _frames(self, ep: int, key: str, path: str, want: list[int]) -> dict[int, bytes]:
        """The frames numbered ``want`` (round(t * fps)) of one camera's video file, as PNG."""
        cursor = self._video.get(key)
        if cursor is None or cursor.path != path:
            if cursor is not None:
                cursor.close()
            if not files.exists(path):
                raise self._fail(ep, key, f"video file {path} is missing")
            cursor = self._video[key] = _VideoCursor(path, self.fps)
        return cursor.take(want)

    def close(self) -> None:
        """Close the video files still open."""
        for cursor in self._video.values():
            cursor.close()
        self._video = {}

    def episode(self, ep: lerobot_files.EpisodeFiles) -> dict[str, Any]:
        """One episode as the nested example the layout's features serialize."""
        table = self._rows(ep)
        n = table.num_rows
        steps: dict[str, Any] = {}
        stamps = np.asarray(table.column("timestamp").to_numpy(), np.float64)
        for key, ft in self.feats.items():
            if ft["dtype"] == "video":
                path, start = ep.videos[key]
                want = [round((start + t) * self.fps) for t in stamps]
                frames = self._frames(ep.index, key, path, want)
                gone = [i for i, w in enumerate(want) if w not in frames]
                if gone:
                    raise self._fail(
                        ep.index, key, f"{path} has no frame at {start + stamps[gone[0]]:.3f} s"
                    )
                steps[key] = np.asarray([frames[w] for w in want], dtype=object)
            elif key not in table.column_names:
                raise self._fail(ep.index, key, "missing from the data file")
            elif ft["dtype"] == "image":
                cells = table.column(key).to_pylist()
                steps[key] = np.asarray([c["bytes"] for c in cells], dtype=object)
            else:
                steps[key] = self._values(ep.index, key, ft, table.column(key).to_pylist())
        tasks = table.column("task_index").to_pylist()
        unknown = sorted({t for t in tasks if t not in self.tasks})
        if unknown:
            raise self._fail(ep.index, "task_index", f"task(s) {unknown} not in meta/tasks")
        steps[TASK_FEATURE] = [self.tasks[t] for t in tasks]
        flags = np.zeros(n, bool)
        steps["is_first"], steps["is_last"], steps["is_terminal"] = (
            flags.copy(),
            flags.copy(),
            flags.copy(),
        )
        steps["is_first"][0] = True
        steps["is_last"][-1] = steps["is_terminal"][-1] = True
        return {"steps": steps, "episode_metadata": {"episode_index": ep.index}}

    def _values(self, ep: int, key: str, ft: dict, cells: list) -> np.ndarray:
        shape = tuple(int(s) for s in ft["shape"])
        try:
            return np.asarray(cells, dtype=ft["dtype"]).reshape(len(cells), *shape)
        except (ValueError, TypeError) as exc:
            raise self._fail(
                ep, key, f"values do not fit {ft['dtype']} {list(shape)}: {exc}"
            ) from None
