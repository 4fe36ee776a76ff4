"""Standardizers written as TOML/YAML files (`oxe convert --spec FILE`)."""

import textwrap

import numpy as np
import pytest
from oxe_cli import oxe

from oxe_pipeline.core.errors import SpecError
from oxe_pipeline.io import rlds
from oxe_pipeline.synth import samples
from standardizers.user_spec import load_spec_file

# A robot no built-in standardizer knows: quaternion rotation, +1 = closed gripper.
RAW_SPEC = {
    "steps/observation/front_cam": {
        "class": "Image",
        "dtype": "uint8",
        "shape": [96, 128, 3],
        "encoding": "jpeg",
    },
    "steps/observation/hand_cam": {
        "class": "Image",
        "dtype": "uint8",
        "shape": [64, 64, 3],
        "encoding": "png",
    },
    "steps/observation/joints": {"class": "Tensor", "dtype": "float32", "shape": [9]},
    "steps/command": {"class": "Tensor", "dtype": "float32", "shape": [8]},
    "steps/task": {"class": "Text", "dtype": "string", "shape": []},
    "steps/is_first": {"class": "Scalar", "dtype": "bool", "shape": []},
    "steps/is_last": {"class": "Scalar", "dtype": "bool", "shape": []},
    "steps/is_terminal": {"class": "Scalar", "dtype": "bool", "shape": []},
    "episode_metadata/episode_id": {"class": "Scalar", "dtype": "int32", "shape": []},
}

TOML = textwrap.dedent(
    """
    name = "my_lab_arm"
    version = "0.2.0"
    robot = "a lab arm"
    sources = ["the lab's README"]
    proprio = "observation/joints[0:7]"
    language = "task"

    [cameras]
    primary = "observation/front_cam"
    wrist = "observation/hand_cam"

    [action]
    translation = "command[0:3]"
    rotation = "quat_to_euler(command[3:7])"
    gripper = { source = "command[7]", rule = "clip_invert" }
    """
)


def _write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_user_spec_converts_a_dataset_no_builtin_knows(tmp_path):
    spec_file = _write(tmp_path, TOML)
    std = load_spec_file(spec_file)
    src = samples.generate_dataset(
        "my_lab_arm", str(tmp_path / "raw"), spec=RAW_SPEC, std=std, episodes={"train": 3}
    )
    out = oxe(
        "convert",
        "my_lab_arm",
        "--src",
        src,
        "--out",
        str(tmp_path / "std"),
        "--spec",
        spec_file,
        "--no-progress",
    )
    assert out.returncode == 0, out.stderr
    converted = rlds.open_source(str(tmp_path / "std" / "my_lab_arm" / "1.0.0"))
    parser = rlds.EpisodeParser(converted.features)
    canon = samples.canonical_episodes("my_lab_arm", split="train", count=3)
    for record, c in zip(rlds.read_records(converted.shards["train"][0].path), canon, strict=True):
        ep = parser.parse(record)
        np.testing.assert_allclose(ep["steps"]["action"], c.action, atol=1e-5)
        assert ep["steps"]["language_instruction"][0].decode() == c.instruction
        assert ep["episode_metadata"]["episode_metadata/standardizer"] == b"my_lab_arm"
        assert ep["episode_metadata"]["episode_metadata/has_image_wrist"]


def test_yaml_is_the_same(tmp_path):
    yaml_text = textwrap.dedent(
        """
        name: my_lab_arm
        cameras: {primary: observation/front_cam}
        action:
          translation: command[0:3]
          rotation: zeros(3)
          gripper: constant_open
        """
    )
    std = load_spec_file(_write(tmp_path, yaml_text, "spec.yaml"))
    assert std.action.grippers[0][1].rule == "constant_open" and std.language is None


@pytest.mark.parametrize(
    "broken, message",
    [
        (
            TOML.replace("translation =", "translaton ="),
            "unknown key 'translaton'; did you mean 'translation'",
        ),
        (TOML.replace("[cameras]", "[camera]"), "unknown key 'camera'; did you mean 'cameras'"),
        (
            TOML.replace('rule = "clip_invert"', 'rule = "clipinvert"'),
            "unknown gripper rule 'clipinvert'",
        ),
        (TOML.replace("command[0:3]", "command[0:3"), "missing"),
        (TOML.replace('primary = "observation/front_cam"\n', ""), None),
    ],
)
def test_spec_errors_name_the_key(tmp_path, broken, message):
    path = _write(tmp_path, broken)
    if message is None:  # wrist only is still valid
        assert load_spec_file(path).cameras.primary is None
        return
    with pytest.raises(SpecError, match=message):
        load_spec_file(path)


def test_spec_is_validated_against_the_source_before_work(tmp_path):
    std = load_spec_file(_write(tmp_path, TOML.replace("command[7]", "command[9]")))
    src = samples.generate_dataset(
        "my_lab_arm", str(tmp_path / "raw"), spec=RAW_SPEC, std=None, episodes={"train": 1}
    )
    source = rlds.open_source(src)
    with pytest.raises(SpecError, match="out of range"):
        std.validate_source(source.step_specs(), source.episode_specs())
