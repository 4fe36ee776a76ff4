"""`oxe export` checked by LeRobot's own reader (LeRobotDataset, lerobot 0.4.4, in its venv)
and by lerobot-doctor: the real Bridge sample as AV1 video, a generated dataset as images
(exact), a three-dataset mixture manifest, and a resume after kill -9."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from lerobot_env import doctor, read_with_lerobot
from oxe_cli import OXE, oxe

from oxe_pipeline import stats
from oxe_pipeline.core import schema
from oxe_pipeline.io import image_codec, rlds
from oxe_pipeline.lerobot import export, export_plan

MIN_PSNR_DB = 35.0  # AV1 at LeRobot's default crf 30 on the real Bridge frames (measured 35.3)
# the generated 64x64 scenes' sharp colour edges lose more to 4:2:0 chroma subsampling than to
# the codec: their worst frame is 27-31 dB at any crf from 16 to 30 (docs/lerobot.md); H.264
# at full colour resolution (yuv444p) keeps them above MIN_PSNR_DB
MIN_PSNR_SYNTHETIC_DB = 26.0  # 4:2:0, measured worst: 27.3 (32x32 wrist), 28.9 (64x64 primary)
FULL_COLOUR = ("--codec", "h264", "--pix-fmt", "yuv444p", "--crf", "14")


def expected_frames(target: str, fps: int | None = None) -> dict[str, list]:
    """What the export should hold, read from the standardized data itself in the export's
    episode order: action, proprio, language and each camera's decoded frames per frame."""
    plan = export_plan.plan(target, fps=fps)
    out: dict[str, list] = {"action": [], "proprio": [], "language": [], "episodes": 0}
    for f in plan.files:
        src = plan.sources[f.source]
        wanted = set(f.indices)
        for i, ep in enumerate(rlds.iter_episodes(src.path, f.split)):
            if i not in wanted:
                continue
            out["episodes"] += 1
            steps = ep["steps"]
            out["action"].append(steps[schema.ACTION_KEY])
            out["proprio"].append(steps[schema.PROPRIO_KEY])
            out["language"] += [schema.as_text(t) for t in steps[schema.LANGUAGE_KEY]]
            for role in plan.cameras:
                frames = [image_codec.decode(x) for x in steps[schema.observation_image_key(role)]]
                out.setdefault(role, []).extend(frames)
    return out


def dataset_in(data_dir: str, name: str) -> str:
    """The standardized dataset ``name`` in a data dir (whatever its version)."""
    (path,) = [p for p in stats.find_datasets(data_dir) if f"/{name}/" in p]
    return path


def padded(chunks: list[np.ndarray], width: int) -> np.ndarray:
    return np.concatenate([np.pad(c, ((0, 0), (0, width - c.shape[1]))) for c in chunks])


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


def check_read_back(
    meta, arrays, want, *, exact_images: bool, min_psnr: float = MIN_PSNR_DB
) -> dict[str, float]:
    """The reader's frames equal the standardized data (images exact or above MIN_PSNR_DB);
    out: the worst PSNR per camera."""
    assert meta["num_episodes"] == want["episodes"]
    assert meta["num_frames"] == len(want["language"])
    width = arrays["action"].shape[1]
    np.testing.assert_array_equal(arrays["action"], padded(want["action"], width))
    width = arrays["observation.state"].shape[1]
    np.testing.assert_array_equal(arrays["observation.state"], padded(want["proprio"], width))
    assert [str(t) for t in arrays["task"]] == want["language"]
    worst = {}
    for role in ("primary", "wrist"):
        got, ref = arrays[f"observation.images.{role}"], want[role]
        assert got.shape == (len(ref), *ref[0].shape)
        if exact_images:
            assert all(np.array_equal(g, r) for g, r in zip(got, ref, strict=True))
        worst[role] = min(psnr(g, r) for g, r in zip(got, ref, strict=True))
        assert worst[role] >= min_psnr, (role, worst[role])
    return worst


def no_failure(report: dict) -> None:
    failed = [c["name"] for c in report["checks"] if c["severity"] == "FAIL"]
    assert report["summary"]["FAIL"] == 0 and not failed, failed


def test_real_bridge_as_video_read_by_lerobot(converted_real_bridge, tmp_path):
    out = str(tmp_path / "bridge_lerobot")
    result = export.export(converted_real_bridge, out, export.ExportOptions(progress=False))
    assert (result.fps, result.video) == (5, "av1")  # Bridge's control rate from the table
    meta, arrays = read_with_lerobot(out, str(tmp_path))
    want = expected_frames(converted_real_bridge)
    check_read_back(meta, arrays, want, exact_images=False)
    info = json.load(open(os.path.join(out, "meta", "info.json")))
    assert info["features"]["action"]["names"][-1] == "gripper"
    assert info["features"]["observation.images.primary"]["info"]["video.codec"] == "av1"
    assert info["splits"] == {"train": "0:25", "val": "25:50"}
    no_failure(doctor(out))


