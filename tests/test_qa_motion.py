"""Motion QA: does each standardized action agree with the motion its proprio shows?

Every registered standardizer's generated sample (raw episodes made by the project's generator,
standardized in memory exactly as conversion does) must pass, or be "not checkable" with the
reason its datasheet declares; broken copies of datasheets (``dataclasses.replace``), reading
the raw data the *correct* standardizer wrote, must be flagged with the dimension named. The raw
proprio holds the canonical pose in the declared formats (``ProprioPose.proprio_of``: a
quaternion where the real dataset stores one), as the real data does.
"""

from __future__ import annotations

import dataclasses
import pickle
import zlib

import numpy as np
import pytest

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import OxeError, SpecError
from oxe_pipeline.io import catalog, rlds
from oxe_pipeline.stats import qa_motion
from oxe_pipeline.stats.qa_episode import EpisodeArrays, check_episode
from oxe_pipeline.stats.qa_motion_flags import motion_flags, plot_motion, thresholds
from oxe_pipeline.synth import samples, scene
from standardizers import registry
from standardizers.motion import ProprioPose
from standardizers.spec import Gripper, Standardizer
from standardizers.user_spec import standardizer_from_dict

BUILT_IN = {n: e for n, e in registry.entries().items() if isinstance(e, Standardizer)}
GENERATED = [n for n in BUILT_IN if n in set(catalog.names())]


def _episodes(name: str, writer: Standardizer, reader: Standardizer | None = None, count=6):
    """EpisodeArrays of ``count`` generated episodes: raw data written by ``writer`` (the
    correct standardizer, which lays the pose out in the proprio as the datasheet declares it),
    standardized by ``reader`` (default the same)."""
    spec = samples.resolve_spec(catalog.feature_spec(name), writer)
    out = []
    for i in range(count):
        rng = np.random.default_rng([0, zlib.crc32(name.encode()), i])
        canonical = scene.make_episode(rng, int(rng.integers(18, 27)))
        raw = samples.make_raw_episode(
            name, spec, writer, canonical, rng, split="train", index=i, render=False, flat=True
        )
        std = (reader or writer).standardize(raw, episode_id=str(i))
        out.append(EpisodeArrays(std["action"], std["proprio"]))
    return out


def _report(std: Standardizer, arrays) -> dict:
    acc = qa_motion.motion_accumulator(qa_motion.standardizer_layout(std))
    for a in arrays:
        acc.add(a)
    return qa_motion.motion_report(acc)


@pytest.fixture(scope="module")
def reports() -> dict[str, dict]:
    """The motion report of every generated built-in standardizer's sample."""
    return {name: _report(BUILT_IN[name], _episodes(name, BUILT_IN[name])) for name in GENERATED}


def test_every_shipped_standardizer_agrees_with_its_motion(reports, tmp_path):
    assert set(GENERATED) == set(BUILT_IN), "the generator covers every built-in standardizer"
    for name, report in reports.items():
        assert motion_flags(report) == [], name
        declared = BUILT_IN[name].motion
        assert declared is not None, f"{name} declares no motion (Standardizer.motion)"
        if not report["checkable"]:
            assert report["reason"], name  # "not checkable: <why>"
            continue
        for dim, d in report["dims"].items():
            if d["checkable"]:
                assert (d["lag"], d["follows"]) == (0, dim), (name, dim)
                assert abs(d["slope"] - 1) < 1e-3 and d["r2"] > 0.999, (name, dim, d)
            else:
                assert d["reason"], (name, dim)
        g = report["gripper"]
        if g["checkable"]:  # the opening lags the command a step (0: derived from the state)
            assert g["polarity"] == "agrees" and g["leads"] and g["lag"] in (0, 1), (name, g)
    checkable = {n for n, r in reports.items() if r["checkable"]}
    eef = {n for n, s in BUILT_IN.items() if s.action.encoding == "eef_delta"}
    assert checkable == {n for n in eef if BUILT_IN[n].motion.columns()}
    # the figure (one row per dataset): the same bytes from the same reports
    a, b = str(tmp_path / "a.png"), str(tmp_path / "b.png")
    plot_motion(list(reports.values())[:8], a)
    plot_motion(list(reports.values())[:8], b)
    assert files.read_bytes(a) == files.read_bytes(b) and files.read_bytes(a)[:4] == b"\x89PNG"


