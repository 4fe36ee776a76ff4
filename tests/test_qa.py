"""`oxe qa` (oxe_pipeline/stats/qa.py): per-episode data-quality flags of standardized datasets.

Generated datasets with planted defects (oxe_pipeline/synth/defects.py) are converted and
checked: every flag is found with precision and recall >= 0.9 against the ground truth; clean
data gets no flags; a dataset copied under another name is all duplicates of the original;
the JSON / parquet contract, stale documents, the query helpers, the CLI; then the checks
themselves as properties over dtypes and ranges."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import settings

from oxe_pipeline import convert
from oxe_pipeline.app.cli import main
from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import EpisodeError, OutputError, OxeError, SpecError
from oxe_pipeline.io import image_codec, rlds
from oxe_pipeline.stats import dataset_fingerprint, qa, qa_episode
from oxe_pipeline.stats import qa_checks as checks
from oxe_pipeline.synth import defects, samples
from standardizers import registry

OPTIONS = convert.ConvertOptions(progress=False, image_size=(64, 64), wrist_size=(32, 32))
EPISODES = {"train": 32, "val": 4}
PLANTED = {
    "duplicate": 3,
    "idle": 3,
    "blank_frames": 3,
    "frozen_frames": 2,
    "placeholder_instruction": 3,
    "short": 2,
    "outlier_action": 2,
    "static_gripper": 2,
    "clipped": 2,
    "action_jump": 2,
    "frozen_proprio": 2,
}
SETTINGS = settings(max_examples=60, deadline=None)


def _convert(name: str, src: str, data_dir: str) -> str:
    return convert.convert(registry.get(name), src, data_dir, OPTIONS).path


def _dataset(data_dir: str, name: str) -> str:
    """DATA_DIR/NAME/VERSION of the one version converted there (lock files are hidden)."""
    (version,) = [v for v in os.listdir(os.path.join(data_dir, name)) if not v.startswith(".")]
    return os.path.join(data_dir, name, version)


def _flags(doc: dict) -> dict[tuple[str, int], set[str]]:
    return {(e["split"], e["index"]): set(e["flags"]) for e in doc["episodes"]}


@pytest.fixture(scope="module", params=["fractal20220817_data", "taco_play"])
def planted(request, tmp_path_factory):
    """A converted dataset with every kind of defect planted (taco_play: camera defects on the
    primary and the wrist camera in turn), checked once: (path, truth, run summary)."""
    name = request.param
    base = tmp_path_factory.mktemp(f"qa_{name}")
    roles = ("primary", "wrist") if name == "taco_play" else ("primary",)
    plan = defects.plan_defects(EPISODES, PLANTED, seed=1)
    src, truth = defects.generate_with_defects(
        name, str(base / "raw"), plan, roles=roles, episodes=EPISODES, seed=1
    )
    assert defects.read_truth(src) == truth
    path = _convert(name, src, str(base / "std"))
    return path, truth, qa.run_qa(path, progress=False)


@pytest.fixture(scope="module")
def clean_dir(tmp_path_factory):
    """A data dir of two clean converted datasets (fractal: no wrist camera, taco: a wrist)."""
    base = tmp_path_factory.mktemp("qa_clean")
    for name, n in (("fractal20220817_data", 16), ("taco_play", 8)):
        src = samples.generate_dataset(name, str(base / "raw"), episodes={"train": n}, seed=2)
        _convert(name, src, str(base / "std"))
    return str(base / "std")


# --------------------------------------------------------------------------- what it finds


def test_planted_defects_are_found_with_precision_and_recall_of_090(planted):
    path, truth, _ = planted
    got = _flags(qa.load_qa(path))
    assert set(got) == {(s, i) for s, n in EPISODES.items() for i in range(n)}
    planted = {f for v in truth.values() for f in v}
    assert planted == set(qa.FLAGS) - {"near_duplicate"}  # easy copies are exact duplicates
    for flag in qa.FLAGS:
        want = {k for k, v in truth.items() if flag in v}
        have = {k for k, v in got.items() if flag in v}
        if not want:
            assert not have, (flag, have)
            continue
        hits = len(want & have)
        precision, recall = hits / max(len(have), 1), hits / len(want)
        assert precision >= 0.9 and recall >= 0.9, (flag, precision, recall, want ^ have)


def test_duplicates_point_at_the_first_clean_copy_and_idle_stretches_are_recorded(planted):
    path, _, _ = planted
    name = qa.dataset_name(path)
    plan = defects.plan_defects(EPISODES, PLANTED, seed=1)
    doc = qa.load_qa(path)
    by_slot = {(e["split"], e["index"]): e for e in doc["episodes"]}
    for slot, defect in plan.items():
        ep = by_slot[slot]
        if defect.kind == "duplicate":
            assert ep["duplicate_of"] == f"{name}/{defect.source[0]}/{defect.source[1]}"
            assert by_slot[defect.source]["flags"] == []  # the first occurrence is kept
        if defect.kind == "idle":  # 10 held steps (the easy level): one zero-action run
            assert [e - s for s, e in ep["idle_steps"]] == [10], ep
    ranges = qa.idle_ranges(doc)
    idle = {(s, i) for s, eps in ranges.items() for i in eps}
    assert {k for k, d in plan.items() if d.kind == "idle"} <= idle
    assert doc["summary"]["idle_steps"] == sum(
        e - s for eps in ranges.values() for r in eps.values() for s, e in r
    )


def test_clean_data_gets_no_flags(clean_dir):
    summary = qa.run_qa(clean_dir, progress=False)
    assert [d["dataset"] for d in summary["datasets"]] == ["fractal20220817_data", "taco_play"]
    assert summary["total"]["num_episodes"] == 24
    assert sum(summary["total"]["flagged"].values()) == 0, summary["total"]
    assert summary["total"]["idle_steps"] == 0
    # the summary goes into the data dir; fractal's padded wrist camera is not blank
    assert os.path.isfile(os.path.join(clean_dir, "qa_summary.txt"))
    assert os.path.getsize(os.path.join(clean_dir, "qa_summary.png")) > 1000


def test_a_dataset_copied_under_another_name_is_all_duplicates(clean_dir, tmp_path):
    data_dir = str(tmp_path / "std")
    shutil.copytree(clean_dir, data_dir)
    original = os.path.join(data_dir, "fractal20220817_data")
    shutil.copytree(original, os.path.join(data_dir, "fractal_copy"))
    summary = qa.run_qa(data_dir, progress=False)
    assert [d["dataset"] for d in summary["datasets"]] == [
        "fractal20220817_data",
        "fractal_copy",
        "taco_play",
    ]
    copy = qa.load_qa(_dataset(data_dir, "fractal_copy"))
    assert all(e["flags"] == ["duplicate"] for e in copy["episodes"])
    assert [e["duplicate_of"] for e in copy["episodes"]] == [
        f"fractal20220817_data/train/{i}" for i in range(16)
    ]
    first = qa.load_qa(_dataset(data_dir, "fractal20220817_data"))
    assert first["summary"]["flagged"]["duplicate"] == 0


# -------------------------------------------------------------------------------- contract


def test_json_and_parquet_follow_the_contract(planted):
    import polars as pl

    path, _, summary = planted
    with open(os.path.join(path, qa.QA_FILE)) as f:
        doc = json.load(f)
    keys = {"qa_version", "dataset", "fingerprint", "declared", "flag_codes", "thresholds"}
    keys |= {"summary", "episodes", "dataset_findings", "motion"}
    assert set(doc) == keys
    assert doc["qa_version"] == 1 and doc["dataset"] == qa.dataset_name(path)
    assert doc["fingerprint"] == dataset_fingerprint(path)[0]
    assert doc["thresholds"]["idle_motion_norm"] == checks.IDLE_MOTION_NORM
    assert set(doc["summary"]) == {
        "num_episodes",
        "num_steps",
        "flagged",
        "idle_steps",
        "dataset_flagged",
    }
    # dataset-level findings: each a stable code, a severity and one line naming the dataset
    for f in doc["dataset_findings"]:
        assert qa.FLAG_CODES[f["flag"]] == (f["code"], f["severity"])
        assert f["reason"].startswith(f"{f['code']} {f['flag']}: dataset {doc['dataset']}")
    found = [f["flag"] for f in doc["dataset_findings"]]
    assert doc["summary"]["dataset_flagged"] == {k: found.count(k) for k in sorted(set(found))}
    assert doc["motion"]["dataset"] == doc["dataset"] or "dims" in doc["motion"]
    assert set(doc["summary"]["flagged"]) == set(qa.FLAGS)
    keys = {"split", "index", "num_steps", "flags", "idle_steps", "duplicate_of", "reasons"}
    assert all(set(e) == keys for e in doc["episodes"])
    name = doc["dataset"]
    for e in doc["episodes"]:  # one line per finding: code, flag, dataset, episode, field
        for flag in set(e["flags"]) - {"duplicate", "near_duplicate"}:
            code = qa.FLAG_CODES[flag][0]
            lines = [r for r in e["reasons"] if r.startswith(f"{code} {flag}: dataset {name}, ")]
            assert lines, (flag, e)
            for line in lines:
                assert f"episode {e['split']}/{e['index']}, step" in line and ", field " in line
    # index is the position in shard order, as rlds.iter_episodes yields the split
    for split in EPISODES:
        lengths = [len(ep["steps"]["action"]) for ep in rlds.iter_episodes(path, split)]
        eps = [e for e in doc["episodes"] if e["split"] == split]
        assert [e["index"] for e in eps] == list(range(len(lengths)))
        assert [e["num_steps"] for e in eps] == lengths
    for flag in qa.FLAGS:
        assert doc["summary"]["flagged"][flag] == sum(flag in e["flags"] for e in doc["episodes"])
    table = pl.read_parquet(os.path.join(path, qa.QA_TABLE))
    assert table.height == len(doc["episodes"])
    assert table["flags"].to_list() == [e["flags"] for e in doc["episodes"]]
    assert table["duplicate_of"].to_list() == [e["duplicate_of"] for e in doc["episodes"]]
    assert table["flag_idle"].to_list() == ["idle" in e["flags"] for e in doc["episodes"]]
    assert (table["outlier_steps"] > 0).to_list() == table["flag_outlier_action"].to_list()
    (row,) = summary["datasets"]
    assert row["qa_json"] == os.path.join(path, qa.QA_FILE)
    assert {k: row[k] for k in doc["summary"]} == doc["summary"]
    text = open(summary["summary_text"]).read()
    assert all(flag in text for flag in qa.FLAGS)


def test_load_qa_none_then_stale_after_the_data_changes(clean_dir, copy_of):
    path = copy_of(_dataset(clean_dir, "taco_play"))
    if os.path.exists(os.path.join(path, qa.QA_FILE)):  # another test checked clean_dir
        os.remove(os.path.join(path, qa.QA_FILE))
    assert qa.load_qa(path) is None
    qa.run_qa(path, progress=False)
    assert qa.load_qa(path)["dataset"] == "taco_play"
    shard = next(f for f in sorted(os.listdir(path)) if ".tfrecord-" in f)
    with open(os.path.join(path, shard), "ab") as f:
        f.write(b"\0")
    with pytest.raises(OxeError, match=r"dataset taco_play: .*oxe_qa.json is stale"):
        qa.load_qa(path)


def test_excluded_episodes_and_idle_ranges(planted):
    path, truth, _ = planted
    doc = qa.load_qa(path)
    excluded = qa.excluded_episodes(doc, ["duplicate", "short"])
    want: dict[str, set[int]] = {}
    for (s, i), flags in truth.items():
        if flags & {"duplicate", "short"}:
            want.setdefault(s, set()).add(i)
    assert excluded == {s: sorted(ix) for s, ix in want.items()}
    assert qa.excluded_episodes(doc, []) == {}
    with pytest.raises(SpecError, match="unknown QA flag.*idel.*known: idle, duplicate"):
        qa.excluded_episodes(doc, ["idel"])
    ranges = qa.idle_ranges(doc)
    assert all(isinstance(i, int) and r for eps in ranges.values() for i, r in eps.items())


def test_out_dir_and_an_unwritable_dataset(clean_dir, tmp_path, monkeypatch):
    path = _dataset(clean_dir, "taco_play")
    monkeypatch.setattr(qa, "_writable", lambda p: False)
    with pytest.raises(OutputError, match="dataset taco_play at .* not writable: give --out"):
        qa.run_qa(path, progress=False)
    out = str(tmp_path / "qa")
    summary = qa.run_qa(path, out=out, progress=False)
    version = os.path.basename(path)
    assert summary["datasets"][0]["qa_json"] == os.path.join(out, "taco_play", version, qa.QA_FILE)
    assert os.path.isfile(os.path.join(out, "qa_summary.png"))
    doc = qa.load_qa(path, qa_file=summary["datasets"][0]["qa_json"])
    assert doc["summary"]["num_episodes"] == 8


def test_cli_json_and_errors(clean_dir, tmp_path):
    path = _dataset(clean_dir, "fractal20220817_data")
    out = str(tmp_path / "cli")
    r = CliRunner().invoke(main, ["qa", path, "--out", out, "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["datasets"][0]["dataset"] == "fractal20220817_data"
    assert summary["total"]["num_episodes"] == 16 and "ep/s" in r.stderr  # the progress bar
    r = CliRunner().invoke(main, ["qa", path, "--out", out, "--no-progress"])
    assert r.exit_code == 0 and "placeholder_instruction" in r.stdout and "ep/s" not in r.stderr
    r = CliRunner().invoke(main, ["qa", str(tmp_path / "nothing"), "--no-progress"])
    assert r.exit_code == 2 and "no standardized dataset" in r.stderr


def test_bad_episode_errors_name_dataset_split_episode_and_field():
    good = image_codec.encode_jpeg(np.full((16, 16, 3), 90, np.uint8))
    ep = {
        "steps": {
            schema.ACTION_KEY: np.zeros((3, 7), np.float32),
            schema.LANGUAGE_KEY: [b"pick"] * 3,
            schema.observation_image_key("primary"): [b"not a jpeg", good, good],
        },
        "episode_metadata": {schema.image_flag_path("primary"): True},
    }
    with pytest.raises(EpisodeError) as err:
        qa.check_episode(ep, "ds", "train", 4, "eef_delta")
    msg = str(err.value)
    assert "'ds'" in msg and "'train'" in msg and "episode 4" in msg and "image_primary" in msg
    ep["steps"][schema.ACTION_KEY] = np.array([[0.0] * 7, [np.nan] * 7, [0.0] * 7])
    with pytest.raises(EpisodeError, match="field 'action': non-finite action at step 1"):
        qa.check_episode(ep, "ds", "train", 4, "eef_delta")
    # a padded camera (flag False) is not read at all, so it cannot be a defect
    ep["steps"][schema.ACTION_KEY] = np.zeros((3, 7))
    ep["episode_metadata"][schema.image_flag_path("primary")] = False
    record, arrays = qa.check_episode(ep, "ds", "train", 4, "eef_delta")
    assert record.flags == {"idle"} and record.idle_steps == [(0, 3)]
    qa_episode.dataset_pass("ds", "eef_delta", [record], [arrays])  # no gripper ever moves
    assert record.flags == {"idle", "static_gripper"}


def test_workers_give_the_same_files_byte_for_byte(clean_dir, tmp_path):
    """`oxe qa --workers 2` (shards checked on 2 processes) writes what one process writes,
    duplicates across datasets included."""
    data_dir = str(tmp_path / "std")
    shutil.copytree(clean_dir, data_dir)
    shutil.copytree(
        os.path.join(data_dir, "fractal20220817_data"), os.path.join(data_dir, "fractal_copy")
    )
    outs = {}
    for workers in (1, 2):
        out = tmp_path / f"qa_{workers}"
        qa.run_qa(data_dir, out=str(out), progress=False, workers=workers)
        outs[workers] = {
            str(p.relative_to(out)): p.read_bytes()
            for p in sorted(out.rglob("*"))
            if p.is_file() and p.suffix in (".json", ".parquet")  # the summary names its folder
        }
    assert len(outs[1]) == 6 and outs[1] == outs[2]
    copy = json.loads(outs[2]["fractal_copy/0.1.0/oxe_qa.json"])
    assert copy["summary"]["flagged"]["duplicate"] == 16


@pytest.mark.parametrize(
    "name", ["viola", "austin_buds_dataset_converted_externally_to_rlds", "utaustin_mutex"]
)
def test_a_standardizers_declared_design_is_reported_once_not_per_episode(name, tmp_path):
    """These standardizers blank the language on purpose (as Octo does): the dataset's QA
    says so once ("declared") and no episode is flagged placeholder_instruction for it."""
    src = samples.generate_dataset(name, str(tmp_path / "raw"), episodes={"train": 6}, seed=3)
    path = _convert(name, src, str(tmp_path / "std"))
    summary = qa.run_qa(path, progress=False)
    doc = qa.load_qa(path)
    assert "no_language" in doc["declared"]
    assert doc["summary"]["flagged"]["placeholder_instruction"] == 0
    assert "declared by its standardizer" in open(summary["summary_text"]).read()


def test_a_gripper_the_standardizer_does_not_record_is_declared_not_static(tmp_path):
    """language_table pushes: its standardizer declares no gripper (Gripper(None,
    "constant_open")), so the QA says "no_gripper" once and no episode is static_gripper."""
    name = "language_table"
    src = samples.generate_dataset(name, str(tmp_path / "raw"), episodes={"train": 4}, seed=3)
    path = _convert(name, src, str(tmp_path / "std"))
    qa.run_qa(path, progress=False)
    doc = qa.load_qa(path)
    assert "no_gripper" in doc["declared"] and "no_language" not in doc["declared"]
    assert doc["summary"]["flagged"]["static_gripper"] == 0, doc["summary"]


@pytest.mark.parametrize(
    "name, declared",
    [
        ("language_table", {"no_gripper", "no_wrist_camera"}),
        ("roboturk", {"no_proprio", "no_wrist_camera"}),
        ("taco_play", set()),
        ("not_a_registered_standardizer", set()),
    ],
)
def test_declared_design_reads_the_record_and_the_registrys_standardizer(name, declared):
    std = registry.entries().get(name)
    conversion = {"standardizer": name}
    if std is not None:  # what convert records of it
        conversion.update(cameras={"wrist": std.cameras.wrist}, language=std.language)
    assert set(qa_episode.declared_design(conversion)) - {"no_language"} == declared


def test_a_blank_instruction_in_a_dataset_with_language_is_still_flagged(planted):
    path, truth, _ = planted
    doc = qa.load_qa(path)
    assert "no_language" not in doc["declared"]
    want = {k for k, v in truth.items() if "placeholder_instruction" in v}
    assert want and want <= {k for k, v in _flags(doc).items() if "placeholder_instruction" in v}


def test_fail_on_gates_ci_by_severity(planted, clean_dir, tmp_path):
    """--fail-on SEVERITY exits 1 when a flag of that severity or worse was found, naming the
    flags and their codes; clean data passes."""
    path, truth, summary = planted
    worst = {qa.FLAG_CODES[f][1] for f, n in summary["total"]["flagged"].items() if n}
    assert "error" in worst  # the planted defects include blank frames and short episodes
    r = CliRunner().invoke(
        main, ["qa", path, "--out", str(tmp_path / "p"), "--no-progress", "--fail-on", "error"]
    )
    assert r.exit_code == 1 and "QA005" in r.stderr and "blank_frames" in r.stderr
    clean = _dataset(clean_dir, "fractal20220817_data")
    r = CliRunner().invoke(
        main, ["qa", clean, "--out", str(tmp_path / "c"), "--no-progress", "--fail-on", "error"]
    )
    assert r.exit_code == 0, r.stderr
    doc = json.load(open(tmp_path / "c" / "fractal20220817_data" / "0.1.0" / qa.QA_FILE))
    assert doc["flag_codes"]["short"] == {"code": "QA008", "severity": "error"}
    assert set(qa.FLAGS) <= set(doc["flag_codes"])
    codes = [v["code"] for v in doc["flag_codes"].values()]
    assert len(set(codes)) == len(codes) == len(qa.FLAG_CODES)
    assert doc["flag_codes"]["clipped"]["code"] == "QA009"
