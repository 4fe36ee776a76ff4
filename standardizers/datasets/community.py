"""OXE datasets with no entry in Octo@241fb35 whose conventions later public code publishes.

Sources: openvla/openvla (prismatic/vla/datasets/rlds/oxe/configs.py @52a2a0a, transforms.py
@3ea4096), later Octo forks that carry the 241fb35-era registry (kylestach/octo@01ce3e7,
charlesxu0124/octo@dc4e86c), and the TFDS catalog pages for the raw semantics. Registry names
there sometimes differ from the OXE TFDS names (``aloha_mobile_dataset``, ``roboset``,
``fmb_dataset``); each entry says which.
"""

from standardizers.motion import JOINT_ACTIONS, GripperState, ProprioPose, Rotation
from standardizers.spec import (
    Cameras,
    Gripper,
    Standardizer,
    bimanual_joint_position,
    eef_delta,
    joint_position,
)

OPENVLA_CONFIGS = "openvla/openvla@52a2a0a prismatic/vla/datasets/rlds/oxe/configs.py"
OPENVLA_TRANSFORMS = "openvla/openvla@3ea4096 prismatic/vla/datasets/rlds/oxe/transforms.py"
OCTO_FORKS = "kylestach/octo@01ce3e7 / charlesxu0124/octo@dc4e86c oxe_dataset_configs.py + oxe_standardization_transforms.py"
CATALOG = "feature spec: project catalog (oxe_feature_specs.json)"

BRIDGE_OXE = Standardizer(
    name="bridge",
    version="1.0.0",
    robot="WidowX 250 (BridgeData, the OXE copy)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="delta(observation/state[0:3])",
        rotation="wrap(delta(observation/state[3:6]))",
        gripper=Gripper("action/open_gripper", "bool_open"),
    ),
    proprio="observation/state",
    language="observation/natural_language_instruction",
    drop_first_step=True,
    drop_last_step=True,
    sources=(
        f"{OPENVLA_TRANSFORMS} (bridge_oxe_dataset_transform: first step has an all-zero action and is "
        "removed; cast(open_gripper); relabel_bridge_actions from state)",
        f"{OPENVLA_CONFIGS} (bridge_oxe)",
        CATALOG,
    ),
    notes=(
        "The same robot data as bridge_dataset (BridgeData V2 in RAIL's own copy, which Octo and "
        "OpenVLA prefer); do not put both in one mixture. OpenVLA maps a secondary camera image_1 "
        "that this copy does not have."
    ),
    motion=ProprioPose(  # the same state as bridge_dataset (facts row 3: xyz, euler, gripper)
        position=(0, 1, 2), rotation=Rotation("euler", 3), gripper=GripperState(6, "open")
    ),
)

DROID = Standardizer(
    name="droid",
    version="1.0.0",
    robot="Franka Panda (DROID, many scenes)",
    cameras=Cameras(
        primary="observation/exterior_image_1_left",
        secondary="observation/exterior_image_2_left",
        wrist="observation/wrist_image_left",
    ),
    action=eef_delta(
        # base-frame end-effector velocities (a delta per control step), not pose differences
        translation="action_dict/cartesian_velocity[0:3]",
        rotation="action_dict/cartesian_velocity[3:6]",
        gripper=Gripper("action_dict/gripper_position", "invert"),  # raw 1 = closed
    ),
    proprio="concat(observation/cartesian_position, observation/gripper_position)",
    language="language_instruction",
    sources=(
        f"{OPENVLA_CONFIGS} (droid)",
        f"{OPENVLA_TRANSFORMS} (droid_baseact_transform, via YY-GX/openvla-oft@f3a05fb droid_utils.py: "
        "cartesian_velocity + 1 - gripper_position)",
        CATALOG,
    ),
    notes=(
        "OpenVLA also filters action chunks that are all zero (zero_action_filter) and randomly "
        "swaps the two exterior cameras; neither is a standardization and neither is done here. "
        "The available spec is partial: action_dict's layout is taken from the transform."
    ),
    motion=ProprioPose(  # DROID: cartesian_position = xyz + euler (6), gripper_position 1 = closed
        position=(0, 1, 2), rotation=Rotation("euler", 3), gripper=GripperState(6, "closed")
    ),
)

