"""Export: `oxe export` of the standardized Bridge sample to LeRobot v3.0 (AV1 video) in frames
per second, against a floor from the same run: the same frames encoded with PyAV alone.

- floor: every exported camera frame of the dataset (primary 256x256 and wrist 128x128, the
  wrist's black padding frames included), already decoded in memory, encoded into one MP4 per
  camera with the export's settings (libsvtav1, g=2, crf=30, preset 12): what encoding costs
  with nothing else (no JPEG decode, no parquet, no statistics, no staging).
- ours: ``export.export`` end to end (plan, read, decode, encode, rows, statistics, finalize,
  publish) into a fresh directory.
- frames/s counts dataset frames (one step: both cameras); each is the median of ROUNDS runs,
  alternated. The ratio says how close the export runs to the encoder's own speed.
"""

from __future__ import annotations

import io
import os
import shutil
import statistics
import time

from benchmarks.common import BENCH_DIR, standardized_bridge

ROUNDS = 3


def _decoded_frames(path: str) -> dict[str, list]:
    from oxe_pipeline.core import schema
    from oxe_pipeline.io import image_codec, rlds

    out: dict[str, list] = {"primary": [], "wrist": []}
    for split in rlds.open_source(path).splits:
        for ep in rlds.iter_episodes(path, split):
            for role in out:
                key = schema.observation_image_key(role)
                out[role] += [image_codec.decode(f) for f in ep["steps"][key]]
    return out


def _floor(frames: dict[str, list], fps: int) -> float:
    from oxe_pipeline.io import video_codec

    settings = video_codec.VideoSettings()
    t0 = time.perf_counter()
    for role_frames in frames.values():
        video_codec.encode(io.BytesIO(), role_frames, fps, settings)
    return time.perf_counter() - t0


def _ours(path: str, out: str) -> float:
    from oxe_pipeline.lerobot import export

    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    export.export(path, out, export.ExportOptions(progress=False))
    return time.perf_counter() - t0


def run():
    """Yield the benchmark's report lines."""
    path, what = standardized_bridge()
    frames = _decoded_frames(path)
    n = len(frames["primary"])
    out = os.path.join(BENCH_DIR, "bridge_lerobot")
    floors, ours = [], []
    for _ in range(ROUNDS):
        floors.append(_floor(frames, 5))
        ours.append(_ours(path, out))
    floor, mine = statistics.median(floors), statistics.median(ours)
    yield f"  {what}: {n} frames (primary 256x256 + wrist 128x128 each), AV1 crf 30"
    yield (
        f"  export: {n / mine:.0f} frames/s (median of {ROUNDS}, {min(ours):.2f}-{max(ours):.2f} s); "
        f"PyAV alone: {n / floor:.0f} frames/s ({min(floors):.2f}-{max(floors):.2f} s) "
        f"-> export at {floor / mine:.2f}x the floor's speed"
    )
