"""Statistics never fail on valid data: property tests over dtypes, ranges and shapes.

Any finite action/proprio values -- constant, a few float32 ULPs apart, huge (+-3.4e38), tiny
(subnormal), integer or boolean -- in any number of episodes of any length give finite,
JSON-serializable statistics whose histograms and quantiles are well formed, that merge like
one accumulator over the union, and that are numpy's own numbers wherever numpy's histogram works.
"""

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from oxe_pipeline import stats
from oxe_pipeline.stats import accumulator

F32_MAX = float(np.finfo(np.float32).max)
DTYPES = ("float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")
KINDS = ("random", "constant", "ulp", "tiny", "huge", "mixed")
SETTINGS = settings(max_examples=120, deadline=None)


@st.composite
def _column(draw, n: int, dtype: str) -> np.ndarray:
    """n values of one dimension, of ``dtype``, in one of the ranges of KINDS."""
    if dtype == "bool":
        return np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool)
    if dtype != "float32" and dtype != "float64":
        info = np.iinfo(dtype)
        if draw(st.booleans()):  # constant
            return np.full(n, draw(st.integers(int(info.min), int(info.max))), dtype)
        ints = st.integers(int(info.min), int(info.max))
        return np.array(draw(st.lists(ints, min_size=n, max_size=n)), dtype)
    kind = draw(st.sampled_from(KINDS))
    f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
    if kind == "random":
        values = draw(st.lists(f32, min_size=n, max_size=n))
    elif kind == "constant":
        values = [draw(f32)] * n
    elif kind == "ulp":  # a constant joint with float noise: a few float32 ULPs apart
        base = np.float32(draw(f32.filter(lambda v: abs(v) < F32_MAX)))
        steps = draw(st.lists(st.integers(0, 3), min_size=n, max_size=n))
        values = [_ulps(base, k) for k in steps]
    elif kind == "tiny":
        tiny_max = float(np.float32(1e-37))
        tiny = st.floats(-tiny_max, tiny_max, width=32, allow_subnormal=True)
        values = draw(st.lists(tiny, min_size=n, max_size=n))
    elif kind == "huge":
        big = float(np.float32(1e30))
        huge = st.floats(big, F32_MAX, width=32) | st.sampled_from([F32_MAX, big])
        signed = st.tuples(huge, st.sampled_from([-1.0, 1.0])).map(lambda t: t[0] * t[1])
        values = draw(st.lists(signed, min_size=n, max_size=n))
    else:  # mixed: the extremes of float32 next to ordinary and subnormal values
        pool = [-F32_MAX, F32_MAX, 0.0, -0.0, 1e-45, -1e-45, 0.5, -7.25, 1e-38]
        values = draw(st.lists(st.sampled_from(pool) | f32, min_size=n, max_size=n))
    return np.array(values, dtype)


def _ulps(base: np.float32, k: int) -> np.float32:
    v = base
    for _ in range(k):
        nxt = np.nextafter(v, np.float32(np.inf))
        v = nxt if np.isfinite(nxt) else v
    return v


@st.composite
def _episodes(draw) -> list[tuple[np.ndarray, np.ndarray]]:
    """1..4 episodes of 1..6 steps: action [T, A] (A 1..8) and proprio [T, P] (P 0..3)."""
    lengths = draw(st.lists(st.integers(1, 6), min_size=1, max_size=4))
    n = sum(lengths)
    a_dims, p_dims = draw(st.integers(1, 8)), draw(st.integers(0, 3))
    dtype = draw(st.sampled_from(DTYPES))
    action = np.stack([draw(_column(n, dtype)) for _ in range(a_dims)], axis=1)
    if p_dims:
        proprio = np.stack([draw(_column(n, dtype)) for _ in range(p_dims)], axis=1)
    else:
        proprio = np.zeros((n, 0), dtype)
    cuts = np.cumsum(lengths)[:-1]
    return list(zip(np.split(action, cuts), np.split(proprio, cuts), strict=True))


def _accumulate(episodes, first: int = 0) -> stats.StatsAccumulator:
    """Episode ``first + i`` gets an instruction and a wrist camera on alternate indices."""
    acc = stats.StatsAccumulator()
    for i, (a, p) in enumerate(episodes, start=first):
        acc.add_episode(a, p, ["pick"] * len(a) if i % 2 else [""] * len(a), True, i % 2 == 0)
    return acc