def _with_part(std: Standardizer, part: str, value) -> Standardizer:
    """A copy of a datasheet with one action part replaced."""
    parts = tuple((n, value if n == part else p, w) for n, p, w in std.action.parts)
    return dataclasses.replace(std, action=dataclasses.replace(std.action, parts=parts))


BROKEN = [
    # a flipped axis: x read negated
    (
        "fractal20220817_data",
        "translation",
        "concat(neg(action/world_vector[0]), action/world_vector[1:3])",
        [("QA101", "x")],
    ),
    # degrees for radians: the rotation 57.3x
    (
        "furniture_bench_dataset_converted_externally_to_rlds",
        "rotation",
        "scale(quat_to_euler(action[3:7]), 57.29578)",
        [("QA102", "yaw")],
    ),
    # an inverted gripper rule: droid's raw 1 = closed read as 1 = open
    ("droid", "gripper", Gripper("action_dict/gripper_position", "as_is"), [("QA104", "gripper")]),
    # a swapped frame: x and y exchanged
    (
        "bridge_dataset",
        "translation",
        "concat(delta(observation/state[1]), delta(observation/state[0]), "
        "delta(observation/state[2]))",
        [("QA103", "x"), ("QA103", "y")],
    ),
]


@pytest.mark.parametrize("name, part, value, expected", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_copy_is_flagged_naming_the_dimension(name, part, value, expected):
    correct = BUILT_IN[name]
    broken = _with_part(correct, part, value)
    found = motion_flags(_report(broken, _episodes(name, correct, reader=broken)))
    assert [(f["code"], f["dimension"]) for f in found] == expected
    for f in found:
        assert f["reason"].startswith(f"{f['code']} {f['flag']}: dataset {name}, field action[")
        assert f["dims"] == [
            ("x", "y", "z", "roll", "pitch", "yaw", "gripper").index(f["dimension"])
        ]


def test_an_action_one_step_late_is_flagged_as_a_lag():
    std = BUILT_IN["taco_play"]
    late = []
    for a in _episodes("taco_play", std):
        action = a.action.copy()
        action[1:, :6] = a.action[:-1, :6]  # each step carries the previous step's motion
        late.append(EpisodeArrays(action, a.proprio))
    report = _report(std, late)
    found = [(f["code"], f["dimension"]) for f in motion_flags(report)]
    assert found == [("QA105", d) for d in ("x", "y", "z", "yaw")]
    assert report["dims"]["x"]["lag"] == -1 and report["dims"]["x"]["r2"] > 0.99


def test_the_accumulator_merges_exactly_and_pickles():
    std = BUILT_IN["austin_sailor_dataset_converted_externally_to_rlds"]
    arrays = _episodes(std.name, std)
    whole = _report(std, arrays)
    layout = qa_motion.standardizer_layout(std)
    left, right = qa_motion.motion_accumulator(layout), qa_motion.motion_accumulator(layout)
    for a in arrays[:2]:
        left.add(a)
    for a in arrays[2:]:
        right.add(a)
    merged = pickle.loads(pickle.dumps(left)).merge(pickle.loads(pickle.dumps(right)))
    got = qa_motion.motion_report(merged)
    assert got["episodes"] == whole["episodes"] == 6 and got["steps"] == whole["steps"]
    for dim in ("x", "yaw"):
        for key in ("slope", "r2", "lag"):
            assert got["dims"][dim][key] == pytest.approx(whole["dims"][dim][key], abs=1e-9)
    assert got["gripper"]["r_by_lag"] == pytest.approx(whole["gripper"]["r_by_lag"], abs=1e-9)
    other = qa_motion.motion_accumulator(qa_motion.standardizer_layout(BUILT_IN["droid"]))
    with pytest.raises(OxeError, match="different layouts"):
        merged.merge(other)


def test_a_declaration_that_does_not_fit_the_data_is_not_checkable_saying_why():
    std = dataclasses.replace(
        BUILT_IN["bridge_dataset"], motion=ProprioPose(position=(0, 1, 9), why_not="")
    )
    report = _report(std, _episodes("bridge_dataset", BUILT_IN["bridge_dataset"], count=2))
    assert not report["checkable"] and "proprio column 9" in report["reason"]
    assert motion_flags(report) == []
    assert set(thresholds()) >= {"r2_min", "scale_tolerance", "lag_residual"}


def test_qa_reads_the_layout_of_a_converted_dataset(tmp_path):
    from oxe_pipeline import convert  # the Beam conversion, only for this end-to-end test

    src = samples.generate_dataset(
        "bridge_dataset", str(tmp_path / "raw"), episodes={"train": 4}, length=(18, 26)
    )
    options = convert.ConvertOptions(progress=False, image_size=(32, 32), wrist_size=(32, 32))
    path = convert.convert(BUILT_IN["bridge_dataset"], src, str(tmp_path / "std"), options).path
    layout = qa_motion.motion_layout(path)
    assert layout.pose == BUILT_IN["bridge_dataset"].motion and not layout.reason
    acc = qa_motion.motion_accumulator(layout)
    for i, episode in enumerate(rlds.iter_episodes(path, "train")):
        acc.add(check_episode(episode, layout.dataset, "train", i, layout.encoding)[1])
    report = qa_motion.motion_report(acc)
    assert report["checkable"] and report["episodes"] == 4 and motion_flags(report) == []
    assert report["dims"]["x"]["slope"] == pytest.approx(1, abs=1e-4)


def test_a_user_spec_declares_its_motion_and_a_record_carries_it(tmp_path):
    spec = {
        "name": "my_lab_pick",
        "cameras": {"primary": "observation/image"},
        "proprio": "observation/state[0:8]",
        "action": {
            "translation": "action[0:3]",
            "rotation": "action[3:6]",
            "gripper": {"source": "action[6]", "rule": "as_is"},
        },
        "motion": {
            "position": [0, 1, 2],
            "rotation": {"format": "quat_xyzw", "start": 3},
            "gripper": {"column": 7, "polarity": "closed"},
        },
    }
    std = standardizer_from_dict(spec, origin="my.toml")
    assert std.motion.rotation.columns == (3, 4, 5, 6) and std.motion.gripper.polarity == "closed"
    with pytest.raises(SpecError, match="unknown key 'polarty'"):
        standardizer_from_dict(
            {**spec, "motion": {"gripper": {"column": 7, "polarty": "x"}}}, origin="my.toml"
        )
    with pytest.raises(SpecError, match="unknown rotation format 'rpy'"):
        standardizer_from_dict(
            {**spec, "motion": {"rotation": {"format": "rpy", "start": 3}}}, origin="my.toml"
        )
    # a conversion record names a standardizer the registry lacks and carries its declaration
    for name, record in [
        ("my_lab_pick", {"motion": std.motion.as_json()}),
        ("unknown_lab", {}),
    ]:
        path = tmp_path / name / "1.0.0"
        path.mkdir(parents=True)
        record = {"standardizer": name, "action_encoding": "eef_delta", **record}
        files.write_json_atomically(str(path / "oxe_conversion.json"), record)
        layout = qa_motion.motion_layout(str(path))
        assert layout.dataset == name
        if record.get("motion"):
            assert layout.pose == std.motion and not layout.reason
        else:
            assert layout.pose is None and "not built in" in layout.reason


def test_real_bridge_commands_agree_with_the_achieved_motion_and_a_flip_is_caught(real_bridge):
    """On the real BridgeData V2 sample: the raw commanded action (not Octo's relabelling from
    the state) against the achieved motion passes, and the same copy with x negated is flagged."""
    std = BUILT_IN["bridge_dataset"]
    commanded = _with_part(std, "translation", "action[0:3]")
    commanded = dataclasses.replace(
        _with_part(commanded, "rotation", "action[3:6]"), drop_last_step=False
    )
    flipped = _with_part(commanded, "translation", "concat(neg(action[0]), action[1:3])")
    episodes = list(rlds.iter_episodes(real_bridge, "train"))
    for reader, expected in ((std, []), (commanded, []), (flipped, [("QA101", "x")])):
        arrays = [
            EpisodeArrays(s["action"], s["proprio"]) for s in map(reader.standardize, episodes)
        ]
        report = _report(reader, arrays)
        assert [(f["code"], f["dimension"]) for f in motion_flags(report)] == expected
        assert report["gripper"]["polarity"] == "agrees" and report["gripper"]["leads"]
    for d in report["dims"].values():  # the real commands: tracked, not exactly (R^2 < 1)
        assert d["checkable"] and d["lag"] == 0 and 0.5 <= d["r2"] < 0.99, d
