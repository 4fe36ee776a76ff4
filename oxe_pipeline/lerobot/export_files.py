"""One export file: a run of episodes of one source split -> one video file per camera (or the
frames as images), the frame rows, the episode rows and the statistics, in the staging folder.

The frame rows are staged (``.work/file-N.frames.parquet``) without the columns that depend on
the files before them (``index``, ``task_index``): finalize adds those once every file is done.
A done marker (``.work/file-N.done.json``, valid for one run fingerprint) makes a rerun skip the
file, so a killed export resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import io
import pickle
from collections.abc import Iterator
from typing import Any

import numpy as np

from oxe_pipeline import stats
from oxe_pipeline.core import files, schema
from oxe_pipeline.io import image_codec, rlds, video_codec
from oxe_pipeline.lerobot import v3_layout
from oxe_pipeline.lerobot.export_plan import ExportFile, ExportPlan

WORK_DIR = ".work"


def work_path(staging: str, export_file: ExportFile, suffix: str) -> str:
    """A working file of ``export_file`` in the staging folder: ``.work/file-N<suffix>``."""
    return files.join(staging, WORK_DIR, f"{export_file.name}{suffix}")


def load_marker(staging: str, export_file: ExportFile, fingerprint: str) -> dict | None:
    """The done marker of a file when it belongs to this run, else None."""
    path = work_path(staging, export_file, ".done.json")
    try:
        marker = files.read_json(path) if files.exists(path) else {}
    except ValueError:  # cut off: the file is redone
        marker = {}
    return marker if marker.get("fingerprint") == fingerprint else None


def read_episodes(path: str, split: str, indices: tuple[int, ...]) -> Iterator[tuple[int, dict]]:
    """(index, parsed standardized episode) for episodes ``indices`` (ascending) of a split."""
    source = rlds.open_source(path)
    parser = rlds.EpisodeParser(source.features)
    wanted, offset = set(indices), 0
    for shard in source.shards[split]:
        lo, hi = offset, offset + shard.num_episodes
        offset = hi
        here = sorted(i for i in wanted if lo <= i < hi)
        if not here:
            continue
        for k, record in enumerate(rlds.read_records(shard.path, here[0] - lo, here[-1] - lo + 1)):
            if here[0] + k in wanted:
                yield here[0] + k, parser.parse(record)


class _ImageTally:
    """Per-channel histograms of a camera's uint8 frames -> sums, squares, minima and maxima in
    [0, 1], exact (integer counts; one bincount per channel and frame, no float copy)."""

    LEVELS = np.arange(256, dtype=np.float64)

    def __init__(self):
        self.n = 0
        self.hist = np.zeros((3, 256), np.int64)
        self._last: tuple[np.ndarray | None, np.ndarray | None] = (None, None)

    def add(self, frame: np.ndarray) -> None:
        """Count one [H, W, 3] uint8 frame (the same array again is counted from its last
        histogram)."""
        self.n += 1
        last, counts = self._last
        if frame is not last:
            counts = np.stack([np.bincount(frame[..., c].ravel(), minlength=256) for c in range(3)])
            self._last = (frame, counts)
        self.hist += counts

    def as_dict(self) -> dict[str, Any]:
        """frames, pixels and the per-channel sum, sum of squares, min and max in [0, 1]."""
        present = self.hist > 0
        lo = [int(np.argmax(p)) / 255.0 if p.any() else 1.0 for p in present]
        hi = [(255 - int(np.argmax(p[::-1]))) / 255.0 if p.any() else 0.0 for p in present]
        return {
            "frames": self.n,
            "pixels": int(self.hist[0].sum()),
            "sum": (self.hist @ self.LEVELS / 255.0).tolist(),
            "sq": (self.hist @ (self.LEVELS**2) / 255.0**2).tolist(),
            "min": lo,
            "max": hi,
        }


def _pad(x: np.ndarray, width: int) -> np.ndarray:
    out = np.zeros((len(x), width), np.float32)
    out[:, : x.shape[1]] = x
    return out


def _frames(jpegs, size: tuple[int, int]) -> list[np.ndarray]:
    """The stored JPEGs decoded at ``size``; a frame whose bytes equal the one before it (a
    missing camera's black padding, a paused scene) is the same array, decoded once."""
    out: list[np.ndarray] = []
    previous = None
    for data in jpegs:
        if out and data == previous:
            out.append(out[-1])
            continue
        img = image_codec.decode(data)
        out.append(img if img.shape[:2] == size else image_codec.resize(img, size))
        previous = data
    return out


def _image_cell(data: bytes, frame: np.ndarray, size: tuple[int, int]) -> dict[str, Any]:
    """A frame as LeRobot's image column holds it ({bytes, path}): the stored JPEG itself when
    it is already the export's size (exact), else the resized frame as PNG (lossless)."""
    if image_codec.jpeg_size(data) == size:
        return {"bytes": bytes(data), "path": None}
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG")
    return {"bytes": buf.getvalue(), "path": None}


def write_file(
    plan: ExportPlan,
    export_file: ExportFile,
    staging: str,
    fingerprint: str,
    video: video_codec.VideoSettings | None,
) -> dict[str, Any]:
    """Write one export file into ``staging`` (videos at their final paths, frame rows and
    statistics under .work) and its done marker; out: the marker. A finished file is kept."""
    done = load_marker(staging, export_file, fingerprint)
    if done is not None:
        return done
    where = v3_layout.file_location(export_file.number)
    with contextlib.ExitStack() as stack:  # an error leaves no video under its final name
        writers = {}
        for role in plan.cameras if video is not None else ():
            key = v3_layout.camera_key(role)
            path = files.join(staging, v3_layout.VIDEO_PATH.format(video_key=key, **where))
            files.makedirs(files.dirname(path))
            out = stack.enter_context(files.atomic_output(path))
            writers[role] = video_codec.VideoWriter(out, plan.fps, video)
        rows, frames, episodes, acc, images = _episodes(plan, export_file, writers)
        for writer in writers.values():
            writer.close()
    _write_rows(work_path(staging, export_file, ".frames.parquet"), rows, plan, video is None)
    files.write_bytes_atomically(
        work_path(staging, export_file, ".stats.pkl"), pickle.dumps(acc.compact())
    )
    marker = {
        "fingerprint": fingerprint,
        "file": export_file.number,
        "frames": frames,
        "episodes": episodes,
        "images": {r: t.as_dict() for r, t in images.items()},
    }
    files.write_json_atomically(work_path(staging, export_file, ".done.json"), marker)
    return marker


def _episodes(plan: ExportPlan, export_file: ExportFile, writers: dict):
    """Read and lay out every episode of the file: frame columns, episode rows, statistics."""
    src = plan.sources[export_file.source]
    rows: dict[str, list] = {k: [] for k in ("action", "state", "present", "frame", "episode")}
    rows.update({"task": [], **{f"image:{r}": [] for r in plan.cameras}})
    acc = stats.StatsAccumulator(action_encoding=plan.encodings[0])
    images = {r: _ImageTally() for r in plan.cameras}
    episodes, n = [], 0
    for k, (index, ep) in enumerate(
        read_episodes(src.path, export_file.split, export_file.indices)
    ):
        steps, meta = ep["steps"], ep["episode_metadata"]
        action = _pad(steps[schema.ACTION_KEY], plan.action_dim)
        proprio = _pad(steps[schema.PROPRIO_KEY], plan.proprio_dim)
        texts = [schema.as_text(t) for t in steps[schema.LANGUAGE_KEY]]
        t = len(action)
        present = [bool(meta.get(schema.image_flag_path(r), False)) for r in plan.cameras]
        acc.add_episode(action, proprio, texts, present[0], "wrist" in plan.cameras and present[-1])
        for role in plan.cameras:
            stored = steps.get(schema.observation_image_key(role))
            size = plan.cameras[role]
            frames = (
                _frames(stored, size)
                if stored is not None
                else [np.zeros((*size, 3), np.uint8)] * t
            )
            for i, frame in enumerate(frames):
                images[role].add(frame)
                if role in writers:
                    writers[role].add(frame)
                else:
                    data = stored[i] if stored is not None else image_codec.blank_jpeg(size)
                    rows[f"image:{role}"].append(_image_cell(data, frame, size))
        rows["action"] += list(action)
        rows["state"] += list(proprio)
        rows["present"] += [np.asarray(present, np.float32)] * t
        rows["frame"] += list(range(t))
        rows["episode"] += [export_file.first_episode + k] * t
        rows["task"] += texts
        episodes.append(_episode_row(plan, export_file, k, index, meta, texts, action, proprio, n))
        n += t
    return rows, n, episodes, acc, images


def _episode_row(plan, export_file, k, index, meta, texts, action, proprio, start) -> dict:
    """The episode's row of meta/episodes, less what finalize fills in (frame offsets)."""
    src = plan.sources[export_file.source]
    where = v3_layout.file_location(export_file.number)
    t = len(action)
    row: dict[str, Any] = {
        "episode_index": export_file.first_episode + k,
        "tasks": list(dict.fromkeys(texts)),
        "length": t,
        "data/chunk_index": where["chunk_index"],
        "data/file_index": where["file_index"],
        "file_start": start,
    }
    for role in plan.cameras:
        key = v3_layout.camera_key(role)
        row[f"videos/{key}/chunk_index"] = where["chunk_index"]
        row[f"videos/{key}/file_index"] = where["file_index"]
        row[f"videos/{key}/from_timestamp"] = start / plan.fps
        row[f"videos/{key}/to_timestamp"] = (start + t) / plan.fps
        row[f"oxe/has_image_{role}"] = bool(meta.get(schema.image_flag_path(role), False))
    for name, x in ((v3_layout.ACTION_KEY, action), (v3_layout.STATE_KEY, proprio)):
        for stat, value in v3_layout.vector_stats(x).items():
            row[f"stats/{name}/{stat}"] = value
    row.update(
        {
            "oxe/source_dataset": src.name,
            "oxe/source_split": export_file.split,
            "oxe/source_index": int(index),
            "oxe/source_episode": schema.as_text(meta.get("episode_metadata/source_episode", b"")),
            "oxe/source_fps": float(src.fps),
            "oxe/action_encoding": src.action_encoding,
            "oxe/action_dim": int(src.layout["action_dim"]),
            "oxe/proprio_dim": int(src.layout["proprio_dim"]),
            "oxe/weight": float(src.weight) if src.weight is not None else 1.0,
        }
    )
    return row


def _write_rows(path: str, rows: dict[str, list], plan: ExportPlan, images: bool) -> None:
    """The staged frame rows of one file as parquet (fixed-size float lists, LeRobot's way)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def vectors(values: list, width: int):
        flat = np.asarray(values, np.float32).reshape(-1)
        return pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), width)

    columns: dict[str, Any] = {}
    if images:
        image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        for role in plan.cameras:
            columns[v3_layout.camera_key(role)] = pa.array(rows[f"image:{role}"], image_type)
    columns[v3_layout.STATE_KEY] = vectors(rows["state"], plan.proprio_dim)
    columns[v3_layout.ACTION_KEY] = vectors(rows["action"], plan.action_dim)
    columns[v3_layout.CAMERA_PRESENT_KEY] = vectors(rows["present"], len(plan.cameras))
    frame = np.asarray(rows["frame"], np.int64)
    columns["timestamp"] = pa.array((frame / plan.fps).astype(np.float32))
    columns["frame_index"] = pa.array(frame)
    columns["episode_index"] = pa.array(np.asarray(rows["episode"], np.int64))
    columns["task"] = pa.array(rows["task"], pa.string())
    files.makedirs(files.dirname(path))
    with files.atomic_output(path) as f:
        pq.write_table(pa.table(columns), f)