def _numpy_histogram(x: np.ndarray) -> dict | None:
    """What the statistics wrote before the range rule (np.histogram as is), None where that
    failed or came out malformed."""
    lo, hi = float(np.min(x)), float(np.max(x))
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    with np.errstate(all="ignore"):
        try:
            counts, edges = np.histogram(x, bins=stats.HIST_BINS, range=(lo, hi))
        except (ValueError, IndexError):
            return None
    if counts.sum() != len(x) or not np.all(edges[:-1] < edges[1:]):
        return None
    return {"edges": edges.tolist(), "counts": counts.tolist()}


def _check_histogram(h: dict, x: np.ndarray) -> None:
    edges, counts = np.array(h["edges"]), np.array(h["counts"])
    assert len(edges) == stats.HIST_BINS + 1 and len(counts) == stats.HIST_BINS
    assert np.all(np.isfinite(edges)) and np.all(edges[:-1] < edges[1:])
    assert counts.sum() == len(x) and np.all(counts >= 0)
    x64 = x.astype(np.float64)
    assert edges[0] <= x64.min() and x64.max() <= edges[-1]
    # every value is counted in the bin its edges say (numpy's [a, b) bins, the last [a, b])
    np.testing.assert_array_equal(np.histogram(x64, bins=edges)[0], counts)
    reference = _numpy_histogram(x)
    if reference is not None:  # ordinary data: numpy's own numbers, bit for bit
        assert h == reference


def _check_field(st_field: dict, hists: list, x: np.ndarray) -> None:
    x64 = x.astype(np.float64)
    lo, hi = np.array(st_field["min"]), np.array(st_field["max"])
    np.testing.assert_array_equal(lo, x64.min(0))
    np.testing.assert_array_equal(hi, x64.max(0))
    for key in ("mean", "q01", "q99"):
        v = np.array(st_field[key])
        assert np.all(lo <= v) and np.all(v <= hi), key
    assert np.all(np.array(st_field["q01"]) <= np.array(st_field["q99"]))
    std = np.array(st_field["std"])
    assert np.all(std >= 0) and np.all(np.isfinite(std))
    assert st_field["p01"] == st_field["q01"] and st_field["p99"] == st_field["q99"]
    assert len(hists) == x.shape[1]
    for d, h in enumerate(hists):
        _check_histogram(h, x[:, d])


@SETTINGS
@given(_episodes())
def test_finalize_never_fails_and_stays_well_formed(episodes):
    st_ = _accumulate(episodes).finalize()
    json.dumps(st_, allow_nan=False)  # finite numbers only
    action = np.concatenate([a for a, _ in episodes]).astype(np.float32)
    proprio = np.concatenate([p for _, p in episodes]).astype(np.float32)
    assert st_["num_transitions"] == len(action) and st_["num_trajectories"] == len(episodes)
    _check_field(st_["action"], st_["histograms"]["action"], action)
    _check_field(st_["proprio"], st_["histograms"]["proprio"], proprio)
    lengths = np.array([len(a) for a, _ in episodes], np.float64)
    _check_histogram(st_["episode_length"]["histogram"], lengths)
    for d, g in st_["gripper"].items():
        assert action.shape[1] == 7 and d == "6"
        assert 0 <= g["closed_share"] <= 1 and 0 <= g["open_share"] <= 1
        assert sum(g["histogram"]["counts"]) <= len(action)


@SETTINGS
@given(_episodes(), st.data())
def test_merge_equals_one_accumulator_over_the_union(episodes, data):
    one = _accumulate(episodes).finalize()
    k = data.draw(st.integers(0, len(episodes)), label="split")
    merged = _accumulate(episodes[:k]).merge(_accumulate(episodes[k:], k)).finalize()
    assert merged == one  # same episode order: every number equal
    compacted = _accumulate(episodes).compact().finalize()
    assert compacted == one
    swapped = _accumulate(episodes[k:], k).merge(_accumulate(episodes[:k])).finalize()
    for field in ("action", "proprio"):
        for key in ("min", "max", "q01", "q99"):  # order-free: exactly equal
            assert swapped[field][key] == one[field][key]
        scale = np.maximum(np.abs(one[field]["min"]), np.abs(one[field]["max"]))
        for key in ("mean", "std"):  # summation order moves the last bits (of the largest value)
            diff = np.abs(np.array(swapped[field][key]) - np.array(one[field][key]))
            assert np.all(diff <= 1e-12 * scale), key
    assert swapped["histograms"] == one["histograms"]


@SETTINGS
@given(st.lists(st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=1))
def test_histogram_of_any_float32_values(values):
    x = np.array(values, np.float32)
    _check_histogram(accumulator._histogram(x), x)
