"""The training stream: shares, semantics, determinism, decode-after-shuffle, open files. Resuming
it (the start sample, the saved stream state) is tests/test_stream_state.py."""

import collections

import numpy as np
import pytest

from oxe_pipeline.io import rlds
from oxe_pipeline.stream import Stream, batches, episodes, frames, interleave, manifest, trajectory


@pytest.fixture()
def m(mixed_manifest):
    return manifest.load_manifest(mixed_manifest)


def test_manifest_lists_weights_and_exclusions(m):
    names = [d["name"] for d in m["datasets"]]
    assert names == ["bridge_dataset", "taco_play", "fractal20220817_data"]
    assert [e["name"] for e in m["excluded"]] == ["kuka"] and "not found" in m["excluded"][0][
        "reason"
    ]
    w = {d["name"]: d for d in m["datasets"]}
    sizes = {n: d["transitions"] * d["multiplier"] for n, d in w.items()}
    for n, d in w.items():
        assert d["weight"] == pytest.approx(sizes[n] / sum(sizes.values()))
        assert d["fingerprint"] and d["statistics"]["action"]["mask"][-1] is False
    assert w["taco_play"]["multiplier"] == 2.0


def test_realized_shares_within_one_point_over_20k_frames(m):
    source = interleave.SampleSource(m, manifest.settings_of(m), "train", seed=0)
    counts = collections.Counter(source.next()[0]["dataset"] for _ in range(20_000))
    for i, d in enumerate(m["datasets"]):
        assert abs(counts[i] / 20_000 - d["weight"]) < 0.01, d["name"]
    source.close()


def test_shuffle_buffer_holds_only_encoded_frames(m):
    source = interleave.SampleSource(m, manifest.settings_of(m), "train", seed=0)
    for _ in range(50):
        source.next()
    assert len(source.buffer.items) == 300
    for item in source.buffer.items:
        for role in ("primary", "wrist"):
            for data in item["obs"][role] or []:
                assert data is None or isinstance(data, bytes)
            assert item["goal"][role] is None or isinstance(item["goal"][role], bytes)
    source.close()


def test_each_distinct_image_is_decoded_once_and_only_after_the_shuffle(m, monkeypatch):
    calls = []
    real = frames.decode
    monkeypatch.setattr(frames, "decode", lambda data: calls.append(id(data)) or real(data))
    settings = manifest.settings_of(m)
    source = interleave.SampleSource(m, settings, "train", seed=0)
    frame, seed = source.next()
    assert calls == []  # filling the buffer decoded nothing
    out = batches.allocate_batch(
        settings, 1, m["action_dim"], m["proprio_dim"], settings.action_horizon
    )
    batches.materialize(frame, seed, 0, out, settings, [d["name"] for d in m["datasets"]])
    needed = {
        id(x)
        for r in ("primary", "wrist")
        for x in (frame["obs"][r] or []) + [frame["goal"][r]]
        if x is not None
    }
    assert sorted(calls) == sorted(needed)
    source.close()


def test_batch_layout(m):
    with Stream(m) as s:
        b = next(s)
    assert b["observation/image_primary"].shape == (4, 2, 64, 64, 3)
    assert b["observation/image_wrist"].shape == (4, 2, 32, 32, 3)
    assert b["task/image_primary"].shape == (4, 64, 64, 3)
    assert b["action"].shape == (4, 2, 4, 7) and b["action_pad_mask"].shape == (4, 2, 4, 7)
    assert b["observation/timestep_pad_mask"].shape == (4, 2)
    assert b["observation/image_primary"].dtype == np.uint8
    assert set(b["dataset_name"]) <= {"bridge_dataset", "taco_play", "fractal20220817_data"}
    g = b["action"][..., 6][b["action_pad_mask"][..., 6]]
    assert set(np.unique(g)) <= {0.0, 1.0}  # the gripper is not normalized
    has_task = b["task/pad_mask_dict/image_primary"] | b["task/pad_mask_dict/language_instruction"]
    assert has_task.all()  # never neither


