"""The 11 datasets of Octo's ``rtx`` mixture, the first part of its pretraining mixture
(``oxe_magic_soup``), as datasheets; the other 14 are in ``octo_magic_soup``.

Sources as in ``octo_magic_soup``: Octo's dataset configs and standardization transforms at
octo-models/octo@241fb35, shared/reference/oxe_standardization_facts.md, the catalog's feature specs.
"""

from standardizers.spec import Cameras, Gripper, Standardizer, eef_delta

OCTO = "octo-models/octo@241fb35 oxe_dataset_configs.py + oxe_standardization_transforms.py"
FACTS = "shared/reference/oxe_standardization_facts.md, magic-soup row"
OBS_LANGUAGE = "observation/natural_language_instruction"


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
