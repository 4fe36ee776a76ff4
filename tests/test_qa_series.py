"""The dataset-level checks of `oxe qa` (oxe_pipeline/stats/qa_series.py, qa_dataset.py): clipped
and constant dimensions, sudden action jumps, a frozen proprio, statistics that disagree with
the data. As properties over dtypes and ranges (valid data never crashes them; what they find
is what they say), and on small hand-made datasets whose defect is known."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.stats import qa_series as series
from oxe_pipeline.stats.qa_dataset import dataset_pass
from oxe_pipeline.stats.qa_episode import DATASET_FLAGS, FLAGS, EpisodeArrays, EpisodeQA

SETTINGS = settings(max_examples=50, deadline=None)
DTYPES = ("float32", "float64", "float16", "int8", "int32", "uint8", "bool")


@st.composite
def _episodes(draw, width: int = 7, min_t: int = 0):
    """A dataset's per-episode arrays [T_i, width] of one dtype, any range that dtype holds
    (floats: within float32's, as standardized data are stored)."""
    dtype = draw(st.sampled_from(DTYPES))
    if dtype == "bool":
        values = st.booleans()
    elif dtype.startswith("float"):
        big = float(np.finfo(np.float16 if dtype == "float16" else np.float32).max) / 4
        values = st.floats(-big, big, width=min(np.finfo(dtype).bits, 32))
    else:
        info = np.iinfo(dtype)
        values = st.integers(int(info.min), int(info.max))
    out = []
    for _ in range(draw(st.integers(1, 4))):
        t = draw(st.integers(min_t, 12))
        flat = draw(st.lists(values, min_size=t * width, max_size=t * width))
        out.append(np.array(flat, dtype).reshape(t, width))
    return out


def _record(i: int, t: int) -> EpisodeQA:
    return EpisodeQA("train", i, t, set(), [], b"")


def _smooth(rng, n: int, t: int = 20) -> list[np.ndarray]:
    """n episodes of smooth eef actions [t, 7] (the approach of the generated world, noisy)."""
    out = []
    for _ in range(n):
        a = np.zeros((t, 7), np.float32)
        a[:, :3] = rng.uniform(-0.03, 0.03, 3) + rng.normal(0, 0.001, (t, 3))
        a[:, 3:6] = rng.normal(0, 0.002, (t, 3))
        a[t // 2 :, 6] = 1.0
        out.append(a)
    return out


@SETTINGS
@given(_episodes())
def test_constant_and_continuous_dims_over_dtypes(eps):
    values = np.concatenate(eps)
    const = series.constant_dims(values)
    v = values.astype(np.float64)
    for d in const:
        assert np.ptp(v[:, d]) <= checks.CONSTANT_TOL * max(1.0, np.abs(v[:, d]).max())
    cont = series.continuous_dims(values, skip=const)
    assert not set(cont) & set(const)
    assert all(len(np.unique(values[:, d])) >= checks.CLIP_MIN_DISTINCT for d in cont)
    stuck = np.concatenate([values.astype(np.float64), np.full((len(values), 1), 0.3)], axis=1)
    assert (len(values) == 0) or stuck.shape[1] - 1 in series.constant_dims(stuck)


@SETTINGS
@given(_episodes(min_t=1))
def test_clipped_runs_sit_at_a_limit_two_episodes_share(eps):
    dims = list(range(7))
    limits = series.clip_limits(eps, dims)
    for (d, side), value in limits.items():
        column = np.concatenate(eps)[:, d]
        assert value == (column.min() if side == "minimum" else column.max())
    for a in eps:
        for run in series.clipped_runs(a, limits):
            assert run.end - run.start >= checks.CLIP_MIN_RUN
            assert (a[run.start : run.end, run.dim] == a.dtype.type(run.value)).all()


def test_a_limit_held_by_two_episodes_is_clipping_one_held_pose_is_not():
    rng = np.random.default_rng(0)
    eps = _smooth(rng, 8)
    eps[2][3:8, 2] = eps[5][0:4, 2] = -0.06  # two episodes held at the controller's limit
    limits = series.clip_limits(eps, [0, 1, 2])
    assert limits == {(2, "minimum"): pytest.approx(-0.06)}
    assert [(r.start, r.end) for r in series.clipped_runs(eps[2], limits)] == [(3, 8)]
    assert [(r.start, r.end) for r in series.clipped_runs(eps[5], limits)] == [(0, 4)]
    eps[5][0:4, 2] = -0.02
    assert series.clip_limits(eps, [0, 1, 2]) == {}  # one episode's held extreme: no limit
    copy = [*eps, eps[2].copy()]  # nor with an exact copy of it
    assert series.clip_limits(copy, [0, 1, 2]) == {}


@SETTINGS
@given(_episodes(min_t=0))
def test_jumps_over_dtypes(eps):
    motion, grippers, _ = checks.action_dims("eef_delta", 7)
    values = np.concatenate(eps)
    lo, hi = checks.outlier_bounds(values, motion)
    idle = [checks.idle_mask(a, motion, grippers) for a in eps]
    changes = [series.action_changes(a, i, lo, hi) for a, i in zip(eps, idle, strict=True)]
    for a, c in zip(eps, changes, strict=True):
        assert c.shape == (max(len(a) - 1, 0), 7)
    scale = series.change_scale(changes, values, motion)
    assert scale.shape == (7,) and np.isinf(scale[6]) and (scale >= 0).all()
    for c in changes:
        for d, t in series.jump_steps(c, scale):
            assert d in motion and c[t - 1, d] > checks.JUMP_K * scale[d]


def test_a_one_step_glitch_is_a_jump_a_stop_and_an_outlier_are_not():
    rng = np.random.default_rng(1)
    eps = _smooth(rng, 10)
    eps[1][5, 0] = -np.sign(eps[1][5, 0]) * 0.05  # flipped: inside the range
    eps[2][8:, :6] = 0.0  # stops: idle from step 8
    eps[3][4, 1] = 1.0  # far outside: an outlier
    motion, grippers, _ = checks.action_dims("eef_delta", 7)
    lo, hi = checks.outlier_bounds(np.concatenate(eps), motion)
    idle = [checks.idle_mask(a, motion, grippers) for a in eps]
    changes = [series.action_changes(a, i, lo, hi) for a, i in zip(eps, idle, strict=True)]
    scale = series.change_scale(changes, np.concatenate(eps), motion)
    found = {i: series.jump_steps(c, scale) for i, c in enumerate(changes)}
    assert found.pop(1) == [(0, 5), (0, 6)]
    assert not any(found.values()), found


@SETTINGS
@given(_episodes(min_t=0), st.data())
def test_frozen_proprio_runs_repeat_on_the_varying_dims_while_moving(eps, data):
    for p in eps:
        idle = np.array(data.draw(st.lists(st.booleans(), min_size=len(p), max_size=len(p))))
        dims = data.draw(st.lists(st.integers(0, 6), unique=True, max_size=7))
        for s, e in series.frozen_proprio_runs(p, idle, dims):
            assert e - s >= checks.FROZEN_MIN_FRAMES and dims
            assert (p[s:e, dims] == p[s, dims]).all() and not idle[s : e - 1].any()
    held = np.cumsum(np.ones((12, 3)), axis=0)
    held[4:9] = held[4]
    assert series.frozen_proprio_runs(held, np.zeros(12, bool), [0, 1, 2]) == [(4, 9)]
    assert series.frozen_proprio_runs(held, np.ones(12, bool), [0, 1, 2]) == []


def _stats_doc(data):
    """A dataset_statistics.json as stats.dataset writes it, from split -> (actions, proprios)."""
    doc = {"splits": {}, "split_basis": "train"}
    for split, (a, p, n) in data.items():
        doc["splits"][split] = {
            "action": {k: v.tolist() for k, v in series.moments(a).items()},
            "proprio": {k: v.tolist() for k, v in series.moments(p).items()},
            "num_transitions": len(a),
            "num_trajectories": n,
        }
    doc.update(doc["splits"]["train"])
    return doc


@SETTINGS
@given(_episodes(min_t=1), st.floats(-1e3, 1e3), st.sampled_from(["mean", "std", "min", "max"]))
def test_statistics_of_the_data_agree_and_a_changed_one_does_not(eps, shift, key):
    a = np.concatenate(eps).astype(np.float32)
    if not np.isfinite(a.astype(np.float64).std(0)).all():
        return  # beyond what a statistics file can state (the accumulator refuses it too)
    data = {"train": (a, a[:, :3], len(eps)), "val": (a[:2], a[:2, :3], 1)}
    doc = _stats_doc(data)
    assert series.statistics_mismatches(doc, data) == []
    said = np.asarray(doc["splits"]["val"]["action"][key])
    scale = max(float(np.ptp(a[:2, 1].astype(np.float64))), abs(said[1]), checks.STATS_MIN_SCALE)
    doc["splits"]["val"]["action"][key] = [*said[:1], said[1] + shift, *said[2:]]
    found = series.statistics_mismatches(doc, data)
    if abs(shift) > 2 * checks.STATS_RTOL * scale:
        assert [(m["split"], m["field"], m["key"], m["dims"]) for m in found] == [
            ("val", "action", key, [1])
        ]


def test_statistics_of_other_data_stale_counts_missing_splits_and_bad_shapes():
    rng = np.random.default_rng(2)
    a = rng.normal(0, 1, (50, 7)).astype(np.float32)
    data = {"train": (a, a[:, :2], 5)}
    doc = _stats_doc(data)
    doc["num_transitions"] = 40
    doc["splits"]["train"]["proprio"]["mean"] = [0.0]  # wrong shape
    doc["splits"]["test"] = doc["splits"]["train"]
    found = {(m["split"], m["field"], m["key"]) for m in series.statistics_mismatches(doc, data)}
    assert ("top level (train)", "num_transitions", "count") in found
    assert ("train", "proprio", "mean") in found
    assert ("test", "split", "absent") in found
    assert series.statistics_mismatches({"action": "nonsense"}, data)  # no crash, a finding
    assert series.statistics_mismatches({}, {}) == []


@SETTINGS
@given(_episodes(min_t=0), st.booleans(), st.sampled_from([None, {}, {"splits": []}]))
def test_dataset_pass_never_crashes_on_valid_data(eps, with_proprio, stats):
    arrays = [
        EpisodeArrays(a.astype(np.float32), a[:, :3].astype(np.float32) if with_proprio else None)
        for a in eps
    ]
    records = [_record(i, len(a)) for i, a in enumerate(eps)]
    out = dataset_pass("ds", "eef_delta", records, arrays, stats)
    assert set(out) == {"dataset_findings"}
    for f in out["dataset_findings"]:
        assert f["flag"] in DATASET_FLAGS and f["reason"].startswith(f["code"])
        assert "dataset ds" in f["reason"]
    for r in records:
        assert r.flags <= set(FLAGS) and len(r.reasons) >= len(r.flags)
        assert all("dataset ds, episode train/" in text for text in r.reasons)


def test_a_declared_gripper_or_proprio_is_no_finding_and_no_static_gripper():
    rng = np.random.default_rng(3)
    eps = _smooth(rng, 6)
    for a in eps:
        a[:, 6] = 1.0  # Gripper(None, "constant_open")
    arrays = [EpisodeArrays(a, np.zeros((len(a), 1), np.float32)) for a in eps]
    records = [_record(i, len(a)) for i, a in enumerate(eps)]
    out = dataset_pass("ds", "eef_delta", records, arrays)
    assert all("static_gripper" in r.flags for r in records)  # undeclared: every episode
    dims = {(f["field"], tuple(f["dims"])) for f in out["dataset_findings"]}
    assert dims == {("action", (6,)), ("proprio", (0,))}
    records = [_record(i, len(a)) for i, a in enumerate(eps)]
    out = dataset_pass("ds", "eef_delta", records, arrays, declared=["no_gripper", "no_proprio"])
    assert not any(r.flags for r in records) and out["dataset_findings"] == []


def test_static_gripper_waits_for_the_datasets_first_gripper_change():
    rng = np.random.default_rng(4)
    eps = _smooth(rng, 6)  # each closes at step 10
    eps[1][:, 6] = 0.0  # held closed all 20 steps: static
    eps[2] = eps[2][:5]  # ends at step 5, before any episode moves its gripper: not static
    arrays = [EpisodeArrays(a) for a in eps]
    records = [_record(i, len(a)) for i, a in enumerate(eps)]
    dataset_pass("ds", "eef_delta", records, arrays)
    assert [sorted(r.flags) for r in records] == [[], ["static_gripper"], [], [], [], []]
    assert "first change it by step 10" in records[1].reasons[0]


def test_a_gripper_state_at_its_limits_is_not_clipped_a_pose_held_at_one_is():
    """The proprio's gripper column rests fully open or closed by design: with the column named
    (the dataset's motion declaration), holding its maximum is no clipped; a pose dimension held
    at a limit two episodes share still is."""
    rng = np.random.default_rng(5)
    eps = _smooth(rng, 8)
    proprios = []
    for a in eps:
        p = np.cumsum(a[:, :3], axis=0).astype(np.float32)
        start = 1.2 + rng.uniform(0.0, 0.4)  # fully open for a few steps, closing, closed
        opening = np.clip(np.linspace(start, -0.3, len(a)), 0.0, 1.0)
        proprios.append(np.concatenate([p, opening[:, None].astype(np.float32)], axis=1))
    arrays = [EpisodeArrays(a, p) for a, p in zip(eps, proprios, strict=True)]

    def clipped_fields(**kw):
        records = [_record(i, len(a)) for i, a in enumerate(eps)]
        dataset_pass("ds", "eef_delta", records, arrays, **kw)
        return {r.index: r.reasons for r in records}

    undeclared = clipped_fields()
    assert any("observation/proprio[3]" in t for reasons in undeclared.values() for t in reasons)
    declared = clipped_fields(proprio_bounded=[3])
    assert not any("clipped" in t for reasons in declared.values() for t in reasons)
    floor = min(float(p[:, 1].min()) for p in proprios) - 0.05  # a limit two episodes hold
    proprios[2][4:9, 1] = proprios[5][0:5, 1] = floor
    held = clipped_fields(proprio_bounded=[3])
    assert [i for i, reasons in held.items() if any("proprio[1]" in t for t in reasons)] == [2, 5]
