"""`oxe export`: a standardized dataset, or a whole mixture manifest, as a LeRobotDataset v3.0
directory (``v3_layout`` says what is in one).

    plan (export_plan) ──> each file: episodes -> video per camera (or images), frame rows,
        episode rows, statistics (export_files; skipped when its done marker is there)
    finalize: frame offsets and task indices -> data/*.parquet; meta/episodes, tasks.parquet,
        stats.json (this project's exact statistics of what was written), info.json,
        oxe_export.json (sources, weights, fingerprints) ──> publish

Written like a conversion: under a lock, into a staging folder beside the output
(``.NAME.incomplete``), which a rerun of the same command resumes file by file after a crash
or a kill -9, then published by one rename (on an object store: every object copied, the
commit marker ``schema.COMMIT_FILE`` last).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from oxe_pipeline import stats
from oxe_pipeline.convert import staging
from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OutputError
from oxe_pipeline.io import video_codec
from oxe_pipeline.lerobot import export_files, export_plan, v3_layout
from oxe_pipeline.lerobot.export_plan import ExportPlan


@dataclasses.dataclass(frozen=True)
class ExportOptions:
    """How to export: images=True stores frames as images (the stored JPEGs, exact) instead of
    video; codec/crf/pix_fmt: the video encoding (LeRobot's default: av1, crf 30, yuv420p; h264
    also takes yuv444p, full colour resolution); fps: override the
    catalog's rate; episodes_per_file: episodes in one data/video file; max_episodes: the
    first N episodes of each source split."""

    images: bool = False
    codec: str = "av1"
    crf: int = 30
    pix_fmt: str = "yuv420p"
    fps: int | None = None
    episodes_per_file: int = 64
    max_episodes: int | None = None
    overwrite: bool = False
    progress: bool = True
    robot_type: str | None = None

    def output_affecting(self) -> dict[str, Any]:
        """The options that change the bytes (part of the run fingerprint)."""
        d = dataclasses.asdict(self)
        for k in ("overwrite", "progress"):
            d.pop(k)
        d["codec_recipe"] = None if self.images else dataclasses.asdict(self.video())
        return d

    def video(self) -> video_codec.VideoSettings:
        """The video settings these options ask for."""
        return video_codec.VideoSettings(codec=self.codec, crf=self.crf, pix_fmt=self.pix_fmt)


@dataclasses.dataclass
class ExportResult:
    """What an export wrote."""

    path: str
    episodes: int
    frames: int
    files: int
    resumed_files: int
    fps: int
    video: str | None
    sources: list[str]
    seconds: float


def output_paths(out: str) -> dict[str, str]:
    """The final, staging and lock paths of an export to ``out``."""
    parent, name = files.dirname(out), files.basename(out)
    return {
        "final": out,
        "staging": files.join(parent, f".{name}.incomplete"),
        "lock": files.join(parent, f".{name}.lock"),
    }


def export(target: str, out: str, options: ExportOptions | None = None) -> ExportResult:
    """Export the standardized dataset or mixture manifest ``target`` to ``out`` (a LeRobot
    v3.0 directory); refuses an existing ``out`` unless ``overwrite``; resumable."""
    options = options or ExportOptions()
    t0 = time.time()
    video = None if options.images else options.video()  # bad settings fail before any work
    plan = export_plan.plan(
        target,
        fps=options.fps,
        episodes_per_file=options.episodes_per_file,
        max_episodes=options.max_episodes,
    )
    where = output_paths(out)
    if files.exists(files.join(out, v3_layout.INFO_PATH)) and not options.overwrite:
        raise OutputError(f"output {out} already holds a LeRobot dataset; pass --overwrite")
    fingerprint = plan.fingerprint(options.output_affecting())
    files.makedirs(files.dirname(out) or ".")
    with staging.OutputLock(where["lock"]):
        staging.prepare(where["staging"], fingerprint)
        markers, resumed = _write_files(plan, where["staging"], fingerprint, video, options)
        written = finalize(plan, markers, where["staging"], fingerprint, options)
        _publish(where["staging"], out, written, options.overwrite)
    return ExportResult(
        path=out,
        episodes=sum(len(m["episodes"]) for m in markers),
        frames=sum(m["frames"] for m in markers),
        files=len(plan.files),
        resumed_files=resumed,
        fps=plan.fps,
        video=None if video is None else video.codec,
        sources=[s.name for s in plan.sources],
        seconds=time.time() - t0,
    )


def _write_files(plan: ExportPlan, staging_dir: str, fingerprint: str, video, options):
    """Every export file, with a progress bar over episodes; out: (markers in plan order, how
    many files an earlier run had finished)."""
    from tqdm import tqdm

    done = {f.number for f in plan.files if export_files.load_marker(staging_dir, f, fingerprint)}
    total = sum(len(f.indices) for f in plan.files)
    already = sum(len(f.indices) for f in plan.files if f.number in done)
    markers = []
    with tqdm(
        total=total, initial=already, unit="ep", desc="export", disable=not options.progress
    ) as bar:
        for f in plan.files:
            markers.append(export_files.write_file(plan, f, staging_dir, fingerprint, video))
            if f.number not in done:
                bar.update(len(f.indices))
    return markers, len(done)


def finalize(
    plan: ExportPlan, markers: list[dict], staging_dir: str, fingerprint: str, options
) -> list[str]:
    """Write the data files (with global frame and task indices) and the meta files into the
    staging folder; out: every path written there, relative to it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tasks: dict[str, int] = {}
    offset, written, episodes, columns = 0, [], [], {}
    for f, marker in zip(plan.files, markers, strict=True):
        table = pq.read_table(export_files.work_path(staging_dir, f, ".frames.parquet"))
        task_index = [tasks.setdefault(t, len(tasks)) for t in table.column("task").to_pylist()]
        table = table.drop(["task"])
        n = table.num_rows
        table = table.append_column("index", pa.array(np.arange(offset, offset + n)))
        table = table.append_column("task_index", pa.array(np.asarray(task_index, np.int64)))
        rel = v3_layout.DATA_PATH.format(**v3_layout.file_location(f.number))
        _write_parquet(staging_dir, rel, table)
        written.append(rel)
        for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            columns.setdefault(key, []).append(table.column(key).to_numpy())
        columns.setdefault("present", []).append(
            np.stack(table.column(v3_layout.CAMERA_PRESENT_KEY).to_numpy(zero_copy_only=False))
        )
        for row in marker["episodes"]:
            row = dict(row)
            start = offset + row.pop("file_start")
            row.update(dataset_from_index=start, dataset_to_index=start + row["length"])
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            episodes.append(row)
        offset += n
        if options.images:
            continue
        for role in plan.cameras:
            key = v3_layout.camera_key(role)
            written.append(
                v3_layout.VIDEO_PATH.format(video_key=key, **v3_layout.file_location(f.number))
            )
    _write_parquet(
        staging_dir,
        v3_layout.EPISODES_PATH.format(chunk_index=0, file_index=0),
        pa.Table.from_pylist(episodes),
    )
    _write_parquet(staging_dir, v3_layout.TASKS_PATH, v3_layout.tasks_table(list(tasks)))
    doc = _stats_json(plan, staging_dir, markers, columns)
    files.write_json_atomically(files.join(staging_dir, v3_layout.STATS_PATH), doc)
    files.write_json_atomically(
        files.join(staging_dir, v3_layout.INFO_PATH), _info(plan, options, offset, len(tasks))
    )
    files.write_json_atomically(
        files.join(staging_dir, v3_layout.MIXTURE_PATH), _export_record(plan, options, fingerprint)
    )
    written += [v3_layout.EPISODES_PATH.format(chunk_index=0, file_index=0), v3_layout.TASKS_PATH]
    return written + [v3_layout.STATS_PATH, v3_layout.MIXTURE_PATH, v3_layout.INFO_PATH]


