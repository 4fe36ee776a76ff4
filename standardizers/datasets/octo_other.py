"""OXE datasets outside Octo's pretraining mixture for which Octo publishes a standardization.

Conventions follow octo-models/octo@241fb35 ``oxe_dataset_configs.py`` and
``oxe_standardization_transforms.py`` ("The other 33 transforms" in
shared/reference/oxe_standardization_facts.md); raw keys and shapes come from the project catalog.
Where Octo leaves the raw gripper "as stored" we declare ``as_is``: conversion then checks that
the stored values really lie in [0, 1] and fails naming the episode if they do not, instead of
letting another convention through silently.
"""

from standardizers.motion import (
    JOINT_ACTIONS,
    NO_PROPRIO,
    GripperState,
    ProprioPose,
    Rotation,
    unpublished,
)
from standardizers.spec import Cameras, Gripper, Standardizer, eef_delta, joint_position

OCTO = "octo-models/octo@241fb35 oxe_dataset_configs.py + oxe_standardization_transforms.py"
FACTS = "shared/reference/oxe_standardization_facts.md, 'other 33 transforms' row"
LANG = "language_instruction"


def _sources(name: str) -> tuple[str, ...]:
    return (
        f"{OCTO} ({name})",
        f"{FACTS} {name}",
        "feature spec: project catalog (oxe_feature_specs.json)",
    )


def _stored_eef(action: str = "action") -> dict:
    """The common layout: [dxyz(3), drot(3), gripper(1)] stored as is in ``action[0:7]``."""
    return {
        "translation": f"{action}[0:3]",
        "rotation": f"{action}[3:6]",
        "gripper": Gripper(f"{action}[6]", "as_is"),
    }


COLUMBIA_PUSHT = Standardizer(
    name="columbia_cairlab_pusht_real",
    version="1.0.0",
    robot="UR5 (Push-T, real)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/gripper_closedness_action", "as_is"),
    ),
    proprio="observation/robot_state",
    language="observation/natural_language_instruction",
    sources=_sources("columbia_cairlab_pusht_real"),
    motion=ProprioPose(position=(0, 1, None), why_not="robot_state is the EE x, y (TFDS)"),
)

STANFORD_KUKA_MULTIMODAL = Standardizer(
    name="stanford_kuka_multimodal_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="KUKA iiwa (contact-rich insertion)",
    cameras=Cameras(primary="observation/image"),
    depth={"primary": "observation/depth_image"},
    action=eef_delta(
        translation="action[0:3]", rotation="zeros(3)", gripper=Gripper("action[-1]", "as_is")
    ),
    proprio="concat(observation/ee_position, observation/ee_orientation)",
    language=LANG,
    sources=_sources("stanford_kuka_multimodal_dataset_converted_externally_to_rlds"),
    notes="Translation only (4-D raw action): rotation deltas are zero.",
    motion=ProprioPose(  # ee_position first (the facts table's proprio)
        position=(0, 1, 2), why_not="ee_orientation's format is not published; no rotation action"
    ),
)

NYU_ROT = Standardizer(
    name="nyu_rot_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="xArm (ROT)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(**_stored_eef()),
    proprio="observation/state",
    language=LANG,
    sources=_sources("nyu_rot_dataset_converted_externally_to_rlds"),
    motion=unpublished(),
)

MANISKILL = Standardizer(
    name="maniskill_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (ManiSkill2, simulated)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    depth={"primary": "observation/depth", "wrist": "observation/wrist_depth"},
    action=eef_delta(**_stored_eef()),
    proprio="concat(observation/tcp_pose, observation/state[7:8])",
    language=LANG,
    sources=_sources("maniskill_dataset_converted_externally_to_rlds"),
    notes="Simulated. Octo leaves the action untouched; values outside [0, 1] in the gripper fail conversion.",
    motion=ProprioPose(  # tcp_pose = p, q with SAPIEN's scalar-first q; TFDS: state[7] a finger
        position=(0, 1, 2), rotation=Rotation("quat_wxyz", 3), gripper=GripperState(7, "open")
    ),
)

