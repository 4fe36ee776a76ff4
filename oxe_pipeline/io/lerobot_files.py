"""Where a LeRobot dataset's files are (huggingface/lerobot v0.4.4, src/lerobot/datasets/utils.py):
each episode's data file (its rows are those with its episode_index) and, per camera, its video file and start time in it, and the
task texts. v3.0 reads meta/episodes/*/*.parquet and meta/tasks.parquet; v2.1 reads
meta/episodes.jsonl and meta/tasks.jsonl and info.json's per-episode path templates. Every file is
read through ``core.files`` (local or on a bucket)."""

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
        return [files.join(root, "meta", "episodes.jsonl")]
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


def _jsonl(path: str) -> list[dict]:
    """A JSON-lines file -> its rows."""
    return [json.loads(line) for line in files.read_bytes(path).decode().splitlines() if line]


def task_texts(root: str, info: dict) -> dict[int, str]:
    """task_index -> task text (v3.0: meta/tasks.parquet indexed by text; v2.1: tasks.jsonl)."""
    if info["codebase_version"] == "v2.1":
        return {
            int(t["task_index"]): t["task"] for t in _jsonl(files.join(root, "meta/tasks.jsonl"))
        }
    table = read_table(files.join(root, "meta/tasks.parquet"))
    text = [c for c in table.column_names if c != "task_index"][0]
    return dict(
        zip(table.column("task_index").to_pylist(), table.column(text).to_pylist(), strict=True)
    )


def episode_files(root: str, info: dict) -> list[EpisodeFiles]:
    """Every episode's files, in episode order."""
    videos = [k for k, v in info["features"].items() if v["dtype"] == "video"]
    chunk = int(info.get("chunks_size", 1000))
    out = []
    if info["codebase_version"] == "v2.1":
        for row in _jsonl(files.join(root, "meta/episodes.jsonl")):
            ep = int(row["episode_index"])
            loc = {"episode_chunk": ep // chunk, "episode_index": ep}
            vids = {
                k: (files.join(root, info["video_path"].format(video_key=k, **loc)), 0.0)
                for k in videos
            }
            out.append(EpisodeFiles(ep, files.join(root, info["data_path"].format(**loc)), vids))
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