def _write_parquet(staging_dir: str, rel: str, table) -> None:
    import pyarrow.parquet as pq

    path = files.join(staging_dir, rel)
    files.makedirs(files.dirname(path))
    with files.atomic_output(path) as f:
        pq.write_table(table, f)


def _info(plan: ExportPlan, options: ExportOptions, frames: int, tasks: int) -> dict[str, Any]:
    video = None
    if not options.images:
        video = {"codec": options.codec, "pix_fmt": options.video().pix_fmt, "fps": plan.fps}
    feats = v3_layout.features(
        plan.cameras, plan.action_dim, plan.proprio_dim, plan.encodings, video=video
    )
    robot = (
        options.robot_type or (plan.mixture and f"mixture:{plan.mixture}") or plan.sources[0].name
    )
    return v3_layout.info(
        feats,
        fps=plan.fps,
        robot_type=robot,
        episodes=sum(len(f.indices) for f in plan.files),
        frames=frames,
        tasks=tasks,
        splits=plan.splits,
        video=video is not None,
    )


def _stats_json(plan: ExportPlan, staging_dir: str, markers, columns) -> dict[str, Any]:
    """meta/stats.json: action and state from this project's exact statistics accumulator over
    every exported frame; cameras per channel in [0, 1] (LeRobot's [3, 1, 1] shape); the index
    columns and the camera mask from their values."""
    acc = stats.StatsAccumulator(action_encoding=plan.encodings[0])
    for f in plan.files:
        part = export_files.work_path(staging_dir, f, ".stats.pkl")
        acc.merge(_load_pickle(part))
    doc = acc.finalize()
    out = {
        v3_layout.ACTION_KEY: v3_layout.stats_from_project(doc, "action"),
        v3_layout.STATE_KEY: v3_layout.stats_from_project(doc, "proprio"),
        v3_layout.CAMERA_PRESENT_KEY: v3_layout.vector_stats(np.concatenate(columns["present"])),
    }
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        out[key] = v3_layout.vector_stats(np.concatenate(columns[key])[:, None])
    for role in plan.cameras:
        tallies = [m["images"][role] for m in markers]
        pixels = sum(t["pixels"] for t in tallies)
        mean = np.sum([t["sum"] for t in tallies], 0) / pixels
        var = np.sum([t["sq"] for t in tallies], 0) / pixels - mean**2
        out[v3_layout.camera_key(role)] = {
            "min": _chw(np.min([t["min"] for t in tallies], 0)),
            "max": _chw(np.max([t["max"] for t in tallies], 0)),
            "mean": _chw(mean),
            "std": _chw(np.sqrt(np.maximum(var, 0.0))),
            "count": [int(sum(t["frames"] for t in tallies))],
        }
    return out