def test_same_seed_same_batches_other_seed_other_batches(m):
    def first(n, **kw):
        with Stream(m, **kw) as s:
            return [next(s) for _ in range(n)]

    a, b, c = first(3), first(3), first(3, seed=1)
    for x, y in zip(a, b, strict=True):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    assert not np.array_equal(a[0]["observation/image_primary"], c[0]["observation/image_primary"])


def test_frames_match_the_episode_and_invert_with_manifest_statistics(m):
    d = m["datasets"][0]
    settings = manifest.settings_of(m)
    index = episodes.EpisodeIndex(d["path"], "train", settings)
    src = episodes.DatasetFrames(index, d, 0, settings, m["action_dim"], m["proprio_dim"], seed=0)
    episode = index.read(0)
    raw = episode["steps"]["action"]
    for f in src.frames_of(episode):
        t = f["t"]
        assert f["goal_index"] >= t
        np.testing.assert_array_equal(f["timestep_pad_mask"], [t >= 1, True])
        chunk = f["action"][-1]  # the current step's chunk
        valid = f["action_pad_mask"][-1][:, 0]
        assert valid.sum() == min(4, len(raw) - t)
        back = trajectory.unnormalize(
            chunk[valid], d["statistics"]["action"], "normal", d["statistics"]["action"]["mask"]
        )
        np.testing.assert_allclose(back, raw[t : t + valid.sum()], atol=1e-5)
    index.close()


def test_validation_part_is_held_out(m, mixed_data_dir):
    settings = manifest.settings_of(m)
    fractal = next(d for d in m["datasets"] if d["name"] == "fractal20220817_data")
    train = episodes.EpisodeIndex(fractal["path"], "train", settings)
    val = episodes.EpisodeIndex(fractal["path"], "val", settings)
    assert (
        len(train) + len(val) == 30 and len(val) >= 1 and not set(train.entries) & set(val.entries)
    )
    bridge = next(d for d in m["datasets"] if d["name"] == "bridge_dataset")
    assert (
        episodes.EpisodeIndex(bridge["path"], "val", settings).split == "val"
    )  # a real val split wins


def test_changed_dataset_is_refused(mixed_manifest, tmp_path):
    import json
    import shutil

    data = json.load(open(mixed_manifest))
    d = data["datasets"][1]
    copy = str(tmp_path / "taco")
    shutil.copytree(d["path"], copy)
    shard = next(f for f in sorted(__import__("os").listdir(copy)) if "tfrecord" in f)
    records = list(rlds.read_records(f"{copy}/{shard}"))
    rlds.write_records_atomically(f"{copy}/{shard}", records[::-1])  # same records, other order
    d["path"] = copy
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(Exception, match="changed since the manifest was built"):
        manifest.load_manifest(str(bad))


def _long_episode(index, length):
    """Episode 0 of ``index`` tiled to ``length`` steps (is_first/is_last kept consistent)."""
    episode = index.read(0)
    steps = episode["steps"]
    n = len(steps["action"])
    take = np.arange(length) % n
    tiled = {
        k: (v[take] if isinstance(v, np.ndarray) else [v[i] for i in take])
        for k, v in steps.items()
    }
    return {"steps": tiled, "episode_metadata": episode["episode_metadata"]}


def _frames_source(m, **overrides):
    d = m["datasets"][0]
    settings = manifest.settings_of(m, **overrides)
    index = episodes.EpisodeIndex(d["path"], "train", settings)
    src = episodes.DatasetFrames(index, d, 0, settings, m["action_dim"], m["proprio_dim"], seed=0)
    return d, index, src


