"""Dataset statistics: exact values, the in-pipeline combiner, the content-keyed cache."""

import json
import os
import shutil

import numpy as np
import pytest

from oxe_pipeline import convert, stats
from oxe_pipeline.io import rlds
from oxe_pipeline.synth import samples
from standardizers import registry


def _raw_episodes(path, split):
    src = rlds.open_source(path)
    parser = rlds.EpisodeParser(src.features)
    return [parser.parse(r) for sh in src.shards[split] for r in rlds.read_records(sh.path)]


def test_bridge_statistics_match_numpy_on_the_source(converted_real_bridge, real_bridge):
    """Independent of our reader of converted data: the expected actions are rebuilt from the
    raw source (state deltas, binarized gripper) and their statistics computed with numpy."""
    st, _ = stats.load_statistics(converted_real_bridge)
    actions = []
    for ep in _raw_episodes(real_bridge, "train"):
        state = ep["steps"]["observation/state"].astype(np.float64)
        delta = np.diff(state[:, :6], axis=0)
        delta[:, 3:] = (delta[:, 3:] + np.pi) % (2 * np.pi) - np.pi
        g = ep["steps"]["action"][:, 6].astype(np.float64)
        gripper = np.where(g > 0.95, 1.0, np.where(g < 0.05, 0.0, np.nan))
        for i in range(len(gripper) - 2, -1, -1):  # look-ahead fill of in-between values
            if np.isnan(gripper[i]):
                gripper[i] = gripper[i + 1]
        actions.append(np.concatenate([delta, gripper[:-1, None]], axis=1))
    a = np.concatenate(actions).astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(st["action"]["mean"], a.mean(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["std"], a.std(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["min"], a.min(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["max"], a.max(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["q01"], np.quantile(a, 0.01, axis=0), atol=1e-6)
    assert st["action"]["p01"] == st["action"]["q01"] and st["action"]["p99"] == st["action"]["q99"]
    np.testing.assert_allclose(st["action"]["q99"], np.quantile(a, 0.99, axis=0), atol=1e-6)
    assert st["num_transitions"] == len(a) == 225 and st["num_trajectories"] == 25
    assert st["action"]["mask"] == [True] * 6 + [False]
    assert st["language"]["distinct_instructions"] == 4 and st["language"]["frame_share"] == 1.0
    assert st["cameras"] == {"primary_share": 1.0, "wrist_share": 0.0}
    assert st["gripper"]["6"]["binary"] and st["episode_length"] == {
        **st["episode_length"],
        "min": 9,
        "max": 9,
    }


def test_pipeline_statistics_equal_a_standalone_pass(converted_real_bridge):
    with open(os.path.join(converted_real_bridge, stats.STATS_FILE)) as f:
        written = json.load(f)
    fresh = stats.compute_statistics(converted_real_bridge)
    for field in ("action", "proprio"):
        for key in ("mean", "std", "min", "max", "q01", "q99"):
            np.testing.assert_allclose(written[field][key], fresh[field][key], rtol=0, atol=1e-12)
    assert written["num_transitions"] == fresh["num_transitions"]
    assert written["splits"].keys() == {"train", "val"}


def test_parquet_table(converted_real_bridge):
    import polars as pl

    table = pl.read_parquet(os.path.join(converted_real_bridge, stats.STATS_TABLE))
    assert table.height == 7 + 7
    row = table.filter((pl.col("field") == "action") & (pl.col("dim") == 6)).row(0, named=True)
    assert row["normalized"] is False and row["min"] == 0.0 and row["max"] == 1.0


@pytest.fixture()
def converted_sample(tmp_path, generated_bridge):
    result = convert.convert(
        registry.get("bridge_dataset"),
        generated_bridge,
        str(tmp_path / "std"),
        convert.ConvertOptions(progress=False),
    )
    return result.path


def test_moving_keeps_the_cache(converted_sample, tmp_path):
    first, cached = stats.load_statistics(converted_sample)
    assert cached  # written by the conversion itself
    moved = str(tmp_path / "elsewhere" / "bridge_dataset" / "1.0.0")
    shutil.move(os.path.dirname(converted_sample), os.path.dirname(moved))
    again, cached = stats.load_statistics(moved)
    assert cached and again["fingerprint"] == first["fingerprint"]
    copied = str(tmp_path / "copy")
    shutil.copytree(moved, copied)  # new mtimes: the shards are re-hashed, content is the same
    assert stats.load_statistics(copied)[1]


def test_changed_standardizer_version_invalidates(converted_sample, monkeypatch):
    fp, _ = stats.dataset_fingerprint(converted_sample)
    monkeypatch.setattr(stats.dataset, "current_standardizer_version", lambda name: "9.9.9")
    fp2, _ = stats.dataset_fingerprint(converted_sample)
    assert fp != fp2
    assert stats.load_statistics(converted_sample)[1] is False


def test_changed_shard_invalidates(converted_sample, tmp_path, generated_bridge):
    other_raw = samples.generate_dataset(
        "bridge_dataset", str(tmp_path / "raw2"), episodes={"train": 4, "val": 2}, seed=11
    )
    other = convert.convert(
        registry.get("bridge_dataset"),
        other_raw,
        str(tmp_path / "std2"),
        convert.ConvertOptions(progress=False),
    ).path
    before, _ = stats.load_statistics(converted_sample)
    name = "bridge_dataset-train.tfrecord-00000-of-00001"
    shutil.copy(os.path.join(other, name), os.path.join(converted_sample, name))
    after, cached = stats.load_statistics(converted_sample)
    assert not cached and after["fingerprint"] != before["fingerprint"]
    assert after["action"]["mean"] != before["action"]["mean"]
    assert after["action"]["mean"] == stats.load_statistics(other)[0]["action"]["mean"]


def test_accumulators_merge_like_one():
    rng = np.random.default_rng(0)
    eps = [(rng.normal(size=(n, 7)), rng.normal(size=(n, 3))) for n in (3, 5, 8)]
    one = stats.StatsAccumulator()
    for a, p in eps:
        one.add_episode(a, p, ["x"] * len(a), True, False)
    parts = [stats.StatsAccumulator() for _ in eps]
    for acc, (a, p) in zip(parts, eps, strict=True):
        acc.add_episode(a, p, ["x"] * len(a), True, False)
    merged = parts[0].merge(parts[1]).merge(parts[2])
    assert one.finalize()["action"] == merged.finalize()["action"]


def test_zero_variance_and_empty():
    acc = stats.StatsAccumulator()
    a = np.zeros((4, 7))
    a[:, 0] = [1, 2, 3, 4]
    acc.add_episode(a, np.ones((4, 2)), [""] * 4, False, True)
    st = acc.finalize()
    assert st["zero_variance"]["action"] == [1, 2, 3, 4, 5, 6] and st["zero_variance"][
        "proprio"
    ] == [0, 1]
    assert st["language"]["episode_share"] == 0 and st["cameras"]["wrist_share"] == 1
    assert stats.StatsAccumulator().finalize()["num_transitions"] == 0
