"""Every built-in standardizer against hand-written raw values in its dataset's own convention.

The raw conventions below are written from shared/reference/oxe_standardization_facts.md (and
the sources named in each standardizer), independently of the standardizer code: if a
standardizer used the wrong field, column or gripper rule, its row here would fail.
"""

import numpy as np
import pytest

from oxe_pipeline.io import catalog
from oxe_pipeline.synth import samples
from standardizers import registry
from standardizers.spec import Standardizer

T = 12
# absolute gripper over 12 steps: open, closes at step 3, opens again at step 8
EXPECTED = np.array([1, 1, 1, 0, 0, 0, 0, 0, 1, 1, 1, 1], float)
REL = [0, 0, 0, 1, 0, 0, 0, 0, -1, 0, 0, 0]  # relative command: +1 close, -1 open, 0 no change
BRIDGE = [1.0, 0.99, 0.97, 0.5, 0.02, 0.0, 0.01, 0.0, 0.7, 0.98, 1.0, 1.0]  # continuous, 1 open
PM_OPEN = [1, 1, 1, -1, -1, -1, -1, -1, 1, 1, 1, 1]  # +1 open, -1 closed
PM_CLOSED = [-1, -1, -1, 1, 1, 1, 1, 1, -1, -1, -1, -1]  # +1 closed, -1 open
ONE_CLOSED = [0, 0, 0, 1, 1, 1, 1, 1, 0, 0, 0, 0]  # 1 closed, 0 open
ONE_OPEN = list(EXPECTED)  # already absolute, 1 open
BOOL_OPEN = [bool(v) for v in EXPECTED]

# dataset -> (raw field, column, raw sequence) or "closed"/"open" for datasets with no gripper signal
GRIPPER = {
    "fractal20220817_data": ("action/gripper_closedness_action", 0, REL),
    "kuka": ("action/gripper_closedness_action", 0, REL),
    "bridge_dataset": ("action", 6, BRIDGE),
    "taco_play": ("action/rel_actions_world", 6, PM_OPEN),
    "jaco_play": ("action/gripper_closedness_action", 0, REL),
    "berkeley_cable_routing": "closed",
    "roboturk": ("action/gripper_closedness_action", 0, PM_CLOSED),
    "nyu_door_opening_surprising_effectiveness": ("action/gripper_closedness_action", 0, REL),
    "viola": ("action/gripper_closedness_action", 0, PM_CLOSED),
    "berkeley_autolab_ur5": ("action/gripper_closedness_action", 0, REL),
    "toto": ("action/open_gripper", 0, BOOL_OPEN),
    "language_table": "open",
    "stanford_hydra_dataset_converted_externally_to_rlds": ("action", 6, ONE_CLOSED),
    "austin_buds_dataset_converted_externally_to_rlds": ("action", 6, PM_CLOSED),
    "nyu_franka_play_dataset_converted_externally_to_rlds": ("action", 13, PM_OPEN),
    "furniture_bench_dataset_converted_externally_to_rlds": ("action", 7, PM_CLOSED),
    "ucsd_kitchen_dataset_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "austin_sailor_dataset_converted_externally_to_rlds": ("action", 6, PM_CLOSED),
    "austin_sirius_dataset_converted_externally_to_rlds": ("action", 6, PM_CLOSED),
    "bc_z": ("action/future/target_close", 0, ONE_CLOSED),
    "dlr_edan_shared_control_converted_externally_to_rlds": ("action", 6, ONE_CLOSED),
    "iamlab_cmu_pickup_insert_converted_externally_to_rlds": ("action", 7, ONE_OPEN),
    "utaustin_mutex": ("action", 6, PM_CLOSED),
    "berkeley_fanuc_manipulation": ("observation/state", 6, ONE_CLOSED),
    "cmu_stretch": ("action", 6, ONE_OPEN),
    "columbia_cairlab_pusht_real": ("action/gripper_closedness_action", 0, ONE_OPEN),
    "stanford_kuka_multimodal_dataset_converted_externally_to_rlds": ("action", 3, ONE_OPEN),
    "nyu_rot_dataset_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "maniskill_dataset_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "cmu_franka_exploration_dataset_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "ucsd_pick_and_place_dataset_converted_externally_to_rlds": ("action", 3, ONE_OPEN),
    "utokyo_pr2_opening_fridge_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "utokyo_xarm_pick_and_place_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "utokyo_xarm_bimanual_converted_externally_to_rlds": ("action", 13, ONE_OPEN),
    "robo_net": ("action", 4, ONE_OPEN),
    "berkeley_mvp_converted_externally_to_rlds": ("action", 7, ONE_CLOSED),
    "berkeley_rpt_converted_externally_to_rlds": ("action", 7, ONE_CLOSED),
    "kaist_nonprehensile_converted_externally_to_rlds": "closed",
    "stanford_mask_vit_converted_externally_to_rlds": ("action", 4, ONE_OPEN),
    "tokyo_u_lsmo_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "dlr_sara_pour_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "dlr_sara_grid_clamp_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "asu_table_top_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "stanford_robocook_converted_externally_to_rlds": ("action", 6, ONE_OPEN),
    "imperialcollege_sawyer_wrist_cam": ("action", 6, ONE_OPEN),
    "cmu_playing_with_food": ("action", 7, ONE_OPEN),
    "cmu_play_fusion": ("action", 8, ONE_OPEN),
    "dobbe": ("action", 6, ONE_OPEN),
    "bridge": ("action/open_gripper", 0, BOOL_OPEN),
    "droid": ("action_dict/gripper_position", 0, ONE_CLOSED),
    "fmb": ("action", 6, ONE_OPEN),
    "robo_set": ("action", 7, PM_CLOSED),
    "aloha_mobile": ("action", 13, ONE_OPEN),  # the right arm's gripper; the left one below
}