def _chw(x) -> list:
    return [[[float(v)]] for v in x]


def _load_pickle(path: str):
    import pickle

    return pickle.loads(files.read_bytes(path))


def _export_record(plan: ExportPlan, options: ExportOptions, fingerprint: str) -> dict[str, Any]:
    """meta/oxe_export.json: where each source came from, its weight, rate, content
    fingerprint and this project's statistics of it, and the export's options."""
    sources = []
    for s in plan.sources:
        st, _ = stats.load_statistics(s.path)
        sources.append(
            {
                "name": s.name,
                "path": files.absolute(s.path),
                "weight": s.weight,
                "fps": s.fps,
                "fingerprint": st.get("fingerprint"),
                "action_encoding": s.action_encoding,
                "layout": s.layout,
                "episodes": {k: len(v) for k, v in s.episodes.items()},
                "statistics": {k: st[k] for k in ("action", "proprio", "num_transitions")},
            }
        )
    return {
        "mixture": plan.mixture,
        "sources": sources,
        "options": options.output_affecting(),
        "fingerprint": fingerprint,
        "schema_version": schema.SCHEMA_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _publish(staging_dir: str, out: str, written: list[str], overwrite: bool) -> None:
    """Move the finished staging folder into place: working files removed, then one rename
    (local) or every written object copied with the commit marker last (object store)."""
    files.rmtree(files.join(staging_dir, export_files.WORK_DIR))
    files.remove(files.join(staging_dir, staging.PLAN_FILE))
    if not files.is_url(out):
        staging.publish(staging_dir, out, overwrite=overwrite)
        return
    marker = files.join(out, schema.COMMIT_FILE)
    if files.exists(out):
        files.remove(marker)
        files.rmtree(out)
    for rel in written:
        files.copy(files.join(staging_dir, rel), files.join(out, rel))
    files.write_json_atomically(marker, {"published": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    files.rmtree(staging_dir)
