"""The 25 datasets of Octo's pretraining mixture (``oxe_magic_soup``), as datasheets.

Conventions (camera keys, action layout, gripper rule, proprio, language source) follow Octo's
``octo/data/oxe/oxe_dataset_configs.py`` and ``oxe_standardization_transforms.py`` at
octo-models/octo@241fb35 (summarised row by row in shared/reference/oxe_standardization_facts.md,
"The 25 datasets of oxe_magic_soup"); raw keys and shapes come from the feature specs in the
project catalog (oxe_pipeline/io/catalog, built from shared/data/oxe_catalog/oxe_feature_specs.json).
Where we differ from Octo, the entry's ``notes`` say so.
"""

from standardizers.spec import Cameras, Gripper, Standardizer, eef_delta

OCTO = "octo-models/octo@241fb35 oxe_dataset_configs.py + oxe_standardization_transforms.py"
FACTS = "shared/reference/oxe_standardization_facts.md, magic-soup row"
OBS_LANGUAGE = "observation/natural_language_instruction"


def _sources(row: str) -> tuple[str, ...]:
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
    sources=_sources("1 fractal20220817_data"),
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
    keep_episode_if="episode_metadata/success",
    sources=_sources("2 kuka") + ("shared/data/README.md (kuka's success-filtered subset)",),
    notes=(
        "Language blanked as in Octo (the instruction is uninformative). Octo zlib-decodes "
        "base_pose_tool_reached; the TFDS spec declares it float32[7], read as declared. Only "
        "successful grasps are kept (episode_metadata/success), the subset Octo trains on and "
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
    sources=_sources("3 bridge_dataset") + ("shared/data/bridge_dataset/1.0.0/features.json",),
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
    sources=_sources("4 taco_play"),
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
    sources=_sources("5 jaco_play"),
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
    sources=_sources("6 berkeley_cable_routing"),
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
    sources=_sources("7 roboturk"),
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
    sources=_sources("8 nyu_door_opening_surprising_effectiveness"),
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
    sources=_sources("9 viola"),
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
    sources=_sources("10 berkeley_autolab_ur5"),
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
    sources=_sources("11 toto"),
    notes="Language blanked as in Octo.",
)

LANGUAGE_TABLE = Standardizer(
    name="language_table",
    version="1.0.0",
    robot="xArm (Language-Table, planar pushing)",
    cameras=Cameras(primary="observation/rgb"),
    action=eef_delta(
        translation="concat(action[0:2], zeros(1))",  # planar: no z
        rotation="zeros(3)",
        gripper=Gripper(None, "constant_open"),  # pushing, no gripper
    ),
    proprio="observation/effector_translation",
    language="codepoints(observation/instruction)",
    sources=_sources("12 language_table"),
    notes="The instruction is stored as int32 unicode codepoints, cut at the first NUL.",
)

STANFORD_HYDRA = Standardizer(
    name="stanford_hydra_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (HYDRA)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="action[3:6]",
        gripper=Gripper("action[6]", "invert"),
    ),
    proprio="concat(observation/state[0:3], observation/state[7:10], observation/state[-3:-2])",
    language=None,
    sources=_sources("13 stanford_hydra_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
)

AUSTIN_BUDS = Standardizer(
    name="austin_buds_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (BUDS)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="action[3:6]",
        gripper=Gripper("action[6]", "clip_invert"),
    ),
    proprio="observation/state[0:8]",
    language=None,
    sources=_sources("14 austin_buds_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
)

NYU_FRANKA_PLAY = Standardizer(
    name="nyu_franka_play_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (play data)",
    cameras=Cameras(primary="observation/image", secondary="observation/image_additional_view"),
    depth={"primary": "observation/depth", "secondary": "observation/depth_additional_view"},
    action=eef_delta(
        translation="action[-8:-5]",
        rotation="action[-5:-2]",
        gripper=Gripper("action[-2]", "clip"),
    ),
    proprio="observation/state[-6:]",
    language=None,
    sources=_sources("15 nyu_franka_play_dataset_converted_externally_to_rlds"),
    notes="The 15-D raw action holds joint velocities first; the EEF delta is action[-8:-2]. Language blanked as in Octo.",
)

FURNITURE_BENCH = Standardizer(
    name="furniture_bench_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (FurnitureBench)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="quat_to_euler(action[3:7])",
        gripper=Gripper("action[7]", "clip_invert"),
    ),
    proprio="concat(observation/state[0:7], observation/state[-1])",
    language="language_instruction",
    sources=_sources("16 furniture_bench_dataset_converted_externally_to_rlds"),
    notes="Rotation is a quaternion (x, y, z, w) in the raw action, converted to euler like Octo (tensorflow_graphics).",
)

