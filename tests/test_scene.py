"""The demo world (synth/scene.py): where the end effector starts, how it turns, what the
lighting tells, over many seeds."""

import numpy as np
import pytest

from oxe_pipeline.synth import scene


@pytest.mark.parametrize("seed", range(25))
def test_the_gripper_starts_in_the_middle_and_arrives_turned_to_a_block_pointing_at_the_base(
    seed,
):
    rng = np.random.default_rng(seed)
    ep = scene.make_episode(rng, int(rng.integers(18, 27)))
    assert np.all(np.abs(ep.pose[0, :2]) <= scene.START_JITTER)
    _, xy, yaw = ep.blocks[ep.target]
    assert yaw == pytest.approx(np.arctan2(xy[1], xy[0] - scene.BASE_X))
    grasp = int(np.argmax(ep.action[:, 6] < 0.5))  # the first closing command
    assert ep.action[grasp:-1, 5] == pytest.approx(0.0)  # no turn after the grasp
    # arrived turned: the yaw left is the share of the way left when it grasps (< 4 cm)
    assert ep.pose[grasp, 5] == pytest.approx(yaw, abs=0.15 * abs(yaw) + 0.01)
    assert abs(ep.pose[grasp, 5] - yaw) < abs(yaw) / 2
    # while the translation runs at full speed, the turn per step is constant too
    full = np.where(np.linalg.norm(ep.action[:grasp, :3], axis=1) > scene.MAX_STEP * 0.999)[0]
    if len(full) > 1:
        assert np.ptp(ep.action[full, 5]) < 0.01
    lo, hi = scene.action_bounds()
    assert np.all(ep.action[:, :6] >= lo - 0.005) and np.all(ep.action[:, :6] <= hi + 0.005)


def test_the_lighting_tells_left_from_right_and_top_from_bottom():
    ep = scene.make_episode(np.random.default_rng(0), 5)
    frame = scene.render(ep, (64, 64, 3), view="top", tint=(120, 120, 120))[0].astype(float)
    left, right = frame[:, :8].mean(axis=(0, 1)), frame[:, -8:].mean(axis=(0, 1))
    top, bottom = frame[:8].mean(), frame[-8:].mean()
    assert right[0] - left[0] > 30 and left[2] - right[2] > 30  # warmer along x
    assert bottom > top  # brighter along y
