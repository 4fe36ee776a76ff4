"""`oxe qa` at scale: the Beam pipeline (oxe_pipeline/stats/qa_pipeline.py) on the DirectRunner
and on Beam's DaskRunner with a dask.distributed cluster of 2 worker processes started here on
127.0.0.1, a data dir in a GCS emulator, and reruns that reuse an unchanged dataset's QA.

Three generated datasets, one with a planted duplicate of its own and one a copy of it under
another name (a duplicate held by two datasets): every runner writes the in-process run's files
byte for byte, the duplicates within and across datasets flagged; near duplicates are grouped
on their bucket keys and verified pairwise, the same marks in-process and on Beam."""

from __future__ import annotations

import json
import os
import shutil
import uuid

import pytest
from click.testing import CliRunner
from storage_servers import environment, gcs_emulator, make_bucket, upload_tree
from test_dask_runner import cluster, deadline  # noqa: F401 (cluster: a fixture used here)

from oxe_pipeline import convert
from oxe_pipeline.app.cli import main
from oxe_pipeline.convert.publish_copy import publish_copied
from oxe_pipeline.core import files
from oxe_pipeline.core.errors import EpisodeError, OutputError
from oxe_pipeline.io import tfrecord
from oxe_pipeline.stats import qa, qa_checks, qa_groups, qa_pipeline, qa_steps
from oxe_pipeline.stats.qa_episode import EpisodeQA
from oxe_pipeline.synth import defects
from standardizers import registry

FRACTAL, TACO = "fractal20220817_data", "taco_play"
OPTIONS = convert.ConvertOptions(
    progress=False, image_size=(32, 32), wrist_size=(16, 16), episodes_per_shard=2
)
OUTPUTS = ("oxe_qa.json", "oxe_qa.parquet", "qa_summary.png", "qa_summary.txt", "qa_motion.png")
WHEREVER = tuple(o for o in OUTPUTS if o != "qa_summary.txt")  # the text names its folder


def _converted(name: str, base, seed: int, episodes: dict, level: str = "easy") -> str:
    """A converted generated dataset with one duplicate planted (a copy of train/0 or /1:
    byte for byte at the easy level, re-encoded with rounded actions, a near copy, at middle)."""
    plan = defects.plan_defects(episodes, {"duplicate": 1}, seed=seed, level=level)
    src, _ = defects.generate_with_defects(
        name, str(base / f"raw{seed}"), plan, episodes=episodes, seed=seed, length=(8, 12)
    )
    return convert.convert(registry.get(name), src, str(base / f"std{seed}"), OPTIONS).path


def _fractal(base, seed: int) -> str:
    """A converted fractal of 6 train episodes (3 shards), one an exact copy of another."""
    return _converted(FRACTAL, base, seed, {"train": 6})


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> str:
    """fractal (6 episodes, a duplicate of its own), fractal_copy (a copy of it under another
    name) and taco_play (4 train + 1 val episodes, one a near copy of another)."""
    base = tmp_path_factory.mktemp("qa_beam")
    data = base / "data"
    shutil.copytree(os.path.dirname(_fractal(base, 1)), data / FRACTAL)
    shutil.copytree(data / FRACTAL, data / "fractal_copy")
    taco = _converted(TACO, base, 2, {"train": 4, "val": 1}, level="middle")
    shutil.copytree(os.path.dirname(taco), data / TACO)
    return str(data)


def outputs(out) -> dict[str, bytes]:
    """Every file oxe qa wrote under ``out``, by relative path."""
    return {
        os.path.relpath(os.path.join(root, n), out): open(os.path.join(root, n), "rb").read()
        for root, _, names in os.walk(out)
        for n in names
    }


def run_into(out, data_dir: str, **options) -> tuple[dict, dict[str, bytes]]:
    """A fresh oxe qa run of ``data_dir`` into ``out`` (emptied first): (summary, files)."""
    shutil.rmtree(out, ignore_errors=True)
    summary = qa.run_qa(data_dir, out=str(out), progress=False, **options)
    return summary, outputs(out)