A03, A36 = ("action", slice(0, 3)), ("action", slice(3, 6))
WORLD = ("action/world_vector", slice(0, 3))
RDELTA = ("action/rotation_delta", slice(0, 3))
# dataset -> (translation source, rotation source); sources are (field, columns), "zero", "state"
# (achieved state change of observation/state[0:6]), "quat" (action[3:7] is a quaternion) or
# ("roll_only", field, column): a single raw rotation value placed in roll.
MOTION = {
    "fractal20220817_data": (WORLD, RDELTA),
    "kuka": (WORLD, RDELTA),
    "bridge_dataset": ("state", "state"),
    "taco_play": (
        ("action/rel_actions_world", slice(0, 3)),
        ("action/rel_actions_world", slice(3, 6)),
    ),
    "jaco_play": (WORLD, "zero"),
    "berkeley_cable_routing": (WORLD, RDELTA),
    "roboturk": (WORLD, RDELTA),
    "nyu_door_opening_surprising_effectiveness": (WORLD, RDELTA),
    "viola": (WORLD, RDELTA),
    "berkeley_autolab_ur5": (WORLD, RDELTA),
    "toto": (WORLD, RDELTA),
    "language_table": ("planar", "zero"),
    "stanford_hydra_dataset_converted_externally_to_rlds": (A03, A36),
    "austin_buds_dataset_converted_externally_to_rlds": (A03, A36),
    "nyu_franka_play_dataset_converted_externally_to_rlds": (
        ("action", slice(7, 10)),
        ("action", slice(10, 13)),
    ),
    "furniture_bench_dataset_converted_externally_to_rlds": (A03, "quat"),
    "ucsd_kitchen_dataset_converted_externally_to_rlds": (A03, A36),
    "austin_sailor_dataset_converted_externally_to_rlds": (A03, A36),
    "austin_sirius_dataset_converted_externally_to_rlds": (A03, A36),
    "bc_z": (
        ("action/future/xyz_residual", slice(0, 3)),
        ("action/future/axis_angle_residual", slice(0, 3)),
    ),
    "dlr_edan_shared_control_converted_externally_to_rlds": (A03, A36),
    "iamlab_cmu_pickup_insert_converted_externally_to_rlds": (A03, "quat"),
    "utaustin_mutex": (A03, A36),
    "berkeley_fanuc_manipulation": (A03, A36),
    "cmu_stretch": (A03, A36),
    "columbia_cairlab_pusht_real": (WORLD, RDELTA),
    "stanford_kuka_multimodal_dataset_converted_externally_to_rlds": (A03, "zero"),
    "nyu_rot_dataset_converted_externally_to_rlds": (A03, A36),
    "maniskill_dataset_converted_externally_to_rlds": (A03, A36),
    "cmu_franka_exploration_dataset_converted_externally_to_rlds": (A03, A36),
    "ucsd_pick_and_place_dataset_converted_externally_to_rlds": (A03, "zero"),
    "utokyo_pr2_opening_fridge_converted_externally_to_rlds": (A03, A36),
    "utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds": (A03, A36),
    "utokyo_xarm_pick_and_place_converted_externally_to_rlds": (A03, A36),
    "utokyo_xarm_bimanual_converted_externally_to_rlds": (
        ("action", slice(7, 10)),
        ("action", slice(10, 13)),
    ),
    "robo_net": (A03, ("roll_only", "action", 3)),
    "kaist_nonprehensile_converted_externally_to_rlds": (A03, A36),
    "stanford_mask_vit_converted_externally_to_rlds": (A03, ("roll_only", "action", 3)),
    "tokyo_u_lsmo_converted_externally_to_rlds": (A03, A36),
    "dlr_sara_pour_converted_externally_to_rlds": (A03, A36),
    "dlr_sara_grid_clamp_converted_externally_to_rlds": (A03, A36),
    "asu_table_top_converted_externally_to_rlds": (A03, A36),
    "stanford_robocook_converted_externally_to_rlds": (A03, A36),
    "imperialcollege_sawyer_wrist_cam": (A03, A36),
    "cmu_playing_with_food": (A03, "quat"),
    "cmu_play_fusion": (A03, ("action", slice(5, 8))),
    "dobbe": (A03, A36),
    "bridge": ("state", "state"),
    "droid": (
        ("action_dict/cartesian_velocity", slice(0, 3)),
        ("action_dict/cartesian_velocity", slice(3, 6)),
    ),
    "fmb": (A03, A36),
}
# joint-space datasets: dataset -> [(raw field, raw columns, output columns)], or "joint_delta"
JOINTS = {
    "berkeley_mvp_converted_externally_to_rlds": [("action", slice(0, 7), slice(0, 7))],
    "robo_set": [("action", slice(0, 7), slice(0, 7))],
    "aloha_mobile": [("action", slice(0, 6), slice(0, 6)), ("action", slice(7, 13), slice(7, 13))],
    "berkeley_rpt_converted_externally_to_rlds": "joint_delta",
}
# known quaternions (x, y, z, w) and their euler angles (roll, pitch, yaw)
S = np.sin(np.pi / 4)
KNOWN_QUATS = [
    ((0, 0, 0, 1), (0, 0, 0)),
    ((0, 0, S, S), (0, 0, np.pi / 2)),
    ((S, 0, 0, S), (np.pi / 2, 0, 0)),
    ((0, np.sin(0.15), 0, np.cos(0.15)), (0, 0.3, 0)),
]

