"""The 11 datasets of Octo's ``rtx`` mixture, the first part of its pretraining mixture
(``oxe_magic_soup``), as datasheets; the other 14 are in ``octo_magic_soup``.

Sources as in ``octo_magic_soup``: Octo's dataset configs and standardization transforms at
octo-models/octo@241fb35, shared/reference/oxe_standardization_facts.md, the catalog's feature specs.
"""

from standardizers.motion import NO_PROPRIO, GripperState, ProprioPose, Rotation, not_checkable
from standardizers.spec import Cameras, Gripper, Standardizer, eef_delta

OCTO = "octo-models/octo@241fb35 oxe_dataset_configs.py + oxe_standardization_transforms.py"
FACTS = "shared/reference/oxe_standardization_facts.md, magic-soup row"
OBS_LANGUAGE = "observation/natural_language_instruction"


# motion declarations below: the ProprioEncoding column of the facts table (POS_QUAT, POS_EULER,
# JOINT) and the TFDS feature descriptions in the project catalog; a quaternion whose order is
# not published is read scalar-last, the convention of Octo's tensorflow_graphics.


def octo_sources(row: str) -> tuple[str, ...]:
    """Where an entry's conventions come from: Octo's code, the facts table row, the catalog spec."""
    return (
        f"{OCTO} ({row})",
        f"{FACTS} {row}",
        "feature spec: project catalog (oxe_feature_specs.json)",
    )


FRACTAL = Standardizer(
    name="fractal20220817_data",
    version="1.0.0",
    robot="Google Robot (RT-1)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/gripper_closedness_action", "rel2abs"),
    ),
    proprio="concat(observation/base_pose_tool_reached, observation/gripper_closed)",
    language=OBS_LANGUAGE,
    sources=octo_sources("1 fractal20220817_data"),
    motion=ProprioPose(  # facts row 1: base_pose_tool_reached (POS_QUAT) + gripper_closed
        position=(0, 1, 2), rotation=Rotation("quat_xyzw", 3), gripper=GripperState(7, "closed")
    ),
)

KUKA = Standardizer(
    name="kuka",
    version="1.1.0",
    robot="KUKA iiwa (QT-Opt grasping)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/gripper_closedness_action", "rel2abs"),
    ),
    proprio="concat(observation/clip_function_input/base_pose_tool_reached, observation/gripper_closed)",
    language=None,
    keep_episode_if="success",  # top-level in the real kuka/0.1.0, beside steps
    sources=octo_sources("2 kuka") + ("shared/data/README.md (kuka's success-filtered subset)",),
    notes=(
        "Language blanked as in Octo (the instruction is uninformative). Octo zlib-decodes "
        "base_pose_tool_reached; the TFDS spec declares it float32[7], read as declared. Only "
        "successful grasps are kept (the top-level success field), the subset Octo trains on and "
        "whose 2,455,879 transitions its weights are balanced by; failed ones are counted as "
        "num_filtered (--no-episode-filter keeps them)."
    ),
    motion=ProprioPose(  # facts row 2: as fractal (POS_QUAT) + gripper_closed
        position=(0, 1, 2), rotation=Rotation("quat_xyzw", 3), gripper=GripperState(7, "closed")
    ),
)

BRIDGE_DATASET = Standardizer(
    name="bridge_dataset",
    version="1.0.0",
    robot="WidowX 250 (BridgeData V2, RAIL's own TFDS copy)",
    cameras=Cameras(primary="observation/image_0", secondary="observation/image_1"),
    action=eef_delta(
        # Octo's relabel_actions: dims 0-5 are the achieved state change, not the command.
        translation="delta(observation/state[0:3])",
        rotation="wrap(delta(observation/state[3:6]))",
        gripper=Gripper("action[6]", "binarize"),
    ),
    proprio="observation/state[0:7]",
    language="language_instruction",
    drop_last_step=True,
    sources=octo_sources("3 bridge_dataset") + ("shared/data/bridge_dataset/1.0.0/features.json",),
    notes=(
        "Rotation deltas are wrapped to [-pi, pi) (Octo does not wrap; it matters only when yaw "
        "crosses +-pi). The last step of each episode is dropped because it has no successor state. "
        "Gripper binarize differs from Octo in two edge cases: in-between values at the very end "
        "of an episode take the last decisive value (Octo keeps the raw in-between value, which "
        "is not a valid absolute gripper), and an episode with no decisive value at all is "
        "thresholded at 0.5."
    ),
    motion=ProprioPose(  # facts row 3: state = xyz, euler, gripper (POS_EULER)
        position=(0, 1, 2), rotation=Rotation("euler", 3), gripper=GripperState(6, "open")
    ),
)

TACO_PLAY = Standardizer(
    name="taco_play",
    version="1.0.0",
    robot="Franka Panda (TACO-RL play data)",
    cameras=Cameras(primary="observation/rgb_static", wrist="observation/rgb_gripper"),
    depth={"primary": "observation/depth_static", "wrist": "observation/depth_gripper"},
    action=eef_delta(
        translation="action/rel_actions_world[0:3]",
        rotation="action/rel_actions_world[3:6]",
        gripper=Gripper("action/rel_actions_world[6]", "clip"),
    ),
    proprio="concat(observation/robot_obs[0:6], observation/robot_obs[7:8])",
    language=OBS_LANGUAGE,
    sources=octo_sources("4 taco_play"),
    motion=ProprioPose(  # TFDS: robot_obs = EE xyz (3), EE euler (3), gripper width, joints...
        position=(0, 1, 2),
        rotation=Rotation("euler", 3),
        why_not="proprio[6] is robot_obs[7], the first joint angle by the TFDS description (the "
        "gripper width is robot_obs[6]); Octo's slice, kept",
    ),
)

