"""The corpus of bad inputs, each with the behaviour it must get (issue: reliability).

Every case ends with a clear error naming the dataset, split, episode and field, exit code 2,
no output a reader could take for a finished dataset, and an untouched source. With
``--on-bad-episode skip`` the bad episodes are reported in bad_episodes.json and counted. Bad
runs (unknown names, spec typos, an output holding another dataset, two writers, a full disk)
and kills are tests/test_reliability_runs.py.
"""

import json
import os

import numpy as np
import pytest
from oxe_cli import oxe
from reliability_common import (
    BRIDGE,
    assert_clean_failure,
    assert_nothing_published,
    convert_cli,
    make_source,
    shard_of,
    tree_digest,
)

from oxe_pipeline import convert, stats
from oxe_pipeline.synth import samples
from standardizers import registry

# ---------------------------------------------------------------------------- the corpus


def test_truncated_shard(tmp_path):
    src = make_source(tmp_path)
    shard = shard_of(src)
    with open(shard, "r+b") as f:
        f.truncate(os.path.getsize(shard) - 50)
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert_clean_failure(out, tmp_path, src, before, episode=3, field="record")
    assert "truncated" in out.stderr
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr  # one clear line


def _corrupt_record(src: str, index: int) -> None:
    shard = shard_of(src)
    offsets = __import__("oxe_pipeline.io.tfrecord", fromlist=["x"]).record_offsets(shard)
    off, length = offsets[index]
    with open(shard, "r+b") as f:
        f.seek(off + length // 2)
        byte = f.read(1)
        f.seek(off + length // 2)
        f.write(bytes([byte[0] ^ 0xFF]))


def test_corrupt_record_fails_naming_it(tmp_path):
    src = make_source(tmp_path)
    _corrupt_record(src, 1)
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert_clean_failure(out, tmp_path, src, before, episode=1, field="record")
    assert "CRC" in out.stderr


def test_corrupt_record_skipped_is_reported_and_counted(tmp_path):
    src = make_source(tmp_path)
    _corrupt_record(src, 1)
    out = convert_cli(src, str(tmp_path / "out"), "--on-bad-episode", "skip")
    assert out.returncode == 0, out.stderr
    path = str(tmp_path / "out" / BRIDGE / "1.0.0")
    report = json.load(open(os.path.join(path, "bad_episodes.json")))
    assert (
        report["num_skipped"] == 1
        and report["episodes"][0]["episode"] == "1"
        and "CRC" in report["episodes"][0]["reason"]
    )
    assert "skipped 1 bad episode" in out.stdout
    st, _ = stats.load_statistics(path)
    assert st["num_skipped"] == 1 and st["num_trajectories"] == 3


def test_truncation_skipped_reports_every_lost_episode(tmp_path):
    src = make_source(tmp_path)
    shard = shard_of(src)
    offsets = __import__("oxe_pipeline.io.tfrecord", fromlist=["x"]).record_offsets(shard)
    with open(shard, "r+b") as f:
        f.truncate(offsets[2][0] + 10)  # record 2 cut short: 2 and 3 are lost
    out = convert_cli(src, str(tmp_path / "out"), "--on-bad-episode", "skip")
    assert out.returncode == 0, out.stderr
    report = json.load(open(tmp_path / "out" / BRIDGE / "1.0.0" / "bad_episodes.json"))
    assert [e["episode"] for e in report["episodes"]] == ["2", "3"]


def test_missing_feature(tmp_path):
    src = make_source(tmp_path)
    path = os.path.join(src, "features.json")
    text = open(path).read().replace('"state"', '"joint_state"')
    open(path, "w").write(text)
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert out.returncode == 2 and "no feature 'steps/observation/state'" in out.stderr
    assert BRIDGE in out.stderr and "every episode of split(s) train" in out.stderr
    assert_nothing_published(str(tmp_path / "out"))
    assert tree_digest(src) == before


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda f: f["steps"]["sequence"]["feature"]["featuresDict"]["features"]["action"][
                "tensor"
            ]["shape"].update(dimensions=["5"]),
            "action",
        ),
        (
            lambda f: f["steps"]["sequence"]["feature"]["featuresDict"]["features"]["observation"][
                "featuresDict"
            ]["features"]["state"]["tensor"].update(dtype="string"),
            "observation/state",
        ),
    ],
    ids=["wrong_shape", "wrong_dtype"],
)
def test_wrong_dtype_or_shape(tmp_path, edit, message):
    src = make_source(tmp_path)
    path = os.path.join(src, "features.json")
    features = json.load(open(path))
    edit(features["featuresDict"]["features"])
    json.dump(features, open(path, "w"))
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert out.returncode == 2 and message in out.stderr, out.stderr
    assert BRIDGE in out.stderr and "every episode of split(s) train" in out.stderr, out.stderr
    assert_nothing_published(str(tmp_path / "out"))
    assert tree_digest(src) == before


def _set(path):
    def mutate(raw, split, index):
        if index == 2:
            node = raw["steps"]
            *parents, leaf = path.split("/")
            for p in parents:
                node = node[p]
            node[leaf] = mutate.value(node[leaf])
        return raw

    return mutate


def _with_nan(values):
    values = np.array(values, copy=True)
    values[3, 1] = np.nan
    return values


def _with_nan_in_gripper(values):
    values = np.array(values, copy=True)
    values[3, 6] = np.nan
    return values


def _with_inf(values):
    values = np.array(values, copy=True)
    values[1, 0] = np.inf
    return values