@pytest.fixture(scope="module")
def reference(data_dir, tmp_path_factory) -> dict[str, bytes]:
    """The in-process run's files (written to the same place the other runs write to)."""
    return run_into(tmp_path_factory.getbasetemp() / "qa_out", data_dir)[1]


def assert_duplicates_flagged(written: dict[str, bytes]) -> None:
    own = json.loads(written[f"{FRACTAL}/0.1.0/oxe_qa.json"])
    copy = json.loads(written["fractal_copy/0.1.0/oxe_qa.json"])
    planted = [e for e in own["episodes"] if e["duplicate_of"]]
    assert len(planted) == 1 and planted[0]["duplicate_of"] == f"{FRACTAL}/train/0"
    assert [e["duplicate_of"] for e in copy["episodes"]] == [
        f"{FRACTAL}/train/{0 if e['index'] == planted[0]['index'] else e['index']}"
        for e in copy["episodes"]
    ]
    assert all("duplicate" in e["flags"] for e in copy["episodes"])
    taco = json.loads(written[f"{TACO}/0.1.0/oxe_qa.json"])["episodes"]
    ((flags, of),) = [(e["flags"], e["duplicate_of"]) for e in taco if e["duplicate_of"]]
    assert "near_duplicate" in flags and of in (f"{TACO}/train/0", f"{TACO}/train/1")


def test_the_in_process_run_flags_duplicates_within_and_across_datasets(reference):
    assert {os.path.basename(p) for p in reference} >= set(OUTPUTS)
    # summary text and plot, motion plot + per dataset json, parquet, stored records
    assert len(reference) == 3 + 3 * 3
    assert_duplicates_flagged(reference)


def test_direct_runner_writes_the_same_bytes(data_dir, reference, tmp_path_factory):
    summary, written = run_into(
        tmp_path_factory.getbasetemp() / "qa_out", data_dir, runner="DirectRunner"
    )
    assert written == reference
    assert summary["runner"] == "DirectRunner" and summary["total"]["num_episodes"] == 17


def test_dask_with_two_workers_writes_the_same_bytes(
    cluster,  # noqa: F811 (the fixture imported above)
    data_dir,
    reference,
    tmp_path_factory,
):
    """Both worker processes check shards; the files are the in-process run's byte for byte,
    the duplicate held by two datasets flagged."""
    from distributed import get_task_stream

    address, client = cluster
    args = [f"--dask_client_address={address}", "--dask_connection_timeout=30"]
    with deadline(), get_task_stream(client) as tasks:
        _, written = run_into(
            tmp_path_factory.getbasetemp() / "qa_out",
            data_dir,
            runner="DaskRunner",
            pipeline_args=args,
        )
    assert written == reference
    assert_duplicates_flagged(written)
    assert len({t["worker"] for t in tasks.data}) == 2  # the work was spread over both


def test_a_workers_corrupt_record_is_the_one_line_error(
    cluster,  # noqa: F811 (the fixture imported above)
    data_dir,
    tmp_path,
):
    """A corrupt record read on a Dask worker fails the run with the error it raised, naming
    the dataset, split, episode and field; so does the DirectRunner's."""
    data = tmp_path / "data"
    shutil.copytree(os.path.join(data_dir, TACO), data / TACO)
    shard = _first_shard(str(data / TACO / "0.1.0"))
    _flip_a_byte_of_record(shard, 1)
    dask = ["--dask_client_address=" + cluster[0], "--dask_connection_timeout=30"]
    for runner, args in (("DaskRunner", dask), ("DirectRunner", [])):
        with deadline(), pytest.raises(EpisodeError) as info:
            qa.run_qa(str(data), progress=False, runner=runner, pipeline_args=args)
        err = info.value
        assert (err.dataset, err.split, err.episode, err.field) == (TACO, "train", "1", "record")
        assert "CRC" in str(err) and "\n" not in str(err)


