"""`oxe convert` on the real BridgeData V2 sample and on generated samples."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from oxe_cli import OXE, oxe

from oxe_pipeline import convert
from oxe_pipeline.convert import staging
from oxe_pipeline.core.errors import OutputError, SpecError
from oxe_pipeline.io import rlds
from standardizers import registry

READER = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import tensorflow as tf
    tf.config.set_visible_devices([], "GPU")
    import tensorflow_datasets as tfds
    builder = tfds.builder_from_directory(sys.argv[1])
    out = {}
    for split in builder.info.splits:
        episodes = []
        for ep in builder.as_dataset(split=split):
            steps = list(ep["steps"].as_numpy_iterator())
            meta = {k: v.numpy() for k, v in ep["episode_metadata"].items()}
            episodes.append({
                "source_episode": meta["source_episode"].decode(),
                "has_wrist": bool(meta["has_image_wrist"]),
                "primary": sorted({tuple(s["observation"]["image_primary"].shape) for s in steps}),
                "wrist": sorted({tuple(s["observation"]["image_wrist"].shape) for s in steps}),
                "action_dtype": str(steps[0]["action"].dtype),
                "action": [s["action"].tolist() for s in steps],
                "language": sorted({s["language_instruction"].decode() for s in steps}),
                "is_last": [bool(s["is_last"]) for s in steps],
            })
        out[split] = episodes
    print(json.dumps(out))
    """
)


def _source_episodes(path, split):
    src = rlds.open_source(path)
    parser = rlds.EpisodeParser(src.features)
    return [parser.parse(r) for shard in src.shards[split] for r in rlds.read_records(shard.path)]


