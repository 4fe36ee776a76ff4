"""LeRobot datasets as a source of `oxe convert`: a LeRobotDataset v3.0 written by LeRobot's own
writer (lerobot 0.4.4 in its venv, tests/lerobot_writer.py) converts through a spec file, then
joins a mixture with an OXE dataset for `oxe inspect`, `oxe qa`, `oxe mix build` and 3 `oxe
train` steps; a standardized dataset exported with `oxe export` and imported back equals the
original (actions, state and language exact, images within the video codec's PSNR); a damaged
dataset's error names the dataset, episode and field; a hub dataset in the local cache converts
by its repo id."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import yaml
from lerobot_env import HERE, OFFLINE, lerobot_python
from oxe_cli import oxe
from test_lerobot_export import MIN_PSNR_DB, psnr

from oxe_pipeline import convert
from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import SourceError
from oxe_pipeline.io import image_codec, lerobot_source, rlds, video_codec
from oxe_pipeline.lerobot import export, export_plan
from standardizers import registry
from standardizers.user_spec import standardizer_from_dict

# the import's own loss: the standard schema's JPEG of the frames LeRobot's video decodes to
# (measured worst: 37.5 dB on the 64x64 camera, 30.3 dB on the 32x32 one, whose sharp colour
# square loses most to JPEG's 4:2:0 chroma)
MIN_PSNR_JPEG_DB = 28.0
# against the frames LeRobot's writer was given (its AV1 at crf 30, then the JPEG), the mean
# per camera (measured: 36.7 and 32.0 dB; the worst frames 29.2 and 25.9 dB)
MIN_MEAN_PSNR_DB = 30.0


def spec(name: str, primary: str, wrist: str) -> dict:
    """A spec file's table for a LeRobot dataset (eef_delta action, gripper 0/1, 1 open)."""
    return {
        "name": name,
        "version": "1.0.0",
        "proprio": "observation.state",
        "language": "task",
        "cameras": {"primary": primary, "wrist": wrist},
        "action": {
            "translation": "action[0:3]",
            "rotation": "action[3:6]",
            "gripper": {"source": "action[6]", "rule": "as_is"},
        },
    }