@pytest.mark.parametrize(
    "path, change, field, words",
    [
        ("observation/state", _with_nan, "observation/state", "NaN at step"),
        ("observation/state", _with_inf, "observation/state", "Inf at step"),
        ("action", _with_nan_in_gripper, "action", "NaN at step 3"),
    ],
    ids=["nan_proprio", "inf_proprio", "nan_gripper"],
)
def test_nan_or_inf(tmp_path, path, change, field, words):
    mutate = _set(path)
    mutate.value = change
    src = make_source(tmp_path, mutate=mutate)
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert_clean_failure(out, tmp_path, src, before, episode=2, field=field)
    assert words in out.stderr


@pytest.mark.parametrize(
    "change, words", [(_with_nan, "NaN at step 3"), (_with_inf, "Inf at step 1")]
)
def test_nan_or_inf_in_the_translation(tmp_path, change, words):
    # bridge relabels dims 0-5 from the state (its raw dims 0-5 are not read), so this case
    # uses taco_play, whose translation and rotation are read from the raw action itself
    def mutate(raw, split, index):
        if index == 2:
            raw["steps"]["action"]["rel_actions_world"] = change(
                raw["steps"]["action"]["rel_actions_world"]
            )
        return raw

    src = make_source(tmp_path, mutate=mutate, name="taco_play")
    before = tree_digest(src)
    out = oxe("convert", "taco_play", "--src", src, "--out", str(tmp_path / "out"), "--no-progress")
    err = out.stderr
    assert out.returncode == 2 and "dataset 'taco_play', split 'train', episode 2" in err, err
    assert "field 'action/rel_actions_world'" in err and words in err, err
    assert_nothing_published(str(tmp_path / "out"), "taco_play")
    assert tree_digest(src) == before


def test_empty_episode(tmp_path):
    def mutate(raw, split, index):
        if index == 1:
            raw["steps"] = {k: _empty(v) for k, v in raw["steps"].items()}
        return raw

    src = make_source(tmp_path, mutate=mutate)
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert_clean_failure(out, tmp_path, src, before, episode=1, field="steps")
    assert "no steps" in out.stderr


def _empty(v):
    if isinstance(v, dict):
        return {k: _empty(x) for k, x in v.items()}
    if isinstance(v, list):
        return []
    return np.asarray(v)[:0]


def test_single_step_episode(tmp_path):
    src = make_source(tmp_path, episodes=2, length=(1, 1))
    before = tree_digest(src)
    # bridge relabels actions from the next state: a single step cannot be standardized
    out = convert_cli(src, str(tmp_path / "out"))
    assert_clean_failure(out, tmp_path, src, before, episode=0, field="steps")
    assert "1 step" in out.stderr
    # a dataset whose actions stand alone keeps it, with a warning in the report
    taco = samples.generate_dataset(
        "taco_play", str(tmp_path / "raw_taco"), episodes={"train": 2}, length=(1, 1)
    )
    result = convert.convert(
        registry.get("taco_play"),
        taco,
        str(tmp_path / "out_taco"),
        convert.ConvertOptions(progress=False),
    )
    assert (
        result.episodes == {"train": 2}
        and len(result.warnings) == 2
        and "single-step" in result.warnings[0]["reason"]
    )
    conv = json.load(open(os.path.join(result.path, "oxe_conversion.json")))
    assert len(conv["warnings"]) == 2


def test_image_that_does_not_decode(tmp_path):
    def mutate(raw, split, index):
        if index == 3:
            frames = list(raw["steps"]["observation"]["image_0"])
            frames[2] = b"\xff\xd8 not a jpeg"
            raw["steps"]["observation"]["image_0"] = frames
        return raw

    src = make_source(tmp_path, mutate=mutate)
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert_clean_failure(out, tmp_path, src, before, episode=3, field="observation/image_0")
    assert "step 2" in out.stderr


def test_language_that_is_not_utf8(tmp_path):
    def mutate(raw, split, index):
        if index == 0:
            n = len(raw["steps"]["language_instruction"])
            raw["steps"]["language_instruction"] = [b"put \xff\xfe cup"] * n
        return raw

    src = make_source(tmp_path, mutate=mutate)
    before = tree_digest(src)
    out = convert_cli(src, str(tmp_path / "out"))
    assert_clean_failure(out, tmp_path, src, before, episode=0, field="language_instruction")
    assert "UTF-8" in out.stderr


def test_skip_mode_reports_every_bad_episode_kind(tmp_path):
    def mutate(raw, split, index):
        obs = raw["steps"]["observation"]
        if index == 1:
            obs["state"] = _with_nan(obs["state"])
        if index == 2:
            obs["image_0"] = [b"not a jpeg", *list(obs["image_0"])[1:]]
        if index == 4:
            n = len(raw["steps"]["language_instruction"])
            raw["steps"]["language_instruction"] = [b"\xff\xfe"] * n
        if index == 5:
            raw["steps"] = {k: _empty(v) for k, v in raw["steps"].items()}
        return raw

    src = make_source(tmp_path, mutate=mutate, episodes=6)
    out = convert_cli(src, str(tmp_path / "out"), "--on-bad-episode", "skip")
    assert out.returncode == 0, out.stderr
    path = tmp_path / "out" / BRIDGE / "1.0.0"
    report = json.load(open(path / "bad_episodes.json"))
    got = {(e["episode"].split(" ")[0], e["field"]) for e in report["episodes"]}
    assert got == {
        ("1", "observation/state"),
        ("2", "observation/image_0"),
        ("4", "language_instruction"),
        ("5", "steps"),
    }
    assert all(e["dataset"] == BRIDGE and e["reason"] for e in report["episodes"])
    st, _ = stats.load_statistics(str(path))
    assert st["num_skipped"] == 4 and st["num_trajectories"] == 2