STANDARDIZED = sorted(n for n, e in registry.entries().items() if isinstance(e, Standardizer))


def test_tables_cover_every_standardizer():
    assert set(GRIPPER) == set(STANDARDIZED)
    assert set(MOTION) | set(JOINTS) == set(STANDARDIZED)


def _after_trajectory_ops(std: Standardizer, values: np.ndarray) -> np.ndarray:
    values = values[:: std.subsample]
    if std.drop_first_step:
        values = values[1:]
    if std.drop_last_step:
        values = values[:-1]
    return values


def _write(raw, field, columns, values):
    arr = np.array(raw["steps"][field], copy=True)
    if arr.dtype == bool:
        arr = arr.astype(bool)
    flat = arr.reshape(len(arr), -1)
    if isinstance(columns, int):
        columns = slice(columns, columns + 1)
    flat[:, columns] = np.asarray(values).reshape(len(arr), -1).astype(flat.dtype)
    raw["steps"][field] = flat.reshape(arr.shape)


@pytest.mark.parametrize("name", STANDARDIZED)
def test_gripper_open_and_closed_in_raw_convention(name):
    std = registry.get(name)
    raw, _ = samples.raw_episode(name, T)
    case = GRIPPER[name]
    cases = [case]
    if name == "aloha_mobile":
        cases.append(("action", 6, ONE_OPEN))
    if isinstance(case, tuple):
        for field, col, values in cases:
            _write(raw, field, col, values)
    out = std.standardize(raw)
    gripper_cols = [c for c, _ in std.action.grippers]
    for col in gripper_cols:
        got = out["action"][:, col]
        if case == "closed":
            np.testing.assert_array_equal(got, 0.0)
        elif case == "open":
            np.testing.assert_array_equal(got, 1.0)
        else:
            np.testing.assert_array_equal(got, _after_trajectory_ops(std, EXPECTED), err_msg=name)


