"""The declarative standardizer core, on hand-made raw episodes (no files)."""

import numpy as np
import pytest

from oxe_pipeline.core.errors import EpisodeError, SpecError
from oxe_pipeline.io.rlds import FeatureSpec
from standardizers.spec import Cameras, Gripper, Standardizer, eef_delta

STD = Standardizer(
    name="toy",
    version="0.1",
    robot="toy arm",
    cameras=Cameras(primary="observation/rgb", wrist="observation/hand"),
    action=eef_delta(
        translation="action[0:3]",
        rotation="concat(zeros(2), action[3])",
        gripper=Gripper("action[4]", "clip_invert"),
    ),
    proprio="observation/state[0:2]",
    language="language_instruction",
    sources=("test",),
)

SPECS = {
    "action": FeatureSpec("action", "Tensor", "float32", (5,)),
    "observation/rgb": FeatureSpec("observation/rgb", "Image", "uint8", (4, 4, 3), "jpeg"),
    "observation/hand": FeatureSpec("observation/hand", "Image", "uint8", (4, 4, 3), "jpeg"),
    "observation/state": FeatureSpec("observation/state", "Tensor", "float32", (3,)),
    "language_instruction": FeatureSpec("language_instruction", "Text", "string", ()),
}


def episode(action, state=None, language=None):
    t = len(action)
    return {
        "steps": {
            "action": np.asarray(action, np.float32),
            "observation/rgb": np.array([b"img"] * t, dtype=object),
            "observation/hand": np.array([b"img"] * t, dtype=object),
            "observation/state": np.asarray(
                state if state is not None else np.zeros((t, 3)), np.float32
            ),
            "language_instruction": np.array(language or [b"go"] * t, dtype=object),
            "is_first": np.zeros(t, bool),
            "is_last": np.zeros(t, bool),
        },
        "episode_metadata": {},
    }


def test_standardize_places_every_component():
    action = [[0.1, 0.2, 0.3, 0.5, 1.0], [0.4, 0.5, 0.6, -0.5, -1.0]]
    out = STD.standardize(episode(action, state=[[1, 2, 3], [4, 5, 6]]))
    np.testing.assert_allclose(
        out["action"],
        [[0.1, 0.2, 0.3, 0, 0, 0.5, 0.0], [0.4, 0.5, 0.6, 0, 0, -0.5, 1.0]],
        rtol=1e-6,
    )
    assert out["action"].dtype == np.float32 and out["proprio"].tolist() == [[1, 2], [4, 5]]
    assert out["language"] == ["go", "go"] and out["has_language"]
    assert out["is_first"].tolist() == [True, False] and out["is_last"].tolist() == [False, True]
    assert out["discount"].tolist() == [1, 1] and out["reward"].tolist() == [0, 0]


def test_align_gripper_off_keeps_raw_value():
    out = STD.standardize(episode([[0, 0, 0, 0, -1.0]]), align_gripper=False)
    assert out["action"][0, 6] == -1.0


def test_validate_names_missing_and_misshaped_fields():
    STD.validate_source(SPECS, {})
    missing = {k: v for k, v in SPECS.items() if k != "observation/state"}
    with pytest.raises(SpecError, match="steps/observation/state"):
        STD.validate_source(missing, {})
    short = dict(SPECS, action=FeatureSpec("action", "Tensor", "float32", (4,)))
    with pytest.raises(SpecError, match="action"):
        STD.validate_source(short, {})
    wrong_type = dict(
        SPECS, **{"observation/rgb": FeatureSpec("observation/rgb", "Tensor", "float32", (3,))}
    )
    with pytest.raises(SpecError, match="not an image"):
        STD.validate_source(wrong_type, {})
    wrong_lang = dict(
        SPECS, language_instruction=FeatureSpec("language_instruction", "Tensor", "float32", ())
    )
    with pytest.raises(SpecError, match="not a string"):
        STD.validate_source(wrong_lang, {})


def test_bad_episodes_name_the_field():
    with pytest.raises(EpisodeError, match="no steps"):
        STD.standardize(episode(np.zeros((0, 5))), split="train", episode_id="7")
    bad = np.zeros((3, 5))
    bad[1, 2] = np.nan
    with pytest.raises(EpisodeError) as err:
        STD.standardize(episode(bad), split="train", episode_id="7")
    assert (
        err.value.field == "action"
        and "NaN at step 1" in str(err.value)
        and "episode 7" in str(err.value)
    )
    bad[1, 2] = np.inf
    with pytest.raises(EpisodeError, match="Inf"):
        STD.standardize(episode(bad))
    with pytest.raises(EpisodeError, match="UTF-8") as err:
        STD.standardize(episode(np.zeros((1, 5)), language=[b"\xff\xfe"]))
    assert err.value.field == "language_instruction"