SAMPLE_SPEC = spec("lerobot_sample", "observation.images.top", "observation.images.wrist")


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[str, dict[str, np.ndarray]]:
    """A LeRobot v3.0 dataset by LeRobot's writer (3 episodes of 10 frames) and what went in."""
    tmp = str(tmp_path_factory.mktemp("lerobot_written"))
    root, out = os.path.join(tmp, "lerobot_sample"), os.path.join(tmp, "written.npz")
    script = os.path.join(HERE, "lerobot_writer.py")
    run = subprocess.run(
        [lerobot_python(), script, root, out, "3", "10", "64"],
        capture_output=True,
        text=True,
        env=OFFLINE,
        cwd=tmp,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    with np.load(out) as data:
        return root, {k: data[k] for k in data.files}


def standardized(path: str) -> dict[str, list]:
    """Action, proprio, language and decoded frames per camera of every split, in order."""
    out: dict[str, list] = {}
    for split in rlds.open_source(path).splits:
        for ep in rlds.iter_episodes(path, split):
            steps = ep["steps"]
            out.setdefault("action", []).append(steps[schema.ACTION_KEY])
            out.setdefault("proprio", []).append(steps[schema.PROPRIO_KEY])
            out.setdefault("language", []).extend(
                schema.as_text(t) for t in steps[schema.LANGUAGE_KEY]
            )
            for role in ("primary", "wrist"):
                frames = steps[schema.observation_image_key(role)]
                out.setdefault(role, []).extend(image_codec.decode(x) for x in frames)
    return out


def worst_psnr(got: list[np.ndarray], want) -> float:
    assert len(got) == len(want)
    return min(psnr(g, w) for g, w in zip(got, want, strict=True))


def test_lerobot_dataset_converts_and_trains_beside_oxe(written, generated_bridge, tmp_path):
    root, want = written
    data = str(tmp_path / "data")
    spec_file = tmp_path / "lerobot_sample.yaml"  # the same keys as a TOML spec file
    spec_file.write_text(yaml.safe_dump(SAMPLE_SPEC))
    args = ["--src", root, "--out", data, "--spec", str(spec_file), "--keep-image-size"]
    run = oxe("convert", "lerobot_sample", *args)
    assert run.returncode == 0, run.stderr[-3000:]
    (target,) = [os.path.join(data, "lerobot_sample", "1.0.0")]
    got = standardized(target)
    np.testing.assert_array_equal(np.concatenate(got["action"]), want["action"])
    np.testing.assert_array_equal(np.concatenate(got["proprio"]), want["observation.state"])
    assert got["language"] == [str(t) for t in want["task"]]
    for role, key in (("primary", "observation.images.top"), ("wrist", "observation.images.wrist")):
        video = os.path.join(root, "videos", key, "chunk-000", "file-000.mp4")
        decoded = [frame for _, frame in video_codec.decode(video)]
        assert worst_psnr(got[role], decoded) >= MIN_PSNR_JPEG_DB, role
        mean = np.mean([psnr(g, w) for g, w in zip(got[role], want[key], strict=True)])
        assert mean >= MIN_MEAN_PSNR_DB, (role, mean)
    # the dataset's own rate, recorded beside the laid-out source, is what an export uses
    assert export_plan.control_fps("lerobot_sample", target) == 10.0
    run = oxe("inspect", target)
    assert run.returncode == 0 and "lerobot_sample" in run.stdout, run.stderr[-2000:]
    run = oxe("qa", target, "--no-progress", "--json")
    assert run.returncode == 0, run.stderr[-2000:]
    opts = convert.ConvertOptions(progress=False, image_size=(64, 64), wrist_size=(32, 32))
    convert.convert(registry.get("bridge_dataset"), generated_bridge, data, opts)
    mix = tmp_path / "mix.toml"
    mix.write_text(
        'name = "lerobot_and_oxe"\n[[datasets]]\nname = "lerobot_sample"\n'
        '[[datasets]]\nname = "bridge_dataset"\n'
        "[stream]\nbatch_size = 2\nimage_sizes = {primary = [64, 64], wrist = [32, 32]}\n"
    )
    manifest = str(tmp_path / "manifest.json")
    run = oxe("mix", "build", str(mix), "--data-dir", data, "--out", manifest)
    assert run.returncode == 0, run.stderr[-2000:]
    names = [d["name"] for d in json.load(open(manifest))["datasets"]]
    assert sorted(names) == ["bridge_dataset", "lerobot_sample"]
    out = tmp_path / "run"
    args = ["--config", "dummy", "--steps", "3", "--batch-size", "2", "--warmup", "1"]
    args += ["--eval-every", "100", "--checkpoint-every", "3", "--text-encoder", "hash"]
    run = oxe("train", manifest, "--out", str(out), *args)
    assert run.returncode == 0, run.stderr[-3000:]
    assert sorted(os.listdir(out / "checkpoints")) == ["3"]
    assert "lerobot_sample" in json.load(open(out / "run.json"))["statistics"]


def test_export_then_import_equals_the_original(generated_bridge, tmp_path):
    opts = convert.ConvertOptions(progress=False, image_size=(64, 64), wrist_size=(32, 32))
    original = convert.convert(
        registry.get("bridge_dataset"), generated_bridge, str(tmp_path / "a"), opts
    ).path
    exported = str(tmp_path / "bridge_lerobot")
    full_colour = export.ExportOptions(codec="h264", pix_fmt="yuv444p", crf=14, progress=False)
    export.export(original, exported, full_colour)
    std = standardizer_from_dict(
        spec("bridge_reimport", "observation.images.primary", "observation.images.wrist")
    )
    back = convert.convert(
        std,
        exported,
        str(tmp_path / "b"),
        convert.ConvertOptions(progress=False, keep_image_size=True),
    ).path
    a, b = standardized(original), standardized(back)
    assert len(a["action"]) == len(b["action"])  # episodes, every split
    for x, y in zip(a["action"] + a["proprio"], b["action"] + b["proprio"], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a["language"] == b["language"]
    worst = {role: worst_psnr(b[role], a[role]) for role in ("primary", "wrist")}
    print("export then import, worst PSNR per camera:", worst)
    assert min(worst.values()) >= MIN_PSNR_DB, worst
    assert rlds.open_source(back).splits == rlds.open_source(original).splits


def test_a_damaged_dataset_names_dataset_episode_and_field(written, tmp_path):
    root = str(tmp_path / "damaged")
    shutil.copytree(written[0], root)
    import pyarrow.parquet as pq

    data = os.path.join(root, "data", "chunk-000", "file-000.parquet")
    pq.write_table(pq.read_table(data).drop(["observation.state"]), data)
    std = standardizer_from_dict(SAMPLE_SPEC)
    opts = convert.ConvertOptions(progress=False)
    with pytest.raises(SourceError, match=r"damaged, episode 0, field 'observation.state'"):
        convert.convert(std, root, str(tmp_path / "out"), opts)
    shutil.copytree(written[0], root, dirs_exist_ok=True)
    os.remove(os.path.join(root, "videos", "observation.images.wrist", "chunk-000", "file-000.mp4"))
    with pytest.raises(SourceError, match=r"episode 0, field 'observation.images.wrist'.*missing"):
        convert.convert(std, root, str(tmp_path / "out2"), opts)
    shutil.rmtree(os.path.join(root, "meta", "episodes"))
    with pytest.raises(SourceError, match=r"damaged: no meta/episodes/"):
        convert.convert(std, root, str(tmp_path / "out3"), opts)
    info = os.path.join(root, "meta", "info.json")
    json.dump({**json.load(open(info)), "codebase_version": "v1.6"}, open(info, "w"))
    with pytest.raises(SourceError, match=r"damaged: codebase_version 'v1.6' is not supported"):
        convert.convert(std, root, str(tmp_path / "out4"), opts)


def test_hub_dataset_in_the_local_cache_converts_by_repo_id(written, tmp_path, monkeypatch):
    cache = tmp_path / "hub"
    snap = cache / "datasets--local--lerobot_sample" / "snapshots" / "0123abcd"
    shutil.copytree(written[0], snap)
    (cache / "datasets--local--lerobot_sample" / "refs").mkdir()
    (cache / "datasets--local--lerobot_sample" / "refs" / "main").write_text("0123abcd")
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    assert lerobot_source.resolve("local/lerobot_sample") == str(snap)
    assert lerobot_source.resolve("local/not_cached") is None
    std = standardizer_from_dict(SAMPLE_SPEC)
    result = convert.convert(
        std, "local/lerobot_sample", str(tmp_path / "out"), convert.ConvertOptions(progress=False)
    )
    assert result.episodes == {"train": 3} and result.steps == {"train": 30}


def test_a_dataset_on_a_bucket_converts_into_a_bucket(written, tmp_path):
    """Source and data dir on an S3 server (moto, on 127.0.0.1): every file read and the layout
    written through core/files; the result equals the local conversion's episodes."""
    from storage_servers import environment, make_bucket, s3_server, upload_tree

    std = standardizer_from_dict(SAMPLE_SPEC)
    opts = convert.ConvertOptions(progress=False, keep_image_size=True)
    local = convert.convert(std, written[0], str(tmp_path / "local"), opts).path
    with s3_server() as env, environment(env):
        make_bucket("s3://lerobot-src")
        make_bucket("s3://lerobot-data")
        upload_tree(written[0], "s3://lerobot-src/lerobot_sample")
        remote = convert.convert(std, "s3://lerobot-src/lerobot_sample", "s3://lerobot-data", opts)
        a, b = standardized(local), standardized(remote.path)
    for key in ("action", "proprio"):
        np.testing.assert_array_equal(np.concatenate(a[key]), np.concatenate(b[key]))
    assert a["language"] == b["language"]
    for role in ("primary", "wrist"):
        assert all(np.array_equal(x, y) for x, y in zip(a[role], b[role], strict=True)), role