FMB = Standardizer(
    name="fmb",
    version="1.0.0",
    robot="Franka Panda (Functional Manipulation Benchmark)",
    cameras=Cameras(
        primary="observation/image_side_1",
        secondary="observation/image_side_2",
        wrist="observation/image_wrist_1",
    ),
    depth={
        "primary": "observation/image_side_1_depth",
        "secondary": "observation/image_side_2_depth",
        "wrist": "observation/image_wrist_1_depth",
    },
    action=eef_delta(
        translation="action[0:3]", rotation="action[3:6]", gripper=Gripper("action[6]", "as_is")
    ),
    proprio="concat(observation/eef_pose, observation/state_gripper_pose)",
    language="language_instruction",
    sources=(
        f"{OPENVLA_TRANSFORMS} (fmb_dataset_transform: proprio only, action untouched)",
        f"{OCTO_FORKS} (fmb_dataset)",
        "published OpenVLA-format stats (litwellchi/VgmACT@d68588b): fmb_dataset gripper in [0, 1]",
        CATALOG,
    ),
    notes=(
        "Registered as fmb_dataset there, with the same keys and the same 1804 episodes as TFDS fmb "
        "0.1.0. The raw action is an EEF velocity; the gripper's direction is not published, so the "
        "rule is as_is (1 = open assumed) and values outside [0, 1] fail conversion."
    ),
    motion=ProprioPose(
        position=(0, 1, 2),
        why_not="eef_pose's rotation format and the gripper pose's polarity are not published",
    ),
)

ROBO_SET = Standardizer(
    name="robo_set",
    version="1.0.0",
    robot="Franka (RoboSet), joint-position control",
    cameras=Cameras(
        primary="observation/image_left",
        secondary="observation/image_right",
        wrist="observation/image_wrist",
    ),
    action=joint_position(joints="action[0:7]", gripper=Gripper("action[7]", "clip_invert")),
    proprio="observation/state[0:8]",
    language="language_instruction",
    sources=(
        f"{OPENVLA_TRANSFORMS} (roboset_dataset_transform: gripper in -1..1, clip to 0..1, flip)",
        f"{OCTO_FORKS} (roboset: ActionEncoding JOINT_POS)",
        CATALOG,
    ),
    notes="Joint-position actions (registered as roboset there); mixtures of EEF data should filter it out.",
    motion=JOINT_ACTIONS,
)

ALOHA_MOBILE = Standardizer(
    name="aloha_mobile",
    version="1.0.0",
    robot="Mobile ALOHA (two ViperX arms on a mobile base)",
    cameras=Cameras(primary="observation/cam_high", wrist="observation/cam_right_wrist"),
    action=bimanual_joint_position(
        left_joints="action[0:6]",
        left_gripper=Gripper("action[6]", "as_is"),
        right_joints="action[7:13]",
        right_gripper=Gripper("action[13]", "as_is"),
    ),
    proprio="observation/state[0:14]",
    language="language_instruction",
    subsample=5,
    sources=(
        f"{OCTO_FORKS} (aloha_mobile_dataset: cam_high / cam_right_wrist, JOINT_POS_BIMANUAL_NAV "
        "'2 x [6 x joint pos + gripper] + linear base vel + angular base vel'; subsample x5)",
        CATALOG,
    ),
    notes=(
        "Bimanual joint positions (action_encoding bimanual_joint_position, 14-D); the two base "
        "velocity dims (14:16) are not kept. Grippers as stored (direction unpublished); values "
        "outside [0, 1] fail conversion. 50 Hz subsampled to 10 Hz."
    ),
    motion=JOINT_ACTIONS,
)

ALL = [BRIDGE_OXE, DROID, FMB, ROBO_SET, ALOHA_MOBILE]