def test_cli_runner_progress_and_refusals(data_dir, reference, tmp_path):
    """`oxe qa PATH --runner DirectRunner --json` shows a bar with the episode count and rate
    and writes the same files; --workers with another runner is refused."""
    out = tmp_path / "cli"
    r = CliRunner().invoke(main, ["qa", data_dir, "--out", str(out), "--runner", "DirectRunner"])
    assert r.exit_code == 0, r.output
    assert "17/17" in r.stderr and "ep/s" in r.stderr and "on DirectRunner" in r.stdout
    got = outputs(out)
    assert {k: v for k, v in got.items() if not k.endswith(".txt")} == {
        k: v for k, v in reference.items() if not k.endswith(".txt")
    }
    r = CliRunner().invoke(main, ["qa", data_dir, "--workers", "2", "--runner", "DaskRunner"])
    assert r.exit_code == 2 and "does not combine with --runner DaskRunner" in r.stderr
    with pytest.raises(OutputError, match="does not combine"):
        qa.run_qa(data_dir, workers=2, runner="DirectRunner")


# ------------------------------------------------------------------------------- reuse


def _first_shard(path: str) -> str:
    return os.path.join(path, next(f for f in sorted(os.listdir(path)) if ".tfrecord-" in f))


def _flip_a_byte_of_record(shard: str, index: int) -> None:
    """Flip a byte inside record ``index`` of a shard, keeping its size and mtime (what a
    fingerprint from the stored shard table sees): only reading the shard finds it."""
    st = os.stat(shard)
    off, length = tfrecord.record_offsets(shard)[index]
    with open(shard, "r+b") as f:
        f.seek(off + length // 2)
        byte = f.read(1)
        f.seek(off + length // 2)
        f.write(bytes([byte[0] ^ 0xFF]))
    os.utime(shard, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_a_rerun_reuses_unchanged_datasets_and_rechecks_changed_ones(
    data_dir, tmp_path, monkeypatch
):
    data, out = tmp_path / "data", tmp_path / "out"
    shutil.copytree(data_dir, data)
    first = qa.run_qa(str(data), out=str(out), progress=False)
    assert [d["reused"] for d in first["datasets"]] == [False, False, False]
    # fractal changes (another seed): it is checked again, its copy is reused but no longer
    # holds its duplicates; the files are a fresh run's
    shutil.rmtree(data / FRACTAL)
    shutil.copytree(os.path.dirname(_fractal(tmp_path, 2)), data / FRACTAL)
    second = qa.run_qa(str(data), out=str(out), progress=False)
    assert [d["reused"] for d in second["datasets"]] == [False, True, True]
    written = outputs(out)
    _, fresh = run_into(tmp_path / "fresh", str(data))
    assert {k: v for k, v in written.items() if not k.endswith(".txt")} == {
        k: v for k, v in fresh.items() if not k.endswith(".txt")
    }
    copy = json.loads(written["fractal_copy/0.1.0/oxe_qa.json"])
    assert [e["duplicate_of"] for e in copy["episodes"]][:2] == [None, None]
    # taco's shard is corrupted behind the fingerprint's back (same size and mtime): a rerun
    # reads none of its shards, a fresh run does and fails on it
    _flip_a_byte_of_record(_first_shard(str(data / TACO / "0.1.0")), 0)
    third = qa.run_qa(str(data), out=str(out), progress=False, runner="DirectRunner")
    assert [d["reused"] for d in third["datasets"]] == [True, True, True]
    assert outputs(out) == written
    with pytest.raises(EpisodeError, match="taco_play.*record"):
        run_into(tmp_path / "fresh", str(data))
    # other thresholds: every dataset is checked again (and taco's corrupt shard is read)
    monkeypatch.setattr(qa_checks, "IDLE_MIN_RUN", qa_checks.IDLE_MIN_RUN + 1)
    with pytest.raises(EpisodeError, match="taco_play.*record"):
        qa.run_qa(str(data), out=str(out), progress=False)


# ------------------------------------------------------------------------------- buckets


def test_a_data_dir_in_a_gcs_bucket_gives_the_local_files(data_dir, reference):
    """oxe qa of gs://BUCKET/data (the GCS emulator) writes the local run's files beside the
    data there; the rerun reuses them without reading a shard."""
    with gcs_emulator() as env, environment(env), deadline():
        url = f"gs://oxe-qa-{uuid.uuid4().hex[:8]}"
        make_bucket(url)
        for name in (FRACTAL, "fractal_copy", TACO):
            upload_tree(os.path.join(data_dir, name), f"{url}/data/{name}")
            publish_copied(f"{url}/data/{name}/0.1.0")
        summary = qa.run_qa(f"{url}/data", progress=False)
        assert [d["reused"] for d in summary["datasets"]] == [False, False, False]
        got = {
            key: files.read_bytes(files.join(url, "data", *key.split(os.sep)))
            for key in reference
            if os.path.basename(key) in WHEREVER
        }
        assert got == {k: v for k, v in reference.items() if os.path.basename(k) in WHEREVER}
        again = qa.run_qa(f"{url}/data", progress=False, runner="DirectRunner")
        assert [d["reused"] for d in again["datasets"]] == [True, True, True]
        assert again["total"] == summary["total"]
        # the summary's plots went to the bucket, not into a local folder named "gs:"
        assert files.exists(summary["summary_plot"]) and files.exists(summary["motion_plot"])
        assert not os.path.exists(os.path.join(os.getcwd(), "gs:"))


# ------------------------------------------------------------------------- near duplicates


def _record(split: str, index: int, key: bytes, near: tuple, signature: bytes) -> EpisodeQA:
    """A checked episode with near-duplicate fields of the test's own."""
    return EpisodeQA(split, index, 5, set(), [], key, signature=signature, near_keys=near)


def _close(a: bytes, b: bytes) -> bool:
    """A near_duplicates of the test's own: signatures differing in at most one byte."""
    return sum(x != y for x, y in zip(a, b, strict=True)) <= 1


NEAR = {  # ds_id -> (NAME, records)
    0: (
        "a",
        [
            _record("train", 0, b"k0", (b"n1", b"n2"), b"\0\0\0\0"),
            _record("train", 1, b"k1", (b"n1",), b"\0\0\0\1"),  # near a/train/0
            _record("train", 2, b"k0", (b"n1",), b"\0\0\0\0"),  # exact copy of 0: not near
            _record("train", 3, b"k3", (b"n1",), b"\7\7\7\7"),  # shares a bucket, far: none
        ],
    ),
    1: (
        "b",
        [
            _record("train", 0, b"k4", (b"n3",), b"\0\0\1\1"),  # no bucket with a/0 or a/1
            _record("val", 0, b"k5", (b"n2", b"n3"), b"\0\0\0\1"),  # near a/0 (via n2) and b/0
        ],
    ),
}


def test_near_duplicates_are_grouped_on_bucket_keys_in_process_and_on_beam():
    import apache_beam as beam
    from apache_beam.options.pipeline_options import PipelineOptions
    from apache_beam.testing.util import assert_that, equal_to

    here = qa_groups.group_marks(
        ((ds_id, name, f"/{name}", records) for ds_id, (name, records) in NEAR.items()), _close
    )
    marked = [
        (f"{name}/{r.split}/{r.index}", sorted(r.flags), r.duplicate_of)
        for ds_id, (name, records) in NEAR.items()
        for r in qa_groups.apply_marks(records, here.get(ds_id, []))
    ]
    assert marked == [
        ("a/train/0", [], None),
        ("a/train/1", ["near_duplicate"], "a/train/0"),
        ("a/train/2", ["duplicate"], "a/train/0"),  # an exact duplicate is not also near
        ("a/train/3", [], None),
        ("b/train/0", [], None),
        ("b/val/0", ["near_duplicate"], "a/train/0"),  # the earliest of its verified matches
    ]
    plans = {
        d: qa_steps.DatasetPlan(d, name, f"/{name}", "", "", {}, {}, [], len(rs))
        for d, (name, rs) in NEAR.items()
    }
    want = [(d, m) for d, marks in here.items() for m in marks]
    with beam.Pipeline(options=PipelineOptions(["--runner=DirectRunner"])) as p:
        checked = p | beam.Create([(d, ("stored", rs, {})) for d, (_, rs) in NEAR.items()])
        assert_that(qa_pipeline.duplicate_marks(checked, plans, _close), equal_to(want))
    # while qa_episode has no near duplicates, a run groups on content keys only
    assert (qa_groups.near_verifier() is None) == ("near_duplicate" not in qa.FLAGS)