def test_gripper_outside_convention_is_an_error_not_a_silent_clip():
    std = Standardizer(
        **{
            **STD.__dict__,
            "action": eef_delta(
                translation="action[0:3]",
                rotation="zeros(3)",
                gripper=Gripper("action[4]", "invert"),
            ),
        }
    )
    with pytest.raises(EpisodeError, match="outside"):
        std.standardize(episode([[0, 0, 0, 0, -1.0]]))


def test_drop_last_step_and_delta():
    std = Standardizer(
        **{
            **STD.__dict__,
            "action": eef_delta(
                translation="delta(observation/state[0:3])",
                rotation="zeros(3)",
                gripper=Gripper(None, "constant_open"),
            ),
            "drop_last_step": True,
        }
    )
    out = std.standardize(episode(np.zeros((3, 5)), state=[[0, 0, 0], [1, 2, 3], [3, 3, 3]]))
    np.testing.assert_allclose(out["action"][:, :3], [[1, 2, 3], [2, 1, 0]])
    assert len(out["language"]) == 2 and out["is_last"].tolist() == [False, True]
    with pytest.raises(EpisodeError, match="1 step"):
        std.standardize(episode(np.zeros((1, 5))))


def test_definition_checks():
    with pytest.raises(SpecError, match="drop_last_step"):
        Standardizer(
            **{
                **STD.__dict__,
                "action": eef_delta(
                    translation="delta(action[0:3])",
                    rotation="zeros(3)",
                    gripper=Gripper(None, "constant_open"),
                ),
            }
        ).check_definition()
    with pytest.raises(SpecError, match="unknown gripper rule"):
        Standardizer(
            **{
                **STD.__dict__,
                "action": eef_delta(
                    translation="action[0:3]",
                    rotation="zeros(3)",
                    gripper=Gripper("action[4]", "flip"),
                ),
            }
        ).check_definition()
    with pytest.raises(SpecError, match="without images"):
        Standardizer(**{**STD.__dict__, "cameras": Cameras()}).check_definition()


# Episode-level features in the two layouts raw OXE datasets have: the RLDS builder template's
# ``episode_metadata`` dict, or the top level of the episode (kuka's ``success``).
TEMPLATE = {
    "episode_metadata/success": FeatureSpec("episode_metadata/success", "Tensor", "bool", ())
}
TOP_LEVEL = {"success": FeatureSpec("success", "Tensor", "bool", ())}


@pytest.mark.parametrize("written", ["success", "episode_metadata/success"])
@pytest.mark.parametrize("layout", [TEMPLATE, TOP_LEVEL], ids=["template", "top_level"])
def test_an_episode_field_is_found_in_either_layout(written, layout):
    path = next(iter(layout))
    std = Standardizer(
        **{
            **STD.__dict__,
            "keep_episode_if": written,
            "proprio": f"concat(observation/state[0:1], {written})",
        }
    )
    std.validate_source(SPECS, layout)
    assert std.proprio_dim(SPECS, layout) == 2
    ep = episode([[0, 0, 0, 0, 1.0]] * 2, state=[[5, 0, 0], [6, 0, 0]])
    ep["episode_metadata"] = {path: np.True_}
    assert std.standardize(ep)["proprio"].tolist() == [[5, 1], [6, 1]]


def test_an_episode_field_in_neither_layout_names_the_dataset_and_the_field():
    std = Standardizer(**{**STD.__dict__, "keep_episode_if": "success"})
    with pytest.raises(SpecError) as err:
        std.validate_source(
            SPECS, {"episode_metadata/file_path": TEMPLATE["episode_metadata/success"]}
        )
    msg = str(err.value)
    assert msg.startswith("toy: keep_episode_if reads the episode field 'success'")
    assert "success and episode_metadata/success" in msg and "--no-episode-filter" in msg
    text = {"success": FeatureSpec("success", "Text", "string", ())}
    with pytest.raises(SpecError, match="'success', which is string, not bool"):
        std.validate_source(SPECS, text)
    reads = Standardizer(**{**STD.__dict__, "proprio": "concat(observation/state[0:1], success)"})
    with pytest.raises(
        SpecError, match="toy: source has no feature 'steps/success' nor an episode"
    ):
        reads.validate_source(SPECS, {})