CMU_FRANKA_EXPLORATION = Standardizer(
    name="cmu_franka_exploration_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (exploration)",
    cameras=Cameras(primary="observation/highres_image"),
    action=eef_delta(**_stored_eef()),
    proprio=None,
    language=LANG,
    sources=_sources("cmu_franka_exploration_dataset_converted_externally_to_rlds"),
    notes="Octo drops the last raw action dim; no proprio (one zero column).",
    motion=NO_PROPRIO,
)

UCSD_PICK_AND_PLACE = Standardizer(
    name="ucsd_pick_and_place_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="xArm (UCSD pick and place)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[0:3]", rotation="zeros(3)", gripper=Gripper("action[-1]", "as_is")
    ),
    proprio="observation/state",
    language=LANG,
    sources=_sources("ucsd_pick_and_place_dataset_converted_externally_to_rlds"),
    notes="Translation only (4-D raw action): rotation deltas are zero.",
    motion=ProprioPose(  # TFDS: state = gripper xyz (3), orientation (3), finger distance
        position=(0, 1, 2),
        gripper=GripperState(6, "open"),
        why_not="the orientation's format is not published; no rotation action",
    ),
)

UTOKYO_PR2_FRIDGE = Standardizer(
    name="utokyo_pr2_opening_fridge_converted_externally_to_rlds",
    version="1.0.0",
    robot="PR2 (fridge opening)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(**_stored_eef()),
    proprio="observation/state",
    language=LANG,
    sources=_sources("utokyo_pr2_opening_fridge_converted_externally_to_rlds"),
    notes="Octo drops the last raw action dim.",
    motion=unpublished(),
)

UTOKYO_PR2_TABLETOP = Standardizer(
    name="utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds",
    version="1.0.0",
    robot="PR2 (tabletop)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(**_stored_eef()),
    proprio="observation/state",
    language=LANG,
    sources=_sources("utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds"),
    notes="Octo drops the last raw action dim.",
    motion=unpublished(),
)

UTOKYO_XARM_PICK_AND_PLACE = Standardizer(
    name="utokyo_xarm_pick_and_place_converted_externally_to_rlds",
    version="1.0.0",
    robot="xArm (pick and place)",
    cameras=Cameras(
        primary="observation/image", secondary="observation/image2", wrist="observation/hand_image"
    ),
    action=eef_delta(**_stored_eef()),
    proprio=None,
    language=LANG,
    sources=_sources("utokyo_xarm_pick_and_place_converted_externally_to_rlds"),
    notes="Octo's transform is the identity and creates no proprio key (one zero column here).",
    motion=NO_PROPRIO,
)

UTOKYO_XARM_BIMANUAL = Standardizer(
    name="utokyo_xarm_bimanual_converted_externally_to_rlds",
    version="1.0.0",
    robot="two xArms (bimanual; one arm's EEF action kept)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[-7:-4]",
        rotation="action[-4:-1]",
        gripper=Gripper("action[-1]", "as_is"),
    ),
    proprio="observation/pose_r",
    language=LANG,
    sources=_sources("utokyo_xarm_bimanual_converted_externally_to_rlds"),
    notes=(
        "Octo keeps the last 7 of 14 action dims (one arm) as an EEF delta. Its proprio reads "
        "observation/end_effector_pose, which the dataset's inventoried keys do not have "
        "(pose_l, pose_r, action_l, action_r); we take pose_r, the arm whose action is kept."
    ),
    motion=unpublished("observation/pose_r"),
)

ROBO_NET = Standardizer(
    name="robo_net",
    version="1.0.0",
    robot="several (RoboNet)",
    cameras=Cameras(primary="observation/image", secondary="observation/image1"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="concat(action[3], zeros(2))",
        gripper=Gripper("action[4]", "as_is"),
    ),
    proprio="observation/state",
    language=LANG,
    sources=_sources("robo_net"),
    notes=(
        "Octo builds action[:4] + zeros(2) + action[-1]; its proprio concat has no axis argument "
        "and would raise, so we keep observation/state as it is."
    ),
    motion=unpublished(),
)

