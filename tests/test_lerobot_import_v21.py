"""LeRobot v2.1 datasets as a source of `oxe convert`: a dataset written by LeRobot 0.3.3's own
writer (codebase_version v2.1: one parquet and one mp4 per camera per episode, meta/episodes.jsonl
and meta/tasks.jsonl; tests/lerobot_writer.py with PYTHONPATH=.venv/lerobot/lerobot03) converts
through a spec file (lerobot-doctor finds no failure in it first); action, state and task equal
what the writer was given, images are within the stated PSNR of the decoded videos (the bounds of
the v3.0 test); `oxe inspect` and `oxe qa` run on it; a damaged copy's error names the dataset,
episode and field."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import yaml
from lerobot_env import doctor, write_with_lerobot
from oxe_cli import oxe
from test_lerobot_export import no_failure, psnr
from test_lerobot_import import (
    MIN_MEAN_PSNR_DB,
    MIN_PSNR_JPEG_DB,
    SAMPLE_SPEC,
    standardized,
    worst_psnr,
)

from oxe_pipeline import convert
from oxe_pipeline.core.errors import SourceError
from oxe_pipeline.io import lerobot_source, video_codec
from oxe_pipeline.lerobot import export_plan
from standardizers.user_spec import standardizer_from_dict

EPISODES, FRAMES = 3, 10
CAMERAS = (("primary", "observation.images.top"), ("wrist", "observation.images.wrist"))


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[str, dict[str, np.ndarray]]:
    """A LeRobot v2.1 dataset by LeRobot 0.3.3's writer (3 episodes of 10 frames) and what went
    in."""
    tmp = str(tmp_path_factory.mktemp("lerobot_v21_written"))
    root = os.path.join(tmp, "lerobot_sample")
    return root, write_with_lerobot(root, tmp, "v2.1", EPISODES, FRAMES, 64)


def video_file(root: str, key: str, ep: int) -> str:
    """Episode ``ep``'s mp4 of camera ``key``, where LeRobot 0.3.3's writer puts it."""
    return os.path.join(root, "videos", "chunk-000", key, f"episode_{ep:06d}.mp4")


def test_v21_dataset_converts_exactly(written, tmp_path):
    root, want = written
    assert sorted(os.listdir(os.path.join(root, "data", "chunk-000"))) == [
        f"episode_{ep:06d}.parquet" for ep in range(EPISODES)
    ]
    report = doctor(root)  # lerobot-doctor, an independent checker: a valid v2 dataset
    assert report["format_version"] == "v2", report["format_version"]
    no_failure(report)
    data = str(tmp_path / "data")
    spec_file = tmp_path / "lerobot_sample.yaml"
    spec_file.write_text(yaml.safe_dump(SAMPLE_SPEC))
    args = ["--src", root, "--out", data, "--spec", str(spec_file), "--keep-image-size"]
    run = oxe("convert", "lerobot_sample", *args)
    assert run.returncode == 0, run.stderr[-3000:]
    target = os.path.join(data, "lerobot_sample", "1.0.0")
    got = standardized(target)
    assert len(got["action"]) == EPISODES
    np.testing.assert_array_equal(np.concatenate(got["action"]), want["action"])
    np.testing.assert_array_equal(np.concatenate(got["proprio"]), want["observation.state"])
    assert got["language"] == [str(t) for t in want["task"]]
    for role, key in CAMERAS:
        decoded = [
            frame
            for ep in range(EPISODES)
            for _, frame in video_codec.decode(video_file(root, key, ep))
        ]
        worst = worst_psnr(got[role], decoded)
        mean = np.mean([psnr(g, w) for g, w in zip(got[role], want[key], strict=True)])
        print(
            f"v2.1 {role}: worst {worst:.1f} dB vs the decoded video, mean {mean:.1f} dB vs given"
        )
        assert worst >= MIN_PSNR_JPEG_DB, (role, worst)
        assert mean >= MIN_MEAN_PSNR_DB, (role, mean)
    assert export_plan.control_fps("lerobot_sample", target) == 10.0
    (layout,) = os.listdir(os.path.join(data, lerobot_source.LAYOUT_DIR))
    source = os.path.join(data, lerobot_source.LAYOUT_DIR, layout, "1.0.0")
    with open(os.path.join(source, lerobot_source.LEROBOT_SOURCE_FILE)) as f:
        assert json.load(f)["codebase_version"] == "v2.1"
    run = oxe("inspect", target)
    assert run.returncode == 0 and "lerobot_sample" in run.stdout, run.stderr[-2000:]
    run = oxe("qa", target, "--no-progress", "--json")
    assert run.returncode == 0, run.stderr[-2000:]


def damage(written, tmp_path, name: str) -> str:
    """A fresh copy of the written dataset, to break."""
    root = str(tmp_path / name)
    shutil.copytree(written[0], root)
    return root


def refused(root: str, out: str, pattern: str) -> None:
    """Converting ``root`` fails with a SourceError matching ``pattern``."""
    std = standardizer_from_dict(SAMPLE_SPEC)
    with pytest.raises(SourceError, match=pattern):
        convert.convert(std, root, out, convert.ConvertOptions(progress=False))


def test_a_damaged_v21_dataset_names_dataset_episode_and_field(written, tmp_path):
    import pyarrow.parquet as pq

    root = damage(written, tmp_path, "state")
    data = os.path.join(root, "data", "chunk-000", "episode_000001.parquet")
    pq.write_table(pq.read_table(data).drop(["observation.state"]), data)
    refused(root, str(tmp_path / "o1"), r"state, episode 1, field 'observation.state': missing")
    root = damage(written, tmp_path, "video")
    os.remove(video_file(root, "observation.images.wrist", 2))
    refused(root, str(tmp_path / "o2"), r"video, episode 2, field 'observation.images.wrist'.*miss")
    root = damage(written, tmp_path, "parquet")
    os.remove(os.path.join(root, "data", "chunk-000", "episode_000000.parquet"))
    refused(root, str(tmp_path / "o3"), r"parquet, episode 0, field 'data': data file .* missing")
    for table, bad_line, said in (
        ("tasks", '{"task_index": 3}', r"line 4, field 'task': missing"),
        ("episodes", "{not json", r"line 4: not JSON"),
    ):
        root = damage(written, tmp_path, table)
        path = os.path.join(root, "meta", f"{table}.jsonl")
        with open(path, "a") as f:
            f.write(bad_line + "\n")
        refused(root, str(tmp_path / f"{table}_bad"), rf"{table}, meta/{table}.jsonl {said}")
        os.remove(path)
        refused(root, str(tmp_path / f"{table}_gone"), rf"{table}: no meta/{table}.jsonl")
    root = damage(written, tmp_path, "template")
    info = os.path.join(root, "meta", "info.json")
    with open(info) as f:
        meta = json.load(f)
    meta["data_path"] = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"  # v3.0's
    with open(info, "w") as f:
        json.dump(meta, f)
    refused(root, str(tmp_path / "o8"), r"template, episode 0, field 'data_path'.*not a v2.1 path")
