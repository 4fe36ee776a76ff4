"""Bad runs of a conversion, each with the behaviour it must get (issue: reliability): unknown
names and spec typos refused by name, an output holding another dataset left untouched, a second
writer refused with the first one's pid, a full disk failing cleanly and the same command then
finishing; a killed conversion resuming to identical output and a killed training run to the
same next losses. The corpus of bad inputs is tests/test_reliability.py.
"""

import json
import os
import signal
import subprocess
import sys
import time

from oxe_cli import OXE, oxe
from reliability_common import (
    BRIDGE,
    assert_nothing_published,
    convert_args,
    convert_cli,
    make_source,
    tree_digest,
)

from oxe_pipeline import convert, stats
from oxe_pipeline.synth import samples
from standardizers import registry


def test_unknown_dataset_name(tmp_path):
    out = oxe("convert", "brigde_dataset", "--src", str(tmp_path), "--out", str(tmp_path / "o"))
    assert (
        out.returncode == 2
        and "unknown dataset 'brigde_dataset'" in out.stderr
        and "bridge_dataset" in out.stderr
    )


def test_spec_file_with_a_typo(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(
        'name = "bridge_dataset"\nproprio = "observation/state"\n[cameras]\nprimary = "observation/image_0"\n[action]\ntranslation = "action[0:3]"\nrotaton = "action[3:6]"\ngripper = "constant_open"\n'
    )
    out = oxe(
        "convert", BRIDGE, "--src", str(tmp_path), "--out", str(tmp_path / "o"), "--spec", str(spec)
    )
    assert out.returncode == 2 and "unknown key 'rotaton'; did you mean 'rotation'" in out.stderr


def test_output_that_holds_a_different_dataset(tmp_path):
    src = make_source(tmp_path)
    other = samples.generate_dataset("taco_play", str(tmp_path / "raw_taco"), episodes={"train": 1})
    target = tmp_path / "out" / BRIDGE / "1.0.0"
    __import__("shutil").copytree(other, target)
    before = tree_digest(str(target))
    for extra in ((), ("--overwrite",)):
        out = convert_cli(src, str(tmp_path / "out"), *extra)
        assert out.returncode == 2 and "taco_play" in out.stderr, out.stderr
    assert tree_digest(str(target)) == before


def test_two_writers_at_once(tmp_path):
    src = samples.generate_dataset(
        BRIDGE, str(tmp_path / "raw"), episodes={"train": 12}, length=(30, 40)
    )
    first = subprocess.Popen(
        [*OXE, *convert_args(src, tmp_path / "out", "--episodes-per-shard", "1")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lock = tmp_path / "out" / BRIDGE / ".1.0.0.lock"
    deadline = time.time() + 60
    while time.time() < deadline and not (lock.exists() and lock.stat().st_size > 0):
        time.sleep(0.05)
    second = convert_cli(src, str(tmp_path / "out"))
    assert (
        second.returncode == 2
        and "being written by another conversion" in second.stderr
        and f"pid {first.pid}" in second.stderr
    )
    assert first.wait(timeout=120) == 0


FULL_DISK = """
import errno, sys
from oxe_pipeline.app import cli
from oxe_pipeline.io import rlds
def no_space(path, records):
    raise OSError(errno.ENOSPC, "No space left on device", path)
rlds.write_shard = no_space  # the disk is full from the first shard on
sys.argv = ["oxe", *sys.argv[1:]]
cli.main()
"""


def test_full_disk(tmp_path):
    src = make_source(tmp_path)
    before = tree_digest(src)
    out = subprocess.run(
        [sys.executable, "-c", FULL_DISK, *convert_args(src, tmp_path / "out")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2, out.stderr
    assert "no space left on device while writing shard bridge_dataset-train" in out.stderr
    assert "split 'train', episodes 0-3, field 'record'" in out.stderr
    assert_nothing_published(str(tmp_path / "out"))
    assert tree_digest(src) == before
    # space freed: the same command finishes
    done = convert_cli(src, str(tmp_path / "out"))
    assert done.returncode == 0, done.stderr
    assert "train: 4 episodes" in done.stdout or "4 episodes" in done.stdout, done.stdout


# -------------------------------------------------------------------------------- resume


def test_killed_conversion_resumes_to_identical_output(tmp_path):
    src = samples.generate_dataset(
        BRIDGE, str(tmp_path / "raw"), episodes={"train": 16}, length=(30, 40)
    )
    ref = convert.convert(
        registry.get(BRIDGE),
        src,
        str(tmp_path / "ref"),
        convert.ConvertOptions(progress=False, episodes_per_shard=1),
    )
    out = str(tmp_path / "out")
    cmd = [*OXE, *convert_args(src, out, "--episodes-per-shard", "1")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    staging_dir = os.path.join(out, BRIDGE, ".1.0.0.incomplete")
    deadline = time.time() + 120
    while time.time() < deadline:
        done = (
            [f for f in os.listdir(staging_dir) if f.endswith(".done.json")]
            if os.path.isdir(staging_dir)
            else []
        )
        if len(done) >= 4:
            break
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 4 <= len(done) < 16, "the conversion was not killed halfway"
    assert_nothing_published(out)
    # a write cut off by the kill leaves a *.tmp-* file; make sure one is there
    open(
        os.path.join(staging_dir, "bridge_dataset-train.tfrecord-00005.tmp-deadbeef"), "wb"
    ).close()
    finished = convert_cli(src, out, "--episodes-per-shard", "1")
    assert finished.returncode == 0, finished.stderr
    assert "resumed:" in finished.stdout
    final = os.path.join(out, BRIDGE, "1.0.0")
    assert sorted(os.listdir(final)) == sorted(os.listdir(ref.path))  # no leftover, nothing missing
    for name in stats.shard_files(ref.path):
        with (
            open(os.path.join(ref.path, name), "rb") as a,
            open(os.path.join(final, name), "rb") as b,
        ):
            assert a.read() == b.read(), name
    for name in ("dataset_info.json", "features.json"):
        assert open(os.path.join(ref.path, name)).read() == open(os.path.join(final, name)).read()
    assert (
        json.load(open(os.path.join(final, "dataset_statistics.json")))["fingerprint"]
        == json.load(open(os.path.join(ref.path, "dataset_statistics.json")))["fingerprint"]
    )


def test_killed_training_resumes_with_the_same_next_loss(mixed_manifest, tmp_path):
    base = [
        *OXE,
        "train",
        mixed_manifest,
        "--config",
        "dummy",
        "--batch-size",
        "2",
        "--warmup",
        "2",
        "--checkpoint-every",
        "3",
        "--eval-every",
        "100",
        "--log-every",
        "1",
        "--text-encoder",
        "hash",
    ]
    ref = tmp_path / "ref"
    assert (
        subprocess.run([*base, "--out", str(ref), "--steps", "9"], capture_output=True).returncode
        == 0
    )
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [*base, "--out", str(run), "--steps", "9"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ckpt = run / "checkpoints" / "6"
    deadline = time.time() + 300
    while time.time() < deadline and not (ckpt.exists() and any(ckpt.iterdir())):
        time.sleep(0.05)
    assert proc.poll() is None, "training ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    steps = sorted(int(d) for d in os.listdir(run / "checkpoints") if d.isdigit())
    assert steps and 3 <= steps[-1] < 9, steps  # killed midway, after a finished checkpoint
    resumed = subprocess.run(
        [*base, "--out", str(run), "--steps", "9", "--resume"], capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    a = {r["step"]: r["loss"] for r in map(json.loads, open(ref / "metrics.jsonl"))}
    rows = [json.loads(line) for line in open(run / "metrics.jsonl")]
    b = {r["step"]: r["loss"] for r in rows if "loss" in r}
    assert [r["step"] for r in rows if "loss" in r] == list(range(1, 10))  # each step once
    for step in range(steps[-1] + 1, 10):
        assert a[step] == b[step], step