BERKELEY_MVP = Standardizer(
    name="berkeley_mvp_converted_externally_to_rlds",
    version="1.0.0",
    robot="xArm (MVP), joint-position control",
    cameras=Cameras(wrist="observation/hand_image"),
    action=joint_position(joints="action[0:7]", gripper=Gripper("action[7]", "invert")),
    proprio="concat(observation/pose, observation/gripper)",
    language=LANG,
    sources=_sources("berkeley_mvp_converted_externally_to_rlds")
    + ("Octo config action_encoding JOINT_POS",),
    notes="Joint-position actions (action_encoding joint_position): mixtures of EEF data should filter it out.",
    motion=JOINT_ACTIONS,
)

BERKELEY_RPT = Standardizer(
    name="berkeley_rpt_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka (RPT), joint-space control",
    cameras=Cameras(wrist="observation/hand_image"),
    action=joint_position(
        joints="delta(observation/joint_pos[0:7])",
        gripper=Gripper("action[7]", "invert"),
    ),
    proprio="concat(observation/joint_pos, observation/gripper)",
    language=LANG,
    subsample=3,
    drop_last_step=True,
    sources=_sources("berkeley_rpt_converted_externally_to_rlds")
    + ("Octo config action_encoding JOINT_POS",),
    notes="Subsampled 30 -> 10 Hz; actions recomputed as joint-position deltas, last step dropped (as Octo).",
    motion=JOINT_ACTIONS,
)

KAIST_NONPREHENSILE = Standardizer(
    name="kaist_nonprehensile_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (non-prehensile pushing)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[0:3]", rotation="action[3:6]", gripper=Gripper(None, "constant_closed")
    ),
    proprio="observation/state[-7:]",
    language=LANG,
    sources=_sources("kaist_nonprehensile_converted_externally_to_rlds"),
    notes="Non-prehensile: Octo fills the gripper with 0 (closed).",
    motion=ProprioPose(  # TFDS: state[-7:] = EE position, quaternion (x, y, z, w)
        position=(0, 1, 2), rotation=Rotation("quat_xyzw", 3), why_not="non-prehensile: no gripper"
    ),
)

STANFORD_MASK_VIT = Standardizer(
    name="stanford_mask_vit_converted_externally_to_rlds",
    version="1.0.0",
    robot="Sawyer (MaskViT)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="concat(action[3], zeros(2))",
        gripper=Gripper("action[4]", "as_is"),
    ),
    proprio="concat(observation/end_effector_pose[0:4], zeros(2), observation/end_effector_pose[-1])",
    language=LANG,
    sources=_sources("stanford_mask_vit_converted_externally_to_rlds"),
    motion=unpublished("observation/end_effector_pose"),
)

TOKYO_U_LSMO = Standardizer(
    name="tokyo_u_lsmo_converted_externally_to_rlds",
    version="1.0.0",
    robot="Cobotta (LSMO)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(**_stored_eef()),
    proprio="concat(observation/state[0:6], observation/state[-1])",
    language=LANG,
    sources=_sources("tokyo_u_lsmo_converted_externally_to_rlds"),
    motion=unpublished(),
)

DLR_SARA_POUR = Standardizer(
    name="dlr_sara_pour_converted_externally_to_rlds",
    version="1.0.0",
    robot="DLR SARA (pouring)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(**_stored_eef()),
    proprio="observation/state",
    language=LANG,
    sources=_sources("dlr_sara_pour_converted_externally_to_rlds"),
    motion=unpublished(),
)

DLR_SARA_GRID_CLAMP = Standardizer(
    name="dlr_sara_grid_clamp_converted_externally_to_rlds",
    version="1.0.0",
    robot="DLR SARA (grid clamp)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(**_stored_eef()),
    proprio="observation/state[0:6]",
    language=LANG,
    sources=_sources("dlr_sara_grid_clamp_converted_externally_to_rlds"),
    motion=unpublished(),
)