UCSD_KITCHEN = Standardizer(
    name="ucsd_kitchen_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="xArm (UCSD kitchen)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[0:3]", rotation="action[3:6]", gripper=Gripper("action[6]", "as_is")
    ),
    proprio="observation/state[0:7]",
    language="language_instruction",
    sources=_sources("17 ucsd_kitchen_dataset_converted_externally_to_rlds"),
    notes="Octo drops the last raw action dim and keeps the gripper as stored (1 = open).",
)

AUSTIN_SAILOR = Standardizer(
    name="austin_sailor_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (SAILOR)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="action[3:6]",
        gripper=Gripper("action[6]", "clip_invert"),
    ),
    proprio="observation/state",
    language=None,
    sources=_sources("18 austin_sailor_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
)

AUSTIN_SIRIUS = Standardizer(
    name="austin_sirius_dataset_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (Sirius)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="action[3:6]",
        gripper=Gripper("action[6]", "clip_invert"),
    ),
    proprio="observation/state",
    language=None,
    sources=_sources("19 austin_sirius_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
)

BC_Z = Standardizer(
    name="bc_z",
    version="1.0.0",
    robot="Everyday Robots (BC-Z)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        # the first of the 10 future steps the dataset stores per step
        translation="action/future/xyz_residual[0:3]",
        rotation="action/future/axis_angle_residual[0:3]",
        gripper=Gripper("action/future/target_close[0]", "bool_closed"),
    ),
    proprio="concat(observation/present/xyz, observation/present/axis_angle, observation/present/sensed_close)",
    language=OBS_LANGUAGE,
    sources=_sources("20 bc_z"),
    notes="The rotation is an axis-angle residual, used as the rotation delta as Octo does (close to euler for small angles).",
)

DLR_EDAN = Standardizer(
    name="dlr_edan_shared_control_converted_externally_to_rlds",
    version="1.0.0",
    robot="DLR EDAN (wheelchair-mounted arm)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[0:3]", rotation="action[3:6]", gripper=Gripper("action[6]", "invert")
    ),
    proprio="observation/state",
    language="language_instruction",
    sources=_sources("21 dlr_edan_shared_control_converted_externally_to_rlds"),
)

IAMLAB_CMU_PICKUP_INSERT = Standardizer(
    name="iamlab_cmu_pickup_insert_converted_externally_to_rlds",
    version="1.0.0",
    robot="Franka Panda (IAM Lab pickup/insert)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="quat_to_euler(action[3:7])",
        gripper=Gripper("action[7]", "as_is"),
    ),
    proprio="concat(observation/state[0:7], observation/state[7:8])",
    language="language_instruction",
    sources=_sources("22 iamlab_cmu_pickup_insert_converted_externally_to_rlds"),
    notes="Rotation is a quaternion (x, y, z, w) in the raw action, converted to euler like Octo.",
)

UTAUSTIN_MUTEX = Standardizer(
    name="utaustin_mutex",
    version="1.0.0",
    robot="Franka Panda (MUTEX)",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="action[3:6]",
        gripper=Gripper("action[6]", "clip_invert"),
    ),
    proprio="observation/state[0:8]",
    language=None,
    sources=_sources("23 utaustin_mutex"),
    notes="Language blanked as in Octo.",
)

BERKELEY_FANUC = Standardizer(
    name="berkeley_fanuc_manipulation",
    version="1.0.0",
    robot="Fanuc Mate 200iD",
    cameras=Cameras(primary="observation/image", wrist="observation/wrist_image"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="action[3:6]",
        # no gripper action is stored: derived from the measured gripper state (1 = closed)
        gripper=Gripper("observation/state[6]", "invert"),
    ),
    proprio="concat(observation/state[0:6], observation/state[6:7])",
    language="language_instruction",
    sources=_sources("24 berkeley_fanuc_manipulation"),
)

CMU_STRETCH = Standardizer(
    name="cmu_stretch",
    version="1.0.0",
    robot="Hello Stretch (CMU)",
    cameras=Cameras(primary="observation/image"),
    action=eef_delta(
        translation="action[0:3]", rotation="action[3:6]", gripper=Gripper("action[6]", "as_is")
    ),
    proprio="concat(observation/state[0:3], zeros(3), observation/state[-1])",
    language="language_instruction",
    sources=_sources("25 cmu_stretch"),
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
    LANGUAGE_TABLE,
    STANFORD_HYDRA,
    AUSTIN_BUDS,
    NYU_FRANKA_PLAY,
    FURNITURE_BENCH,
    UCSD_KITCHEN,
    AUSTIN_SAILOR,
    AUSTIN_SIRIUS,
    BC_Z,
    DLR_EDAN,
    IAMLAB_CMU_PICKUP_INSERT,
    UTAUSTIN_MUTEX,
    BERKELEY_FANUC,
    CMU_STRETCH,
]