def test_long_episodes_give_at_most_100_frames_per_pass(m):
    _, index, src = _frames_source(m)
    out = src.frames_of(_long_episode(index, 250))
    ts = [f["t"] for f in out]
    assert len(ts) == 100 and ts == sorted(ts) and len(set(ts)) == 100 and max(ts) < 250
    _, index2, src2 = _frames_source(m, max_frames_per_episode=None)
    assert len(src2.frames_of(_long_episode(index2, 250))) == 250
    index.close(), index2.close()


def test_goals_are_uniform_over_the_future_and_last_without_relabelling(m):
    _, index, src = _frames_source(m)
    episode = index.read(0)
    length = len(episode["steps"]["action"])
    offsets = collections.Counter()
    for _ in range(60):
        for f in src.frames_of(episode):
            if f["t"] == 0:
                offsets[f["goal_index"]] += 1
    assert len(offsets) > length // 2  # many different future goals for step 0, not one
    assert max(offsets.values()) < 60 * 0.5
    _, index2, fixed = _frames_source(m, goal_relabeling="none")
    assert {f["goal_index"] for f in fixed.frames_of(index2.read(0))} == {length - 1}
    index.close(), index2.close()


def test_steps_without_text_keep_the_goal_image(m):
    _, index, src = _frames_source(m)
    episode = index.read(0)
    steps = dict(episode["steps"])
    lang = list(steps["language_instruction"])
    lang[1::2] = [b""] * len(lang[1::2])  # every other step has no instruction
    steps["language_instruction"] = np.array(lang, dtype=object)
    for _ in range(20):
        for f in src.frames_of({"steps": steps, "episode_metadata": episode["episode_metadata"]}):
            assert f["use_goal"] or f["use_lang"], f["t"]
            if f["t"] % 2:
                assert f["use_goal"] and not f["use_lang"] and f["language"] == ""
    index.close()


def test_bounds_normalization_inverts_with_q01_q99(m):
    d, index, src = _frames_source(m, normalization="bounds")
    episode = index.read(0)
    raw = episode["steps"]["action"]
    stats = d["statistics"]["action"]
    for f in src.frames_of(episode):
        chunk, valid = f["action"][-1], f["action_pad_mask"][-1][:, 0]
        assert (np.abs(chunk[valid][:, :6]) <= 1.0).all()
        np.testing.assert_array_equal(chunk[valid][:, 6], raw[f["t"] : f["t"] + valid.sum(), 6])
        inside = (raw[f["t"] : f["t"] + valid.sum()] >= np.array(stats["q01"])) & (
            raw[f["t"] : f["t"] + valid.sum()] <= np.array(stats["q99"])
        )
        back = trajectory.unnormalize(chunk[valid], stats, "bounds", stats["mask"])
        np.testing.assert_allclose(
            back[inside], raw[f["t"] : f["t"] + valid.sum()][inside], atol=1e-5
        )
    index.close()


def test_shuffle_buffer_mixes_the_order():
    buf = interleave.ShuffleBuffer(100, np.random.default_rng(0))
    out = [x for i in range(5000) if (x := buf.push_pop(i)) is not None]
    assert len(out) == 4900 and len(set(out)) == 4900  # nothing duplicated or lost
    assert out != sorted(out)
    displacement = np.abs(np.array(out) - np.arange(100, 5000))
    assert displacement.mean() > 50  # frames leave far from where they came in


def test_only_the_primary_camera_is_cropped(m, monkeypatch):
    seen = []
    real = frames.augment_params
    monkeypatch.setattr(
        frames, "augment_params", lambda u, crop=True: seen.append(crop) or real(u, crop=crop)
    )
    settings = manifest.settings_of(m)
    source = interleave.SampleSource(m, settings, "train", seed=0)
    frame, seed = source.next()
    while frame["obs"]["wrist"] is None or frame["goal"]["wrist"] is None:  # taco has a wrist
        frame, seed = source.next()
    out = batches.allocate_batch(
        settings, 1, m["action_dim"], m["proprio_dim"], settings.action_horizon
    )
    batches.materialize(frame, seed, 0, out, settings, [d["name"] for d in m["datasets"]])
    assert seen == [True, True, False, False]  # primary obs + goal crop; wrist obs + goal do not
    source.close()


