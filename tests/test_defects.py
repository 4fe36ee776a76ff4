"""Planted defects (oxe_pipeline/synth/defects.py, defect_edits.py, defect_stats.py): each kind at
each level plants what it says, from the generated world's own amounts, without reading the
detector; random actions carry nothing a policy could learn from the episode, yet stay within
the world's range."""

import ast
import glob
import os

import numpy as np
import pytest

from oxe_pipeline import convert
from oxe_pipeline.core import files, paths
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import rlds
from oxe_pipeline.synth import defect_edits, defect_stats, defects, samples, scene
from standardizers import registry


def _episodes(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [scene.make_episode(rng, int(rng.integers(18, 27))) for _ in range(n)]


def test_the_generator_reads_nothing_of_the_detector():
    """No module of oxe_pipeline.synth imports oxe_pipeline.stats (the checks, their
    thresholds) or anything that does: the defects are planted blind."""
    for path in glob.glob(os.path.join(paths.REPO_ROOT, "oxe_pipeline", "synth", "*.py")):
        tree = ast.parse(open(path).read())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            for name in names:
                assert not name.startswith(("oxe_pipeline.stats", "oxe_pipeline.convert")), (
                    path,
                    name,
                )


def _plant(kind: str, level: str, ep, *, roles=("primary",), index=5):
    plan = {("train", index): defects.Defect(kind, ("train", 0), level)}
    planter = defects.DefectPlanter(plan, seed=3, roles=roles)
    planter(ep, "train", 0)  # the clean source of a duplicate
    return planter(ep, "train", index)


def _frames(ep, role="primary"):
    frames = scene.render(ep, (32, 32, 3), view="top", tint=(150, 140, 130))
    return frames if ep.edit_frames is None else ep.edit_frames(frames, role)


@pytest.mark.parametrize("level", defects.LEVELS)
def test_each_level_plants_what_it_says(level):
    (ep,) = _episodes(1, seed=4)
    idle = _plant("idle", level, ep)
    held = {"easy": 10, "middle": 4, "hard": 4}[level]
    assert idle.length == ep.length + held
    still = np.linalg.norm(idle.action[:, :3], axis=1)
    if level == "hard":  # trembling: a twentieth of a millimetre, never still
        assert 1e-5 < np.median(np.sort(still)[:held]) < 3e-4
    else:
        assert (still == 0).sum() == held
    assert _plant("short", level, ep).length == {"easy": 1, "middle": 2, "hard": 3}[level]
    out = _plant("outlier_action", level, ep)
    changed = np.argwhere(out.action != ep.action)
    assert len(changed) == 1 and changed[0][1] in (0, 1)
    big = {"easy": 20, "middle": 4, "hard": 2}[level] * scene.MAX_STEP
    assert abs(out.action[tuple(changed[0])]) == pytest.approx(big)
    clip = _plant("clipped", level, ep)
    steps = {"easy": 6, "middle": 4, "hard": 2}[level]
    assert (clip.action[:steps, 2] == defects.CLIP_LIMIT).all() and clip.action[steps, 2] > -0.055
    jump = _plant("action_jump", level, ep)
    ((t, d),) = np.argwhere(jump.action != ep.action)
    assert 1 <= t <= 4 and np.sign(jump.action[t, d]) == -np.sign(ep.action[t, d])
    gripper = _plant("static_gripper", level, ep).action[:, 6]
    assert (gripper == {"easy": 1.0, "middle": 0.0, "hard": 0.5}[level]).all()
    assert (
        _plant("placeholder_instruction", level, ep).instruction in defects.PLACEHOLDER_TEXTS[level]
    )


@pytest.mark.parametrize("level", defects.LEVELS)
def test_camera_and_proprio_levels(level):
    (ep,) = _episodes(1, seed=5)
    clean = _frames(ep)
    blank = _frames(_plant("blank_frames", level, ep))
    rows = np.flatnonzero(np.any(blank != clean, axis=(1, 2, 3)))
    assert 4 <= len(rows) <= 8
    part = blank[rows].astype(np.float64)
    if level == "easy":
        assert (part == 0).all()
    elif level == "middle":  # dark: 3% of the brightness, a level of noise
        assert part.mean() < 0.05 * clean[rows].mean() + 2
    else:  # a tenth of the contrast
        ratio = part.std(axis=(1, 2, 3)) / clean[rows].astype(np.float64).std(axis=(1, 2, 3))
        assert np.allclose(ratio, 0.1, atol=0.02)
    frozen = _frames(_plant("frozen_frames", level, ep))
    rows = np.flatnonzero(np.any(frozen != clean, axis=(1, 2, 3)))
    assert len(rows) >= {"easy": 9, "middle": 3, "hard": 3}[level] - 1
    same = [np.array_equal(frozen[r], frozen[rows[0] - 1]) for r in rows]
    assert all(same) == (level != "hard")  # hard: the stale frame re-encoded (noise)
    stale = _plant("frozen_proprio", level, ep)
    p, q = ep.proprio(), stale.proprio()
    rows = np.flatnonzero(np.any(p != q, axis=1))
    reading = p[rows[0]] if level == "hard" else q[rows[0] - 1]  # hard: re-sent with noise
    assert len(rows) >= 3 and np.allclose(q[rows], reading, atol=1e-3)
    assert (q[rows] == reading).all() == (level != "hard")
    np.testing.assert_array_equal(stale.pose, ep.pose)  # the cameras still see the robot move


@pytest.mark.parametrize("level", defects.LEVELS)
def test_duplicates_exact_re_encoded_or_noised(level):
    (ep,) = _episodes(1, seed=6)
    copy = _plant("duplicate", level, ep)
    assert defects.expected_flags("duplicate", level) == (
        {"duplicate"} if level == "easy" else {"near_duplicate"}
    )
    if level == "easy":
        assert copy is ep
        return
    frames, again = _frames(ep), _frames(copy)
    gap = np.abs(frames.astype(int) - again).mean()
    assert 0.5 < gap < 20  # another encoder: close, never equal
    moved = copy.action[:, :3] - ep.action[:, :3]
    if level == "middle":
        np.testing.assert_allclose(copy.action, np.round(ep.action, 3))
    else:
        assert 0.0005 < moved.std() < 0.002  # a millimetre of sensor noise


def test_a_stuck_sensor_is_in_every_episode_and_the_truth_says_so():
    eps = _episodes(3, seed=7)
    for level, (dim, value, flicker) in defects.STUCK_SENSORS.items():
        planter = defects.DefectPlanter({}, stuck=level)
        for i, ep in enumerate(eps):
            column = planter(ep, "train", i).proprio()[:, dim]
            assert set(np.round(column - value, 12)) <= {0.0, round(flicker, 12)}
        assert planter.dataset_truth == [
            {"flag": "constant_dimension", "field": "proprio", "dims": [dim], "level": level}
        ]


def test_plans_by_level_and_what_survives_a_standardizer():
    plan = defects.plan_defects({"train": 12}, {"idle": 2, "clipped": 2}, seed=1, level="hard")
    assert {d.level for d in plan.values()} == {"hard"} and len(plan) == 4
    with pytest.raises(OxeError, match="unknown defect level 'hardest'"):
        defects.plan_defects({"train": 12}, {"idle": 1}, level="hardest")
    bridge, fractal = registry.get("bridge_dataset"), registry.get("fractal20220817_data")
    assert defects.action_from_state(bridge) and not defects.action_from_state(fractal)
    assert not defects.survives("action_jump", bridge) and defects.survives("idle", bridge)
    assert defects.survives("action_jump", fractal)
    kuka = registry.get("kuka")  # blanks the language, as Octo does
    assert not defects.survives("placeholder_instruction", kuka)
    assert defects.survives("placeholder_instruction", fractal)
    assert defects.ALSO_RIGHT["outlier_action"] == {"action_jump"}


def test_wrong_statistics_files_at_three_levels(tmp_path):
    name = "bridge_dataset"
    src = samples.generate_dataset(name, str(tmp_path / "raw"), episodes={"train": 10}, seed=1)
    options = convert.ConvertOptions(progress=False, image_size=(32, 32), wrist_size=(16, 16))
    path = convert.convert(registry.get(name), src, str(tmp_path / "std"), options).path
    target = os.path.join(path, defect_stats.STATS_FILE)
    good = files.read_json(target)
    for level in defects.LEVELS:
        files.write_json_atomically(target, good)
        truth = defect_stats.plant_statistics_defect(path, level)
        bad = files.read_json(target)
        assert truth == {
            "flag": "statistics_mismatch",
            "field": "statistics",
            "dims": [],
            "level": level,
        }
        assert bad["fingerprint"] == good["fingerprint"] and bad["splits"]["train"] == {
            k: v for k, v in bad.items() if k in bad["splits"]["train"]
        }
        a, b = good["action"], bad["action"]
        if level == "easy":
            np.testing.assert_allclose(b["mean"], np.add(a["mean"], a["std"]))
        elif level == "middle":
            steps = sum(
                len(e["steps"]["action"]) for e in list(rlds.iter_episodes(path, "train"))[:9]
            )
            assert (bad["num_trajectories"], bad["num_transitions"]) == (9, steps)
        else:
            assert b["std"][0] == float(f"{a['std'][0]:.2g}") and b["std"][1:] == a["std"][1:]


def test_random_actions_stay_in_the_worlds_range_and_keep_images_and_gripper_share():
    low, high = scene.action_bounds()
    rng = np.random.default_rng(1)
    for ep in _episodes(20):
        bad = defect_edits.with_random_actions(ep, rng)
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
        [defect_edits.with_random_actions(ep, rng).action[:, :2].mean(axis=0) for ep in eps]
    )
    lo = np.array([ep.action[:, :2].min(axis=0) for ep in eps])
    hi = np.array([ep.action[:, :2].max(axis=0) for ep in eps])
    own_range = lo + rng.uniform(size=lo.shape) * (hi - lo)  # one draw per episode is enough
    for dim in range(2):
        assert abs(np.corrcoef(true[:, dim], noise[:, dim])[0, 1]) < 0.2
        assert np.corrcoef(true[:, dim], own_range[:, dim])[0, 1] > 0.5  # the leak it avoids
