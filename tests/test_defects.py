"""Planted defects (oxe_pipeline/synth/defects.py) that no QA flag can see: random actions must
carry nothing a policy could learn from the episode, yet stay within the world's range."""

import numpy as np

from oxe_pipeline.synth import defects, scene


def _episodes(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [scene.make_episode(rng, int(rng.integers(18, 27))) for _ in range(n)]


def test_random_actions_stay_in_the_worlds_range_and_keep_images_and_gripper_share():
    low, high = scene.action_bounds()
    rng = np.random.default_rng(1)
    for ep in _episodes(20):
        bad = defects.with_random_actions(ep, rng)
        assert bad.action.shape == ep.action.shape
        assert np.all(bad.action[:, :6] >= low) and np.all(bad.action[:, :6] <= high)
        np.testing.assert_array_equal(bad.pose, ep.pose)  # what the cameras show is unchanged
        assert sorted(bad.action[:, 6]) == sorted(ep.action[:, 6])  # shuffled, not changed
        assert np.all(bad.action[:, 3:5] == 0.0)  # roll and pitch never move in this world


def test_random_actions_do_not_follow_the_episodes_direction():
    """Noise over each episode's own range would leak where the block is (an episode moving
    +x would only get +x noise); over the world's range the mean motion is unrelated."""
    rng = np.random.default_rng(2)
    eps = _episodes(300)
    true = np.array([ep.action[:, :2].mean(axis=0) for ep in eps])
    noise = np.array(
        [defects.with_random_actions(ep, rng).action[:, :2].mean(axis=0) for ep in eps]
    )
    lo = np.array([ep.action[:, :2].min(axis=0) for ep in eps])
    hi = np.array([ep.action[:, :2].max(axis=0) for ep in eps])
    own_range = lo + rng.uniform(size=lo.shape) * (hi - lo)  # one draw per episode is enough
    for dim in range(2):
        assert abs(np.corrcoef(true[:, dim], noise[:, dim])[0, 1]) < 0.2
        assert np.corrcoef(true[:, dim], own_range[:, dim])[0, 1] > 0.5  # the leak it avoids