@pytest.mark.parametrize("name", sorted(MOTION))
def test_translation_and_rotation_land_where_they_belong(name):
    std = registry.get(name)
    raw, _ = samples.raw_episode(name, T)
    rng = np.random.default_rng(7)
    translation = rng.uniform(-0.05, 0.05, size=(T, 3))
    rotation = rng.uniform(-0.2, 0.2, size=(T, 3))
    t_src, r_src = MOTION[name]
    if t_src == "state":
        state = np.array(raw["steps"]["observation/state"], float)
        state[:, 0:6] = np.cumsum(np.concatenate([translation, rotation], axis=1), axis=0)
        raw["steps"]["observation/state"] = state.astype(np.float32)
        want_t = np.diff(state[:, 0:3], axis=0)
        want_r = np.diff(state[:, 3:6], axis=0)
        out = std.standardize(raw)
        if std.drop_first_step:
            want_t, want_r = want_t[1:], want_r[1:]
        np.testing.assert_allclose(out["action"][:, 0:3], want_t, atol=1e-5)
        np.testing.assert_allclose(out["action"][:, 3:6], want_r, atol=1e-5)
        return
    if t_src == "planar":  # language_table: 2-D action, z = 0
        _write(raw, "action", slice(0, 2), translation[:, :2])
        translation[:, 2] = 0.0
    else:
        _write(raw, t_src[0], t_src[1], translation)
    if r_src == "zero":
        rotation[:] = 0.0
    elif r_src == "quat":
        picks = [KNOWN_QUATS[i % len(KNOWN_QUATS)] for i in range(T)]
        _write(raw, "action", slice(3, 7), np.array([q for q, _ in picks]))
        rotation = np.array([e for _, e in picks])
    elif r_src[0] == "roll_only":
        _write(raw, r_src[1], r_src[2], rotation[:, 0])
        rotation[:, 1:] = 0.0
    else:
        _write(raw, r_src[0], r_src[1], rotation)
    out = std.standardize(raw)
    np.testing.assert_allclose(
        out["action"][:, 0:3], _after_trajectory_ops(std, translation), atol=1e-6
    )
    np.testing.assert_allclose(
        out["action"][:, 3:6], _after_trajectory_ops(std, rotation), atol=1e-6
    )


