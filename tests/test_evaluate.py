"""Offline evaluation scores (octo_train/evaluate.py): normalized action error overall and per
dimension, gripper accuracy, and the mean-action baseline."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from octo_train.evaluate import ACTION_DIMS, evaluate_mean_baseline, score


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 40),
    scale=st.floats(1e-4, 1e3),
    dtype=st.sampled_from([np.float32, np.float64]),
    seed=st.integers(0, 2**16),
)
def test_per_dimension_errors_average_to_the_action_error(n, scale, dtype, seed):
    rng = np.random.default_rng(seed)
    truth = (rng.normal(size=(n, 7)) * scale).astype(dtype)
    pred = (rng.normal(size=(n, 7)) * scale).astype(dtype)
    std = np.full(7, scale)
    s = score(pred, truth, std)
    assert list(s["per_dim"]) == list(ACTION_DIMS)
    assert np.isclose(np.mean(list(s["per_dim"].values())), s["action_mse"], rtol=1e-6)
    assert all(v >= 0 and np.isfinite(v) for v in s["per_dim"].values()) and s["n"] == n


def test_an_error_in_one_dimension_shows_only_there():
    truth = np.zeros((10, 7))
    pred = truth.copy()
    pred[:, 5] = 0.2  # yaw off by twice its standard deviation
    s = score(pred, truth, np.full(7, 0.1))
    assert np.isclose(s["per_dim"]["yaw"], 4.0)
    assert all(s["per_dim"][d] == 0.0 for d in ACTION_DIMS[:5])
    assert np.isclose(s["action_mse"], 4.0 / 6) and s["gripper_accuracy"] == 1.0


def test_the_baseline_weighs_datasets_by_their_evaluated_steps():
    def samples(n, value):
        return [{"action": np.full(7, value)} for _ in range(n)]

    data = {"a": samples(30, 1.0), "b": samples(10, 3.0)}
    mean = {"a": np.zeros(7), "b": np.zeros(7)}
    std = {"a": np.ones(7), "b": np.ones(7)}
    out = evaluate_mean_baseline(data, mean, std)
    assert (
        out["datasets"]["a"]["per_dim"]["x"] == 1.0 and out["datasets"]["b"]["per_dim"]["x"] == 9.0
    )
    assert np.isclose(out["per_dim"]["x"], (30 * 1.0 + 10 * 9.0) / 40)
    assert np.isclose(out["action_mse"], (30 * 1.0 + 10 * 9.0) / 40) and out["n"] == 40