ASU_TABLE_TOP = Standardizer(
    name="asu_table_top_converted_externally_to_rlds",
    version="1.0.0",
    robot="UR5 (ASU table top)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(**_stored_eef()),
    proprio="observation/state",
    language=LANG,
    sources=_sources("asu_table_top_converted_externally_to_rlds"),
    notes=(
        "Octo's proprio is ground_truth_states.EE + state[-1:]; the available (partial) spec does "
        "not describe ground_truth_states, so the proprio is observation/state."
    ),
    motion=unpublished(),
)

STANFORD_ROBOCOOK = Standardizer(
    name="stanford_robocook_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (RoboCook)",
    cameras=Cameras(primary="observation/image_1", secondary="observation/image_2"),
    depth={"primary": "observation/depth_1", "secondary": "observation/depth_2"},
    action=eef_delta(**_stored_eef()),
    proprio="observation/state",
    language=LANG,
    sources=_sources("stanford_robocook_converted_externally_to_rlds"),
    motion=unpublished(),
)

IMPERIAL_SAWYER_WRIST_CAM = Standardizer(
    name="imperialcollege_sawyer_wrist_cam",
    version="1.0.0",
    robot="Sawyer (wrist camera tasks)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(**_stored_eef()),
    proprio=None,
    language=LANG,
    sources=_sources("imperialcollege_sawyer_wrist_cam"),
    notes="Octo drops the last raw action dim; no proprio (one zero column).",
    motion=NO_PROPRIO,
)

CMU_PLAYING_WITH_FOOD = Standardizer(
    name="cmu_playing_with_food",
    version="1.0.0",
    robot="Franka Panda (food manipulation)",
    cameras=Cameras(primary="observation/image", wrist="observation/finger_vision_1"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="quat_to_euler(action[3:7])",
        gripper=Gripper("action[7]", "as_is"),
    ),
    proprio="observation/state",
    language=LANG,
    sources=_sources("cmu_playing_with_food"),
    motion=unpublished(),
)

CMU_PLAY_FUSION = Standardizer(
    name="cmu_play_fusion",
    version="1.0.0",
    robot="Franka Panda (Play Fusion)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[0:3]", rotation="action[-4:-1]", gripper=Gripper("action[-1]", "as_is")
    ),
    proprio="observation/state",
    language=LANG,
    sources=_sources("cmu_play_fusion"),
    notes="Octo keeps action[:3] + action[-4:] of the 9-D raw action.",
    motion=unpublished(),
)

DOBBE = Standardizer(
    name="dobbe",
    version="1.0.0",
    robot="Hello Stretch (Dobb-E, wrist camera only)",
    cameras=Cameras(wrist="observation/wrist_image"),
    action=eef_delta(**_stored_eef()),
    proprio="observation/state",
    language=LANG,
    sources=_sources("dobbe"),
    motion=unpublished(),
)

ALL = [
    COLUMBIA_PUSHT,
    STANFORD_KUKA_MULTIMODAL,
    NYU_ROT,
    MANISKILL,
    CMU_FRANKA_EXPLORATION,
    UCSD_PICK_AND_PLACE,
    UTOKYO_PR2_FRIDGE,
    UTOKYO_PR2_TABLETOP,
    UTOKYO_XARM_PICK_AND_PLACE,
    UTOKYO_XARM_BIMANUAL,
    ROBO_NET,
    BERKELEY_MVP,
    BERKELEY_RPT,
    KAIST_NONPREHENSILE,
    STANFORD_MASK_VIT,
    TOKYO_U_LSMO,
    DLR_SARA_POUR,
    DLR_SARA_GRID_CLAMP,
    ASU_TABLE_TOP,
    STANFORD_ROBOCOOK,
    IMPERIAL_SAWYER_WRIST_CAM,
    CMU_PLAYING_WITH_FOOD,
    CMU_PLAY_FUSION,
    DOBBE,
]
