"""The trajectory-level transforms, on their own."""

import numpy as np
import pytest

from oxe_pipeline.stream import trajectory as tr

STATS = {
    "mean": [0.1, -0.2, 0.5],
    "std": [2.0, 0.5, 1.0],
    "q01": [-1.0, -1.0, 0.0],
    "q99": [1.0, 2.0, 1.0],
}


def test_normalize_inverts_and_leaves_masked_dims():
    x = np.array([[0.3, 0.1, 1.0], [-0.7, 0.4, 0.0]], np.float32)
    mask = [True, True, False]
    for mode in ("normal", "bounds"):
        y = tr.normalize(x, STATS, mode, mask)
        np.testing.assert_array_equal(y[:, 2], x[:, 2])  # the gripper is never normalized
        np.testing.assert_allclose(tr.unnormalize(y, STATS, mode, mask), x, atol=1e-6)
    np.testing.assert_allclose(
        tr.normalize(x, STATS, "normal", mask)[:, 0], (x[:, 0] - 0.1) / 2.0, atol=1e-6
    )
    assert tr.normalize(np.array([[5.0, 5.0, 5.0]]), STATS, "bounds")[0, 0] == 1.0  # clipped
    with pytest.raises(ValueError):
        tr.normalize(x, STATS, "minmax")


def test_goals_are_in_the_future():
    rng = np.random.default_rng(0)
    for length in (1, 2, 7, 50):
        g = tr.uniform_goal_indices(length, rng)
        t = np.arange(length)
        assert (g >= t).all() and (g <= length - 1).all()
    g = np.stack([tr.uniform_goal_indices(10, rng) for _ in range(2000)])
    assert set(np.unique(g[:, 0])) == set(range(10))  # uniform over every future step


def test_task_choice_never_neither():
    rng = np.random.default_rng(0)
    goal, lang = tr.task_choice(1000, True, rng)
    assert (goal | lang).all() and 0.4 < goal.mean() < 0.6 and not (goal & lang).any()
    goal, lang = tr.task_choice(10, False, rng)
    assert goal.all() and not lang.any()
    per_step = np.arange(1000) % 2 == 0  # odd steps carry no instruction
    goal, lang = tr.task_choice(1000, per_step, rng)
    assert (goal | lang).all() and goal[1::2].all() and not lang[1::2].any()
    assert 0.4 < lang[::2].mean() < 0.6


def test_history_pad_mask_false_exactly_before_start():
    idx, pad = tr.history_indices(5, 3)
    np.testing.assert_array_equal(idx[0], [0, 0, 0])
    np.testing.assert_array_equal(pad[0], [False, False, True])
    np.testing.assert_array_equal(pad[1], [False, True, True])
    np.testing.assert_array_equal(idx[4], [2, 3, 4])
    assert pad[2:].all()


def test_action_chunks_padded_and_masked_at_the_end():
    action = np.arange(5 * 2, dtype=np.float32).reshape(5, 2)
    hist, _ = tr.history_indices(5, 2)
    chunks, mask = tr.action_chunks(action, hist, 3)
    assert chunks.shape == (5, 2, 3, 2)
    np.testing.assert_array_equal(
        chunks[4, 1], [[8, 9], [0, 0], [0, 0]]
    )  # last step: one real action
    np.testing.assert_array_equal(mask[4, 1, :, 0], [True, False, False])
    np.testing.assert_array_equal(chunks[1, 1], action[1:4])
    assert mask[:3, 1].all()


def test_subsample_caps_and_keeps_order():
    rng = np.random.default_rng(0)
    idx = tr.subsample_steps(500, 100, rng)
    assert len(idx) == 100 and len(set(idx)) == 100 and (np.diff(idx) > 0).all()
    np.testing.assert_array_equal(tr.subsample_steps(30, 100, rng), np.arange(30))