@pytest.mark.parametrize("name", sorted(JOINTS))
def test_joint_space_datasets_keep_their_joints(name):
    std = registry.get(name)
    raw, _ = samples.raw_episode(name, T)
    rng = np.random.default_rng(3)
    if JOINTS[name] == "joint_delta":
        joints = np.cumsum(rng.normal(0, 0.1, size=(T, 7)), axis=0)
        _write(raw, "observation/joint_pos", slice(0, 7), joints)
        out = std.standardize(raw)
        sub = joints[:: std.subsample]
        np.testing.assert_allclose(out["action"][:, 0:7], np.diff(sub, axis=0), atol=1e-5)
        return
    expected = []
    for field, raw_cols, out_cols in JOINTS[name]:
        values = rng.normal(0, 1, size=(T, raw_cols.stop - raw_cols.start))
        _write(raw, field, raw_cols, values)
        expected.append((out_cols, values))
    out = std.standardize(raw)
    for out_cols, values in expected:
        np.testing.assert_allclose(
            out["action"][:, out_cols], _after_trajectory_ops(std, values), atol=1e-6
        )
    assert (
        out["action"].shape[1]
        == {"joint_position": 8, "bimanual_joint_position": 14}[std.action.encoding]
    )


@pytest.mark.parametrize("name", STANDARDIZED)
def test_validates_against_its_catalog_spec_and_round_trips_the_scene(name):
    """The generator writes the canonical scene in the dataset's raw format; standardizing it
    must give the scene back (wherever the raw format can hold it)."""
    std = registry.get(name)
    spec = samples.resolve_spec(catalog.feature_spec(name), std)
    std.validate_source(*samples.feature_specs(spec))
    raw, canonical = samples.raw_episode(name, T)
    out = std.standardize(raw)
    if std.action.encoding == "eef_delta":
        t_src, r_src = MOTION[name]
        cols = [0, 1] if t_src == "planar" else [0, 1, 2]
        if r_src != "zero" and not (isinstance(r_src, tuple) and r_src[0] == "roll_only"):
            cols += [3, 4, 5]
        if GRIPPER[name] not in ("closed", "open"):
            cols += [6]
        want = _after_trajectory_ops(std, canonical.action)
        np.testing.assert_allclose(out["action"][:, cols], want[:, cols], atol=1e-4, err_msg=name)
    if std.language_key:
        assert out["language"][0] == canonical.instruction
    else:
        assert out["language"][0] == "" and not out["has_language"]


def test_episode_filter_reads_either_layout_of_the_real_specs():
    """kuka's `keep_episode_if = "success"` finds real kuka's top-level `success`; the same name
    finds an RLDS-template dataset's `episode_metadata/success`; a field neither layout holds
    is an error naming the dataset and the field."""
    import dataclasses

    from oxe_pipeline.core.errors import SpecError

    def specs(name, std):
        return samples.feature_specs(samples.resolve_spec(catalog.feature_spec(name), std))

    kuka = registry.get("kuka")
    steps, episode = specs("kuka", kuka)
    assert kuka.keep_episode_if == "success" and set(episode) == {"success"}
    kuka.validate_source(steps, episode)
    ucsd_name = "ucsd_pick_and_place_dataset_converted_externally_to_rlds"
    ucsd = dataclasses.replace(registry.get(ucsd_name), keep_episode_if="success")
    steps, episode = specs(ucsd_name, ucsd)
    assert "episode_metadata/success" in episode and "success" not in episode
    ucsd.validate_source(steps, episode)
    with pytest.raises(
        SpecError, match=f"^{ucsd_name}: keep_episode_if reads the episode field 'succeeded'"
    ):
        dataclasses.replace(ucsd, keep_episode_if="succeeded").validate_source(steps, episode)
    with pytest.raises(SpecError, match="^kuka: keep_episode_if .* 'episode_metadata/file_path'"):
        dataclasses.replace(kuka, keep_episode_if="episode_metadata/file_path").validate_source(
            *specs("kuka", kuka)
        )
