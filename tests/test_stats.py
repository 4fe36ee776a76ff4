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


def _one_episode(action, proprio=None) -> dict:
    action = np.asarray(action, np.float32)
    proprio = np.zeros((len(action), 0), np.float32) if proprio is None else proprio
    acc = stats.StatsAccumulator()
    acc.add_episode(action, proprio, ["x"] * len(action), True, False)
    st = acc.finalize()
    json.dumps(st, allow_nan=False)  # finite numbers only
    return st


def _assert_well_formed(h, n):
    edges = np.array(h["edges"])
    assert len(edges) == stats.HIST_BINS + 1 and np.all(np.isfinite(edges))
    assert np.all(edges[:-1] < edges[1:]) and sum(h["counts"]) == n


def test_values_a_few_ulps_apart():
    """A constant joint with float noise (issue 13): numpy's float32 bins collapse there, the
    bins are float64 over the true [min, max]."""
    x = np.float32(0.3)
    values = [x, np.nextafter(x, np.float32(1)), x, np.nextafter(np.nextafter(x, 1), 1)]
    st = _one_episode(np.array(values)[:, None])
    h = st["histograms"]["action"][0]
    _assert_well_formed(h, 4)
    assert h["edges"][0] == float(values[0]) and h["edges"][-1] == float(values[3])
    assert h["counts"][0] == 2 and h["counts"][-1] == 1 and sum(h["counts"][1:-1]) == 1
    assert st["action"]["min"] == [float(x)] and st["action"]["q01"][0] >= float(x)


@pytest.mark.parametrize("big", [3.4e38, float(np.finfo(np.float32).max), 1e30])
def test_huge_magnitudes(big):
    """The float32 width -big..big overflows; a constant big has no room for +-0.5."""
    st = _one_episode([[-big, big], [big, big], [0.0, big]])
    h, const = st["histograms"]["action"]
    _assert_well_formed(h, 3)
    _assert_well_formed(const, 3)
    assert h["counts"][0] == 1 and h["counts"][-1] == 1 and h["counts"][15] == 1
    lo, hi = float(np.float32(-big)), float(np.float32(big))
    assert h["edges"][0] == lo and h["edges"][-1] == hi
    assert const["counts"][15] == 3 and const["edges"][0] < hi < const["edges"][-1]
    assert st["action"]["std"][1] == 0.0 and st["zero_variance"]["action"] == [1]
    np.testing.assert_allclose(st["action"]["std"][0], np.std([lo, hi, 0.0]), rtol=1e-12)
    assert lo <= st["action"]["q01"][0] <= st["action"]["q99"][0] <= hi


def test_large_constants_and_integers():
    """Constants whose +-0.5 is under 30 float32 ULPs (2**19 and up), and tiny values."""
    st = _one_episode([[524288.0, 1e-45, 7.0], [524288.0, 0.0, 7.0]])
    for h in st["histograms"]["action"]:
        _assert_well_formed(h, 2)
        assert h["counts"][15] == 2  # the middle bin of the +-0.5 range (0 and 1e-45 too)
    assert st["histograms"]["action"][0]["edges"][0] == 524287.5


def test_ordinary_ranges_are_numpys_own_bins():
    """The range rule leaves ordinary data to np.histogram in float32, bit for bit."""
    x = np.random.default_rng(1).normal(size=500).astype(np.float32) * 3
    counts, edges = np.histogram(x, bins=stats.HIST_BINS, range=(float(x.min()), float(x.max())))
    h = _one_episode(x[:, None])["histograms"]["action"][0]
    assert h == {"edges": edges.tolist(), "counts": counts.tolist()}
    const = _one_episode(np.full((3, 1), 0.25))["histograms"]["action"][0]
    assert const["edges"] == np.linspace(-0.25, 0.75, 31, dtype=np.float32).tolist()


def test_single_step_single_episode_split():
    a, p = np.arange(7, dtype=np.float32)[None] / 10, np.array([[1.5, -2.0]], np.float32)
    st = _one_episode(a, p)
    assert st["num_transitions"] == 1 and st["num_trajectories"] == 1
    for field, x in (("action", a[0]), ("proprio", p[0])):
        for key in ("mean", "min", "max", "q01", "q99"):
            assert st[field][key] == x.astype(np.float64).tolist(), (field, key)
        assert st[field]["std"] == [0.0] * len(x)
    assert st["zero_variance"] == {"action": list(range(7)), "proprio": [0, 1]}
    assert st["episode_length"]["min"] == st["episode_length"]["max"] == 1
    _assert_well_formed(st["episode_length"]["histogram"], 1)
    for h in st["histograms"]["action"] + st["histograms"]["proprio"]:
        _assert_well_formed(h, 1)


def test_all_zero_gripper_and_zero_width_proprio():
    st = _one_episode(np.zeros((5, 7)), np.zeros((5, 0)))
    g = st["gripper"]["6"]
    assert g["closed_share"] == 1.0 and g["open_share"] == 0.0 and g["binary"]
    assert g["histogram"]["counts"] == [5] + [0] * 9
    assert st["proprio"]["mean"] == [] and st["histograms"]["proprio"] == []
    assert st["proprio"]["mask"] == [] and st["zero_variance"]["proprio"] == []


def test_empty_episodes_are_left_out_and_nan_is_refused():
    acc = stats.StatsAccumulator()
    acc.add_episode([], [], [], True, False)  # 0-step episodes, flat and [0, A]
    acc.add_episode(np.zeros((0, 3)), np.zeros((0, 1)), [], True, False)
    assert acc.compact().finalize()["num_transitions"] == 0
    acc.add_episode(np.ones((2, 3)), np.ones((2, 1)), ["a", "b"], True, False)
    assert acc.compact().finalize()["action"]["mean"] == [1.0, 1.0, 1.0]
    with np.errstate(over="ignore"):  # 1e39 is beyond float32: Inf
        acc.add_episode(np.array([[0.0, np.nan, 1e39]]), np.ones((1, 1)), ["a"], True, False)
    with pytest.raises(ValueError, match=r"action has NaN or Inf.*\[1, 2\]"):
        acc.finalize()