JACO_PLAY = Standardizer(
    name="jaco_play",
    version="1.0.0",
    robot="Kinova Jaco 2",
    cameras=Cameras(primary="observation/image", wrist="observation/image_wrist"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="zeros(3)",  # the dataset records no rotation
        gripper=Gripper("action/gripper_closedness_action", "rel2abs"),
    ),
    proprio="observation/end_effector_cartesian_pos",
    language=OBS_LANGUAGE,
    sources=octo_sources("5 jaco_play"),
    motion=ProprioPose(  # facts row 5: end_effector_cartesian_pos (POS_EULER per config)
        position=(0, 1, 2),
        why_not="the rotation format of end_effector_cartesian_pos[3:7] is not published; the "
        "proprio holds no gripper state",
    ),
)

BERKELEY_CABLE_ROUTING = Standardizer(
    name="berkeley_cable_routing",
    version="1.0.0",
    robot="Franka Panda (cable routing)",
    cameras=Cameras(
        primary="observation/image",
        secondary="observation/top_image",
        wrist="observation/wrist45_image",
    ),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper(None, "constant_closed"),  # the gripper holds the cable throughout
    ),
    proprio="observation/robot_state",
    language=None,
    sources=octo_sources("6 berkeley_cable_routing"),
    notes="No gripper action is recorded; Octo sets it to 0 (closed) for every step. Language blanked as in Octo.",
    motion=not_checkable("robot_state holds joint positions (facts row 6: JOINT)"),
)

ROBOTURK = Standardizer(
    name="roboturk",
    version="1.0.0",
    robot="Sawyer (RoboTurk teleoperation)",
    cameras=Cameras(primary="observation/front_rgb"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/gripper_closedness_action", "clip_invert"),
    ),
    proprio=None,
    language=None,
    sources=octo_sources("7 roboturk"),
    notes="No proprio (stored as one zero column, as Octo). Language blanked as in Octo.",
    motion=NO_PROPRIO,
)

NYU_DOOR_OPENING = Standardizer(
    name="nyu_door_opening_surprising_effectiveness",
    version="1.0.0",
    robot="Hello Stretch (door opening)",
    cameras=Cameras(primary=None, wrist="observation/image"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/gripper_closedness_action", "rel2abs"),
    ),
    proprio=None,
    language=None,
    sources=octo_sources("8 nyu_door_opening_surprising_effectiveness"),
    notes="Its only camera is a wrist camera; the primary is padding. Language blanked as in Octo.",
    motion=NO_PROPRIO,
)

VIOLA = Standardizer(
    name="viola",
    version="1.0.0",
    robot="Franka Panda (VIOLA)",
    cameras=Cameras(primary="observation/agentview_rgb", wrist="observation/eye_in_hand_rgb"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/gripper_closedness_action", "clip_invert"),
    ),
    proprio="concat(observation/joint_states, observation/gripper_states)",
    language=None,
    sources=octo_sources("9 viola"),
    notes="Language blanked as in Octo.",
    motion=ProprioPose(  # facts row 9: JOINT; TFDS: gripper_states is the width, 0 = closed
        gripper=GripperState(7, "open"), why_not="joint_states are joint angles"
    ),
)

BERKELEY_AUTOLAB_UR5 = Standardizer(
    name="berkeley_autolab_ur5",
    version="1.0.0",
    robot="UR5",
    cameras=Cameras(primary="observation/image", wrist="observation/hand_image"),
    depth={"primary": "observation/image_with_depth"},
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/gripper_closedness_action", "rel2abs"),
    ),
    proprio="observation/robot_state[6:14]",
    language=OBS_LANGUAGE,
    sources=octo_sources("10 berkeley_autolab_ur5"),
    motion=ProprioPose(  # facts row 10: robot_state[6:14] (POS_QUAT)
        position=(0, 1, 2),
        rotation=Rotation("quat_xyzw", 3),
        why_not="the polarity of the gripper state robot_state[13] is not published",
    ),
)

TOTO = Standardizer(
    name="toto",
    version="1.0.0",
    robot="Franka Panda (TOTO benchmark)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action/world_vector",
        rotation="action/rotation_delta",
        gripper=Gripper("action/open_gripper", "bool_open"),
    ),
    proprio="observation/state",
    language=None,
    sources=octo_sources("11 toto"),
    notes="Language blanked as in Octo.",
    motion=not_checkable("observation/state holds joint angles (TFDS; facts row 11: JOINT)"),
)

ALL = [
    FRACTAL,
    KUKA,
    BRIDGE_DATASET,
    TACO_PLAY,
    JACO_PLAY,
    BERKELEY_CABLE_ROUTING,
    ROBOTURK,
    NYU_DOOR_OPENING,
    VIOLA,
    BERKELEY_AUTOLAB_UR5,
    TOTO,
]