def test_float_images_are_scaled_to_minus_one_one(m):
    with Stream(m, image_format="float", augment=False) as s:
        b = next(s)
    with Stream(m, augment=False) as s:
        u = next(s)
    img = b["observation/image_primary"]
    assert img.dtype == np.float32 and img.min() >= -1.0 and img.max() <= 1.0
    real = u["observation/pad_mask_dict/image_primary"]
    np.testing.assert_allclose(
        img[real], u["observation/image_primary"][real].astype(np.float32) / 127.5 - 1.0, atol=1e-6
    )


def test_image_sizes_merge_per_camera_and_off_drops_one(mixed_data_dir, tmp_path):
    s = manifest.StreamSettings.from_dict({"image_sizes": {"primary": [64, 64]}})
    assert s.image_sizes == {"primary": (64, 64), "wrist": (128, 128)}  # wrist keeps its default
    s = manifest.StreamSettings.from_dict({"image_sizes": {"wrist": "off"}})
    assert s.image_sizes == {"primary": (256, 256)}
    assert manifest.StreamSettings.from_dict(s.as_dict()).image_sizes == s.image_sizes
    with pytest.raises(Exception, match="takes primary, wrist"):
        manifest.StreamSettings.from_dict({"image_sizes": {"side": [64, 64]}})
    mix = tmp_path / "wrist_only.toml"
    mix.write_text(
        'name = "wrist_only"\n[[datasets]]\nname = "bridge_dataset"\n[[datasets]]\nname = "taco_play"\n'
        '[stream]\nimage_sizes = {primary = "off", wrist = [32, 32]}\n'
    )
    m = manifest.build_manifest(str(mix), mixed_data_dir)
    assert [d["name"] for d in m["datasets"]] == ["taco_play"] and m["datasets"][0]["weight"] == 1.0
    (reason,) = [e["reason"] for e in m["excluded"] if e["name"] == "bridge_dataset"]
    assert "none of its cameras (primary) is streamed" in reason
    # overrides merge per camera too: the manifest's wrist-only choice survives a size change
    assert manifest.settings_of(m, image_sizes={"wrist": [16, 16]}).image_sizes == {
        "wrist": (16, 16)
    }


def _fds_under(path: str) -> int:
    import os

    n = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            n += os.readlink(f"/proc/self/fd/{fd}").startswith(path)
        except OSError:
            pass
    return n


def test_open_files_stay_bounded_with_many_shards(tmp_path):
    import os

    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    src = samples.generate_dataset(
        "bridge_dataset", str(tmp_path / "raw"), episodes={"train": 40}, length=(6, 10)
    )
    opts = convert.ConvertOptions(
        progress=False, image_size=(32, 32), wrist_size=(16, 16), episodes_per_shard=1
    )
    data = str(tmp_path / "std")
    path = convert.convert(registry.get("bridge_dataset"), src, data, opts).path
    assert len([f for f in os.listdir(path) if ".tfrecord-" in f]) == 40
    mix = tmp_path / "one.toml"
    mix.write_text(
        'name = "one"\n[[datasets]]\nname = "bridge_dataset"\n'
        "[stream]\nshuffle_buffer = 50\nbatch_size = 8\n"
        "image_sizes = {primary = [32, 32], wrist = [16, 16]}\n"
    )
    m = manifest.build_manifest(str(mix), data)
    most = 0
    with Stream(m) as s:
        for _ in range(100):  # several epochs over the 38 train episodes (2 held out)
            next(s)
            most = max(most, _fds_under(path))
        assert s.source.files.opened > episodes.OPEN_FILES  # shards were closed and reopened
    assert 0 < most <= episodes.OPEN_FILES
    assert _fds_under(path) == 0  # closing the stream closes them all
