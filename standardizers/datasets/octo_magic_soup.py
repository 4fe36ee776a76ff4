"""The 25 datasets of Octo's pretraining mixture (``oxe_magic_soup``), as datasheets: the 11 of
its ``rtx`` mixture in ``octo_rtx``, the other 14 here.

Conventions (camera keys, action layout, gripper rule, proprio, language source) follow Octo's
``octo/data/oxe/oxe_dataset_configs.py`` and ``oxe_standardization_transforms.py`` at
octo-models/octo@241fb35 (summarised row by row in shared/reference/oxe_standardization_facts.md,
"The 25 datasets of oxe_magic_soup"); raw keys and shapes come from the feature specs in the
project catalog (oxe_pipeline/io/catalog, built from shared/data/oxe_catalog/oxe_feature_specs.json).
Where we differ from Octo, the entry's ``notes`` say so. Motion declarations: the facts table's
ProprioEncoding column and the TFDS feature descriptions in the catalog, as in ``octo_rtx``.
"""

from standardizers.datasets import octo_rtx
from standardizers.datasets.octo_rtx import OBS_LANGUAGE, octo_sources
from standardizers.motion import GripperState, ProprioPose, Rotation, not_checkable
from standardizers.spec import Cameras, Gripper, Standardizer, eef_delta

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
    sources=octo_sources("12 language_table"),
    notes="The instruction is stored as int32 unicode codepoints, cut at the first NUL.",
    motion=ProprioPose(  # TFDS: effector_translation is the 2-D (x, y) effector position
        position=(0, 1, None), why_not="a planar pusher: no z, rotation or gripper"
    ),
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
    sources=octo_sources("13 stanford_hydra_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
    motion=ProprioPose(  # TFDS: state = xyz (3), quaternion (4), euler (3), joints, gripper (3)
        position=(0, 1, 2),
        rotation=Rotation("euler", 3),
        why_not="the polarity of the gripper state state[-3] is not published",
    ),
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
    sources=octo_sources("14 austin_buds_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
    motion=ProprioPose(  # TFDS: state = 7 joint angles, gripper position, EE matrix (16)
        gripper=GripperState(7, "open"), why_not="state[0:7] are joint angles (facts row 14: JOINT)"
    ),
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
    sources=octo_sources("15 nyu_franka_play_dataset_converted_externally_to_rlds"),
    notes="The 15-D raw action holds joint velocities first; the EEF delta is action[-8:-2]. Language blanked as in Octo.",
    motion=ProprioPose(  # TFDS: state = 7 joint angles, EE xyz (3), EE rpy (3)
        position=(0, 1, 2), rotation=Rotation("euler", 3), why_not="no gripper state in the proprio"
    ),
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
    sources=octo_sources("16 furniture_bench_dataset_converted_externally_to_rlds"),
    notes="Rotation is a quaternion (x, y, z, w) in the raw action, converted to euler like Octo (tensorflow_graphics).",
    motion=ProprioPose(  # facts row 16: state[:7] = xyz + quaternion (POS_QUAT), state[-1] the width
        position=(0, 1, 2), rotation=Rotation("quat_xyzw", 3), gripper=GripperState(7, "open")
    ),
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
    sources=octo_sources("17 ucsd_kitchen_dataset_converted_externally_to_rlds"),
    notes="Octo drops the last raw action dim and keeps the gripper as stored (1 = open).",
    motion=not_checkable(
        "state[0:7] are joint angles (TFDS: 21-D joint states; facts row 17: JOINT)"
    ),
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
    sources=octo_sources("18 austin_sailor_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
    motion=ProprioPose(  # TFDS: state = EE pos (3), EE quat, gripper (its opening width)
        position=(0, 1, 2), rotation=Rotation("quat_xyzw", 3), gripper=GripperState(7, "open")
    ),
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
    sources=octo_sources("19 austin_sirius_dataset_converted_externally_to_rlds"),
    notes="Language blanked as in Octo.",
    motion=ProprioPose(  # TFDS: state = 7 joint states + the gripper (the facts say POS_QUAT)
        gripper=GripperState(7, "open"),
        why_not="state[0:7] are joint angles by the TFDS description",
    ),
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
    sources=octo_sources("20 bc_z"),
    notes="The rotation is an axis-angle residual, used as the rotation delta as Octo does (close to euler for small angles).",
    motion=ProprioPose(  # TFDS: present/xyz, present/axis_angle, sensed_close (1 = closed)
        position=(0, 1, 2), rotation=Rotation("axis_angle", 3), gripper=GripperState(6, "closed")
    ),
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
    sources=octo_sources("21 dlr_edan_shared_control_converted_externally_to_rlds"),
    motion=ProprioPose(  # TFDS: state = EEF xyz (3), yaw/pitch/roll from scipy as_euler("zxy")
        position=(0, 1, 2),
        why_not="the orientation is scipy euler 'zxy', a convention this check does not read; "
        "state[6] is not described",
    ),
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
    sources=octo_sources("22 iamlab_cmu_pickup_insert_converted_externally_to_rlds"),
    notes="Rotation is a quaternion (x, y, z, w) in the raw action, converted to euler like Octo.",
    motion=not_checkable(
        "state[0:7] are joint angles (TFDS; facts row 22: JOINT); the polarity of the gripper "
        "status state[7] is not published"
    ),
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
    sources=octo_sources("23 utaustin_mutex"),
    notes="Language blanked as in Octo.",
    motion=ProprioPose(  # TFDS: state = 7 joint angles, gripper position, EE matrix (16)
        gripper=GripperState(7, "open"), why_not="state[0:7] are joint angles (facts row 23: JOINT)"
    ),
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
    sources=octo_sources("24 berkeley_fanuc_manipulation"),
    motion=ProprioPose(  # TFDS: state = 6 joint angles, gripper status; Octo inverts it: 1 = closed
        gripper=GripperState(6, "closed"),
        why_not="state[0:6] are joint angles (facts row 24: JOINT); the gripper action is derived "
        "from this state, so its check is circular",
    ),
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
    sources=octo_sources("25 cmu_stretch"),
    motion=ProprioPose(  # facts row 25: POS_EULER; TFDS: "3x robot joint angles/ee pos, gripper"
        position=(0, 1, 2),
        why_not="no rotation (zeros, as Octo); the polarity of the gripper position is not published",
    ),
)

ALL = [
    *octo_rtx.ALL,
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