def test_plain_tfds_reads_every_converted_bridge_episode(converted_real_bridge, real_bridge):
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
    proc = subprocess.run(
        [sys.executable, "-c", READER, converted_real_bridge],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    assert sorted(data) == ["train", "val"]
    for split, episodes in data.items():
        assert len(episodes) == 25
        source = _source_episodes(real_bridge, split)
        for ep, raw in zip(episodes, source, strict=True):
            assert (
                ep["primary"] == [[256, 256, 3]]
                and ep["wrist"] == [[128, 128, 3]]
                and not ep["has_wrist"]
            )
            assert ep["action_dtype"] == "float32"
            action = np.array(ep["action"])
            assert action.shape == (9, 7)  # 10 raw steps, the last dropped (relabelled from state)
            assert set(np.unique(action[:, 6])) <= {0.0, 1.0}
            assert ep["language"] == sorted(
                {s.decode() for s in raw["steps"]["language_instruction"]}
            )
            meta = raw["episode_metadata"]
            assert (
                ep["source_episode"]
                == f"{meta['episode_metadata/file_path'].decode()}#{meta['episode_metadata/episode_id']}"
            )
            assert ep["is_last"] == [False] * 8 + [True]


def test_bridge_values_are_the_published_convention(converted_real_bridge, real_bridge):
    out = _source_episodes(converted_real_bridge, "train")
    raw = _source_episodes(real_bridge, "train")
    for o, r in zip(out, raw, strict=True):
        state = r["steps"]["observation/state"]
        action = o["steps"]["action"]
        # dims 0-2: achieved translation state[t+1] - state[t]; 3-5: rotation deltas (wrapped)
        np.testing.assert_allclose(action[:, :3], state[1:, :3] - state[:-1, :3], atol=1e-6)
        rot = (state[1:, 3:6] - state[:-1, 3:6] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(action[:, 3:6], rot, atol=1e-5)
        np.testing.assert_allclose(o["steps"]["observation/proprio"], state[:-1], atol=1e-7)
    # Episode 4 of the real sample closes its gripper: raw [1 x8, 0.56, 0.0]. The in-between 0.56
    # at step 8 takes the next decisive value (closed), so standardized step 8 is 0, step 7 is 1.
    raw4 = raw[4]["steps"]["action"][:, 6]
    assert raw4[8] == pytest.approx(0.56, abs=0.01) and raw4[7] == 1.0
    assert out[4]["steps"]["action"][7, 6] == 1.0 and out[4]["steps"]["action"][8, 6] == 0.0


def test_existing_output_refused_then_overwritten(generated_bridge, tmp_path):
    std = registry.get("bridge_dataset")
    opts = convert.ConvertOptions(progress=False)
    first = convert.convert(std, generated_bridge, str(tmp_path), opts)
    with pytest.raises(OutputError, match="already exists.*--overwrite"):
        convert.convert(std, generated_bridge, str(tmp_path), opts)
    again = convert.convert(
        std, generated_bridge, str(tmp_path), convert.ConvertOptions(progress=False, overwrite=True)
    )
    assert again.path == first.path and again.episodes == {"train": 4, "val": 2}
    assert sorted(os.listdir(os.path.dirname(first.path))) == [
        ".1.0.0.lock",
        "1.0.0",
    ]  # nothing half-written left


def test_max_episodes_and_sharding(generated_bridge, tmp_path):
    opts = convert.ConvertOptions(progress=False, max_episodes=3, episodes_per_shard=2)
    result = convert.convert(registry.get("bridge_dataset"), generated_bridge, str(tmp_path), opts)
    assert result.episodes == {"train": 3, "val": 2}
    files = sorted(f for f in os.listdir(result.path) if ".tfrecord-" in f)
    assert files == [
        "bridge_dataset-train.tfrecord-00000-of-00002",
        "bridge_dataset-train.tfrecord-00001-of-00002",
        "bridge_dataset-val.tfrecord-00000-of-00001",
    ]
    ids = [
        e["episode_metadata"]["episode_metadata/source_index"]
        for e in _source_episodes(result.path, "train")
    ]
    assert ids == [0, 1, 2]  # episode order is kept


def test_image_size_options(generated_bridge, tmp_path):
    opts = convert.ConvertOptions(
        progress=False, image_size=(64, 96), wrist_size=(32, 32), max_episodes=1
    )
    result = convert.convert(
        registry.get("bridge_dataset"), generated_bridge, str(tmp_path / "a"), opts
    )
    assert result.layout.image_sizes == {"primary": (64, 96), "wrist": (32, 32)}
    keep = convert.convert(
        registry.get("bridge_dataset"),
        generated_bridge,
        str(tmp_path / "b"),
        convert.ConvertOptions(progress=False, keep_image_size=True, max_episodes=1),
    )
    assert keep.layout.image_sizes["primary"] == (64, 64)  # bridge's raw size, passed through


def test_second_writer_is_refused_naming_the_first(tmp_path):
    lock = staging.paths(str(tmp_path), "bridge_dataset", "1.0.0")["lock"]
    with staging.OutputLock(lock):
        with pytest.raises(OutputError, match=f"pid {os.getpid()}"):
            with staging.OutputLock(lock):
                pass


def test_source_that_does_not_fit_the_standardizer(generated_bridge, copy_of):
    path = copy_of(generated_bridge)
    features = os.path.join(path, "features.json")
    text = open(features).read().replace('"state"', '"joint_state"')
    open(features, "w").write(text)
    with pytest.raises(SpecError, match="steps/observation/state"):
        convert.convert(
            registry.get("bridge_dataset"),
            path,
            os.path.join(path, "..", "out"),
            convert.ConvertOptions(progress=False),
        )


BRIDGE = "bridge_dataset"


def test_beam_options_pass_through_to_the_runner(tmp_path):
    """--direct_running_mode / --direct_num_workers reach Beam: two worker processes write the
    same shards, byte for byte, as the default in-process runner."""
    from oxe_pipeline.synth import samples

    src = samples.generate_dataset(BRIDGE, str(tmp_path / "raw"), episodes={"train": 4})
    outs = {}
    for label, extra in (
        ("default", []),
        ("multi", ["--direct_running_mode=multi_processing", "--direct_num_workers=2"]),
    ):
        out = tmp_path / label
        proc = oxe(
            "convert",
            BRIDGE,
            "--src",
            src,
            "--out",
            str(out),
            "--no-progress",
            "--episodes-per-shard",
            "2",
            *extra,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs[label] = out / BRIDGE / "1.0.0"
    assert "multi_processing" in proc.stderr  # Beam's workers log the options they were given
    shards = sorted(f for f in os.listdir(outs["default"]) if ".tfrecord-" in f)
    assert len(shards) == 2 and shards == sorted(
        f for f in os.listdir(outs["multi"]) if ".tfrecord-" in f
    )
    for name in shards:
        assert (outs["default"] / name).read_bytes() == (outs["multi"] / name).read_bytes(), name


def test_kuka_keeps_successful_grasps_and_counts_the_others(tmp_path):
    """kuka's standardizer keeps the episodes whose `success` is true (Octo's subset); real kuka
    keeps `success` at the top level of the episode, beside `steps`, and so does its sample. The
    others are left out, listed and counted, never dropped in silence; --no-episode-filter keeps
    all."""
    from oxe_pipeline import stats
    from oxe_pipeline.synth import samples

    def failed_grasps(raw, split, index):
        assert "episode_metadata" not in raw and set(raw) == {"steps", "success"}
        raw["success"] = index not in (1, 3)
        return raw

    src = samples.generate_dataset(
        "kuka", str(tmp_path / "raw"), episodes={"train": 5}, mutate=failed_grasps
    )
    base = [*OXE, "convert", "kuka", "--src", src]
    proc = subprocess.run(
        [*base, "--out", str(tmp_path / "out"), "--no-progress"], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "left out 2 episode(s) whose success is false" in proc.stdout
    assert "filtered_episodes.json" in proc.stdout
    path = next(p for p in (tmp_path / "out" / "kuka").iterdir() if not p.name.startswith("."))
    conv = json.load(open(path / "oxe_conversion.json"))
    assert conv["episodes"] == {"train": 3} and conv["num_filtered_by_split"] == {"train": 2}
    listed = json.load(open(path / "filtered_episodes.json"))
    assert listed["field"] == "success" and listed["num_filtered"] == 2
    assert [e.split(" ")[0] for e in listed["episodes"]["train"]] == ["1", "3"]
    st, _ = stats.load_statistics(str(path))
    assert st["num_trajectories"] == 3 and st["num_filtered"] == 2
    kept = [
        rlds.EpisodeParser(rlds.open_source(str(path)).features).parse(r)["episode_metadata"][
            "episode_metadata/source_episode"
        ]
        for r in rlds.read_records(str(next(path.glob("*.tfrecord-*"))))
    ]
    assert [k.decode() for k in kept] == ["train/0", "train/2", "train/4"]
    every = subprocess.run(
        [*base, "--out", str(tmp_path / "all"), "--no-progress", "--no-episode-filter"],
        capture_output=True,
        text=True,
    )
    assert every.returncode == 0, every.stderr[-2000:]
    every_path = next(
        p for p in (tmp_path / "all" / "kuka").iterdir() if not p.name.startswith(".")
    )
    conv = json.load(open(every_path / "oxe_conversion.json"))
    assert conv["episodes"] == {"train": 5} and conv["num_filtered"] == 0
    # a split the filter empties is an error naming it, and nothing is published
    none_left = subprocess.run(
        [*base, "--out", str(tmp_path / "few"), "--no-progress", "--max-episodes", "1"],
        capture_output=True,
        text=True,
    )
    src_one = samples.generate_dataset(
        "kuka",
        str(tmp_path / "raw1"),
        episodes={"train": 2},
        mutate=lambda raw, split, index: {**raw, "success": False},
    )
    empty = oxe(
        "convert", "kuka", "--src", src_one, "--out", str(tmp_path / "empty"), "--no-progress"
    )
    assert none_left.returncode == 0, none_left.stderr[-2000:]  # episode 0 succeeded
    assert empty.returncode == 2 and "split 'train': no episode is left" in empty.stderr
    assert "2 left out by the filter success" in empty.stderr
    assert not [p for p in (tmp_path / "empty" / "kuka").iterdir() if not p.name.startswith(".")]


def test_source_episode_id_in_either_episode_layout(tmp_path):
    """The source's own episode id, wherever the source keeps it: an RLDS-template dataset's
    `episode_metadata/file_path` + `episode_id`, language_table's top-level `episode_id`."""
    from oxe_pipeline.convert.episode import source_episode_id
    from oxe_pipeline.synth import samples

    bridge = samples.raw_episode("bridge_dataset")[0]["episode_metadata"]
    assert source_episode_id(bridge, "train", 0) == (
        "/synthetic/bridge_dataset/train/episode_00000.npy#0"
    )
    assert source_episode_id({}, "val", 3) == "val/3"
    src = samples.generate_dataset(
        "language_table", str(tmp_path / "raw"), episodes={"train": 2}, length=(4, 5)
    )
    raw = _source_episodes(src, "train")
    assert [sorted(r["episode_metadata"]) for r in raw] == [["episode_id"]] * 2  # top-level
    result = convert.convert(
        registry.get("language_table"),
        src,
        str(tmp_path / "std"),
        convert.ConvertOptions(progress=False),
    )
    out = _source_episodes(result.path, "train")
    assert [o["episode_metadata"]["episode_metadata/source_episode"] for o in out] == [b"0", b"1"]