def test_images_are_exact_and_camera_masks_kept(mixed_data_dir, tmp_path):
    target = dataset_in(mixed_data_dir, "taco_play")
    out = str(tmp_path / "taco_images")
    export.export(target, out, export.ExportOptions(images=True, progress=False))
    meta, arrays = read_with_lerobot(out, str(tmp_path))
    want = expected_frames(target)
    check_read_back(meta, arrays, want, exact_images=True)
    stats = json.load(open(os.path.join(out, "meta", "stats.json")))
    for role in ("primary", "wrist"):  # per channel in [0, 1], over every exported frame
        pixels = np.stack(want[role]).reshape(-1, 3).astype(np.float64) / 255.0
        got = stats[f"observation.images.{role}"]
        for name, value in (("mean", pixels.mean(0)), ("std", pixels.std(0))):
            np.testing.assert_allclose(np.ravel(got[name]), value, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(np.ravel(got["min"]), pixels.min(0))
        np.testing.assert_array_equal(np.ravel(got["max"]), pixels.max(0))
        assert got["count"] == [len(want[role])]
    # the camera mask per frame is the episode's has_image flag
    flags = [
        [bool(ep["episode_metadata"][schema.image_flag_path(r)]) for r in ("primary", "wrist")]
        for split in ("train",)
        for ep in rlds.iter_episodes(target, split)
        for _ in range(len(ep["steps"]["action"]))
    ]
    np.testing.assert_array_equal(arrays["observation.camera_present"], np.asarray(flags, float))


def test_mixture_manifest_exported_with_sources_and_weights(mixed_manifest, tmp_path):
    out = str(tmp_path / "mix_lerobot")
    args = ("--out", out, "--fps", "10", *FULL_COLOUR, "--json", "--no-progress")
    run = oxe("export", mixed_manifest, *args)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    manifest = json.load(open(mixed_manifest))
    assert result["sources"] == [d["name"] for d in manifest["datasets"]]
    meta, arrays = read_with_lerobot(out, str(tmp_path))
    want = expected_frames(mixed_manifest, fps=10)
    worst = check_read_back(meta, arrays, want, exact_images=False)
    print("mixture export, worst PSNR per camera:", worst)
    record = json.load(open(os.path.join(out, "meta", "oxe_export.json")))
    assert {s["name"]: s["weight"] for s in record["sources"]} == {
        d["name"]: d["weight"] for d in manifest["datasets"]
    }
    import pyarrow.parquet as pq

    episodes = pq.read_table(os.path.join(out, "meta/episodes/chunk-000/file-000.parquet"))
    counts = {}
    for name in episodes.column("oxe/source_dataset").to_pylist():
        counts[name] = counts.get(name, 0) + 1
    assert counts == {d["name"]: sum(d["splits"].values()) for d in manifest["datasets"]}
    no_failure(doctor(out))


def test_fps_must_be_known_or_given(mixed_manifest, tmp_path):
    run = oxe("export", mixed_manifest, "--out", str(tmp_path / "x"))
    assert run.returncode == 2
    assert "different rates" in run.stderr and "bridge_dataset 5 Hz" in run.stderr


def test_export_resumes_after_kill(mixed_data_dir, tmp_path):
    """kill -9 once the first file is done; the rerun keeps it and the result is the same as
    an export that was never interrupted."""
    target = dataset_in(mixed_data_dir, "bridge_dataset")
    out = str(tmp_path / "killed")
    args = [*OXE, "export", target, "--out", out, "--episodes-per-file", "2", "--no-progress"]
    args += ["--images"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    work = os.path.join(tmp_path, ".killed.incomplete", ".work")
    marker = os.path.join(work, "file-000000.done.json")
    try:
        while not os.path.exists(marker):
            assert proc.poll() is None, "the export ended before it could be killed"
            os.sched_yield()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert not os.path.exists(out)
    run = oxe("export", target, "--out", out, "--episodes-per-file", "2", "--images", "--json")
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["resumed_files"] >= 1
    clean = str(tmp_path / "clean")
    export.export(
        target, clean, export.ExportOptions(images=True, episodes_per_file=2, progress=False)
    )
    for rel in ("data/chunk-000/file-000.parquet", "data/chunk-000/file-003.parquet"):
        with open(os.path.join(out, rel), "rb") as a, open(os.path.join(clean, rel), "rb") as b:
            assert a.read() == b.read(), rel


@pytest.mark.skipif(sys.platform != "linux", reason="the LeRobot venv is built for Linux")
def test_h264_is_lerobot_readable(mixed_data_dir, tmp_path):
    target = dataset_in(mixed_data_dir, "fractal20220817_data")
    out = str(tmp_path / "fractal_h264")
    export.export(target, out, export.ExportOptions(codec="h264", progress=False))
    meta, arrays = read_with_lerobot(out, str(tmp_path))
    want = expected_frames(target)
    check_read_back(meta, arrays, want, exact_images=False, min_psnr=MIN_PSNR_SYNTHETIC_DB)


def test_av1_has_no_full_colour_option(mixed_manifest, tmp_path):
    run = oxe("export", mixed_manifest, "--out", str(tmp_path / "x"), "--pix-fmt", "yuv444p")
    assert run.returncode != 0
    assert "av1 video takes pixel format yuv420p, not 'yuv444p'" in run.stderr
    assert not os.path.exists(tmp_path / "x")
