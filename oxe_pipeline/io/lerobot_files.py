"""Where a LeRobot dataset's files are (huggingface/lerobot src/lerobot/datasets/utils.py, v0.4.4
for v3.0, v0.3.3 for v2.1): each episode's data file (its rows are those with its episode_index)
and, per camera, its video file and start time in it, and the task texts. v3.0 reads
meta/episodes/*/*.parquet and meta/tasks.parquet; v2.1 reads meta/episodes.jsonl and
meta/tasks.jsonl and info.json's per-episode path templates (one parquet and one mp4 per camera
per episode, each video from 0 s). Every file is read through ``core.files`` (local or on a
bucket)."""

from __future__ import annotations

import dataclasses
import io
import json

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import SourceError


@dataclasses.dataclass(frozen=True)
class EpisodeFiles:
    """Where one episode is: its data file, and per video key (file, start time in it)."""

    index: int
    data_file: str
    videos: dict[str, tuple[str, float]]


def episode_tables(root: str, info: dict) -> list[str]:
    """The files that list the episodes (v3.0: meta/episodes/*/*.parquet; v2.1: episodes.jsonl):
    a layout is reused only while they are unchanged."""
    if info.get("codebase_version") == "v2.1":
        path = files.join(root, "meta", "episodes.jsonl")
        if not files.exists(path):
            raise SourceError(
                f"LeRobot dataset {root}: no meta/episodes.jsonl (the episodes table)"
            )
        return [path]
    meta_dir = files.join(root, "meta", "episodes")
    if not files.isdir(meta_dir):
        raise SourceError(f"LeRobot dataset {root}: no meta/episodes/ (the episodes table)")
    return [
        files.join(meta_dir, sub, name)
        for sub in sorted(files.listdir(meta_dir))
        for name in sorted(files.listdir(files.join(meta_dir, sub)))
    ]


def read_table(path: str):
    """A parquet file (local or on a bucket) -> a pyarrow Table."""
    import pyarrow.parquet as pq

    return pq.read_table(io.BytesIO(files.read_bytes(path)))


def _jsonl(root: str, name: str, fields: tuple[str, ...]) -> list[dict]:
    """meta/``name`` (JSON lines) of the v2.1 dataset at ``root`` -> its rows, each checked to
    have ``fields``."""
    path = files.join(root, "meta", name)
    if not files.exists(path):
        raise SourceError(f"LeRobot dataset {root}: no meta/{name}")
    rows = []
    for number, line in enumerate(files.read_bytes(path).decode().splitlines(), 1):
        if not line.strip():
            continue
        where = f"LeRobot dataset {root}, meta/{name} line {number}"
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise SourceError(f"{where}: not JSON ({exc})") from None
        missing = [f for f in fields if not isinstance(row, dict) or f not in row]
        if missing:
            raise SourceError(f"{where}, field {missing[0]!r}: missing")
        rows.append(row)
    return rows


def task_texts(root: str, info: dict) -> dict[int, str]:
    """task_index -> task text (v3.0: meta/tasks.parquet indexed by text; v2.1: tasks.jsonl)."""
    if info["codebase_version"] == "v2.1":
        rows = _jsonl(root, "tasks.jsonl", ("task_index", "task"))
        return {int(t["task_index"]): str(t["task"]) for t in rows}
    table = read_table(files.join(root, "meta/tasks.parquet"))
    text = [c for c in table.column_names if c != "task_index"][0]
    return dict(
        zip(table.column("task_index").to_pylist(), table.column(text).to_pylist(), strict=True)
    )


def _v21_path(root: str, info: dict, template: str, ep: int, **keys) -> str:
    """info.json's ``template`` (data_path / video_path) filled in for episode ``ep``."""
    chunk = int(info.get("chunks_size", 1000))
    if not isinstance(info.get(template), str):
        raise SourceError(
            f"LeRobot dataset {root}, field {template!r}: missing from meta/info.json"
        )
    try:
        rel = info[template].format(episode_chunk=ep // chunk, episode_index=ep, **keys)
    except (KeyError, IndexError, ValueError, AttributeError) as exc:
        raise SourceError(
            f"LeRobot dataset {root}, episode {ep}, field {template!r} (meta/info.json): "
            f"not a v2.1 path template ({type(exc).__name__}: {exc})"
        ) from None
    return files.join(root, rel)


def episode_files(root: str, info: dict) -> list[EpisodeFiles]:
    """Every episode's files, in episode order."""
    videos = [k for k, v in info["features"].items() if v["dtype"] == "video"]
    out = []
    if info["codebase_version"] == "v2.1":
        for row in _jsonl(root, "episodes.jsonl", ("episode_index",)):
            ep = int(row["episode_index"])
            vids = {k: (_v21_path(root, info, "video_path", ep, video_key=k), 0.0) for k in videos}
            out.append(EpisodeFiles(ep, _v21_path(root, info, "data_path", ep), vids))
        return sorted(out, key=lambda e: e.index)
    for path in episode_tables(root, info):
        table = read_table(path)
        for row in table.select(_episode_columns(table, videos)).to_pylist():
            out.append(_v3_episode(root, info, row, videos))
    return sorted(out, key=lambda e: e.index)


def _episode_columns(table, videos: list[str]) -> list[str]:
    cols = ["episode_index", "data/chunk_index", "data/file_index"]
    for k in videos:
        cols += [f"videos/{k}/chunk_index", f"videos/{k}/file_index", f"videos/{k}/from_timestamp"]
    return cols


def _v3_episode(root: str, info: dict, row: dict, videos: list[str]) -> EpisodeFiles:
    data = info["data_path"].format(
        chunk_index=row["data/chunk_index"], file_index=row["data/file_index"]
    )
    vids = {}
    for k in videos:
        path = info["video_path"].format(
            video_key=k,
            chunk_index=row[f"videos/{k}/chunk_index"],
            file_index=row[f"videos/{k}/file_index"],
        )
        vids[k] = (files.join(root, path), float(row[f"videos/{k}/from_timestamp"]))
    return EpisodeFiles(int(row["episode_index"]), files.join(root, data), vids)
