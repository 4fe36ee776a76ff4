"""Every stage straight from object storage: gs:// against a GCS emulator and s3:// against a
moto S3 server, both started here on 127.0.0.1 (tests/storage_servers.py) and stopped after.

Convert from a bucket into a bucket, then inspect, build a manifest, sample the stream and train
a few steps from there; the published shards equal a local conversion's byte for byte; a
conversion killed midway resumes to the same bytes and is never visible half-published.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import time
import uuid

import pytest
from oxe_cli import OXE, oxe
from storage_servers import environment, gcs_emulator, make_bucket, s3_server, upload_tree

from oxe_pipeline import convert, stats
from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import StorageError
from oxe_pipeline.synth import samples
from standardizers import registry

SIZES = ["--image-size", "32", "--wrist-size", "16", "--no-progress"]
OPTIONS = dict(image_size=(32, 32), wrist_size=(16, 16), progress=False)


@pytest.fixture(scope="module", params=["gs", "s3"])
def store(request):
    """The scheme of a running object store whose environment is set for this process and the
    subprocesses it starts."""
    server = gcs_emulator if request.param == "gs" else s3_server
    with server() as env, environment(env):
        yield request.param


@pytest.fixture(scope="module")
def raw_bridge(tmp_path_factory) -> str:
    """A generated raw bridge_dataset (6 train, 2 val episodes) on local disk."""
    return samples.generate_dataset(
        "bridge_dataset",
        str(tmp_path_factory.mktemp("raw")),
        episodes={"train": 6, "val": 2},
        length=(5, 8),
    )


def bucket(store: str, what: str) -> str:
    url = f"{store}://oxe-{what}-{uuid.uuid4().hex[:8]}"
    make_bucket(url)
    return url


def local_conversion(raw: str, out: str, per_shard: int) -> str:
    return convert.convert(
        registry.get("bridge_dataset"),
        raw,
        out,
        convert.ConvertOptions(episodes_per_shard=per_shard, **OPTIONS),
    ).path


def shard_hashes(dataset: str) -> dict[str, str]:
    return {
        name: files.file_sha256(files.join(dataset, name)) for name in stats.shard_files(dataset)
    }


def test_every_stage_straight_from_the_bucket(store, raw_bridge, tmp_path):
    src = f"{bucket(store, 'src')}/bridge_dataset/1.0.0"
    upload_tree(raw_bridge, src)
    data = bucket(store, "data")
    out = oxe(
        "convert",
        "bridge_dataset",
        "--src",
        src,
        "--out",
        data,
        "--episodes-per-shard",
        "3",
        *SIZES,
    )
    assert out.returncode == 0, out.stderr
    remote = f"{data}/bridge_dataset/1.0.0"
    assert files.exists(files.join(remote, schema.COMMIT_FILE))
    assert not files.exists(f"{data}/bridge_dataset/.1.0.0.incomplete/plan.json")  # staging gone
    local = local_conversion(raw_bridge, str(tmp_path / "local"), 3)
    assert len(shard_hashes(local)) == 3 and shard_hashes(remote) == shard_hashes(local)

    out = oxe("inspect", data, "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["path"] == remote
    assert doc["statistics"]["num_trajectories"] == 6
    assert doc["statistics"]["action"] == stats.load_statistics(local)[0]["action"]

    mixture = tmp_path / "mix.toml"
    mixture.write_text(
        'name = "bucket_mix"\n[[datasets]]\nname = "bridge_dataset"\n'
        "[stream]\nshuffle_buffer = 20\nbatch_size = 4\n"
        "image_sizes = {primary = [32, 32], wrist = [16, 16]}\n"
    )
    manifest = tmp_path / "m.json"
    out = oxe("mix", "build", str(mixture), "--data-dir", data, "--out", str(manifest), "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["datasets"][0]["path"] == remote
    out = oxe("mix", "sample", str(manifest), "--batches", "3", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["samples"] == 12

    run = tmp_path / "run"
    args = ["--config", "dummy", "--steps", "3", "--batch-size", "4", "--text-encoder", "hash"]
    out = oxe("train", str(manifest), "--out", str(run), *args, "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["steps"] == 3 and result["last_loss"] > 0


@pytest.fixture(scope="module")
def raw_bridge_many(tmp_path_factory) -> str:
    """A raw bridge_dataset of 30 short episodes: enough one-episode units that a kill after
    the second finished one lands while most are still to do (8 are converted before a
    polling loop can react on a fast machine)."""
    return samples.generate_dataset(
        "bridge_dataset",
        str(tmp_path_factory.mktemp("raw_many")),
        episodes={"train": 30},
        length=(5, 8),
        # seed 1: none of its 30 shards ends in a carriage return, which gcp-storage-emulator
        # drops from a simple upload's last byte (pipe_file(b"abc\r") stores 3 bytes); with
        # seed 0 shard 19 does, and the conversion rightly refuses the shortened object
        seed=1,
    )


def _staged_markers(staging: str) -> int:
    return sum(n.endswith(".done.json") for n in files.listdir(staging))


def test_killed_conversion_resumes_to_the_same_bytes(store, raw_bridge_many, tmp_path):
    src = f"{bucket(store, 'src')}/bridge_dataset/1.0.0"
    upload_tree(raw_bridge_many, src)
    data = bucket(store, "data")
    cmd = [*OXE, "convert", "bridge_dataset", "--src", src, "--out", data]
    cmd += ["--episodes-per-shard", "1", *SIZES]
    staging = f"{data}/bridge_dataset/.1.0.0.incomplete"
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if files.isdir(staging) and _staged_markers(staging) >= 2:
            break
        time.sleep(0.1)
    assert proc.poll() is None, f"finished before it could be killed: {proc.stderr.read()}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert 2 <= _staged_markers(staging) < 30
    assert stats.find_datasets(data) == []  # nothing half-published is visible
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "resumed" in out.stdout
    local = local_conversion(raw_bridge_many, str(tmp_path / "local"), 1)
    remote = f"{data}/bridge_dataset/1.0.0"
    assert stats.find_datasets(data) == [remote]
    assert shard_hashes(remote) == shard_hashes(local)


def test_a_half_published_prefix_is_not_a_dataset(store, raw_bridge, tmp_path):
    """Copy a finished dataset without its commit marker: readers see no dataset there."""
    data = bucket(store, "data")
    local = local_conversion(raw_bridge, str(tmp_path / "local"), 4)
    upload_tree(local, f"{data}/bridge_dataset/1.0.0")
    assert stats.find_datasets(data) == []
    out = oxe("inspect", data)
    assert out.returncode == 2 and "no standardized dataset" in out.stderr
    files.write_json_atomically(f"{data}/bridge_dataset/1.0.0/{schema.COMMIT_FILE}", {})
    assert stats.find_datasets(data) == [f"{data}/bridge_dataset/1.0.0"]


def test_missing_buckets_are_clear_errors(store, raw_bridge, tmp_path):
    missing = f"{store}://oxe-no-such-bucket-{uuid.uuid4().hex[:8]}"
    out = oxe(
        "convert",
        "bridge_dataset",
        "--src",
        f"{missing}/bridge_dataset/1.0.0",
        "--out",
        str(tmp_path),
        *SIZES,
    )
    assert out.returncode == 2 and missing in out.stderr and "does not exist" in out.stderr
    out = oxe("convert", "bridge_dataset", "--src", raw_bridge, "--out", missing, *SIZES)
    assert out.returncode == 2 and missing in out.stderr and "does not exist" in out.stderr
    with pytest.raises(StorageError, match="not found"):
        files.read_bytes(f"{bucket(store, 'data')}/absent.json")


def test_ranged_reads_and_atomic_objects(store):
    data = bucket(store, "data")
    payload = bytes(range(256)) * 1000
    files.write_bytes_atomically(f"{data}/blob", payload)
    assert files.read_range(f"{data}/blob", 1000, 300) == payload[1000:1300]
    assert files.file_sha256(f"{data}/blob") == hashlib.sha256(payload).hexdigest()
    with pytest.raises(RuntimeError), files.atomic_output(f"{data}/never") as f:
        f.write(b"half")
        raise RuntimeError("killed mid-write")
    assert not files.exists(f"{data}/never")  # a failed write leaves no object


BACKENDS = ("fsspec", "gcsfs", "s3fs", "boto3", "botocore", "aiobotocore", "google.cloud")


def test_only_core_files_talks_to_object_stores():
    """The object-store backends are reached only through core.files."""
    from oxe_pipeline.core import paths

    talkers = []
    for package in ("oxe_pipeline", "standardizers", "mixtures", "octo_train"):
        for root, _, names in os.walk(os.path.join(paths.REPO_ROOT, package)):
            for name in names:
                path = os.path.join(root, name)
                if name.endswith(".py") and not path.endswith(os.path.join("core", "files.py")):
                    text = open(path).read()
                    imports = [f"import {m}" for m in BACKENDS] + [f"from {m}" for m in BACKENDS]
                    if any(form in text for form in imports):
                        talkers.append(path)
    assert talkers == []


def test_a_dataset_copied_with_plain_tools_is_refused_then_published(store, raw_bridge, tmp_path):
    """A local conversion copied into a bucket object by object with fsspec (as gsutil or aws
    s3 cp would) has no commit marker: `oxe mix build` says what it found and how to publish
    it; `oxe publish` checks the copy against its oxe_conversion.json and publishes it; a
    copy with a changed shard is refused, naming the shard."""
    import fsspec

    local = local_conversion(raw_bridge, str(tmp_path / "local"), 3)
    data = bucket(store, "copied")
    fs = fsspec.filesystem(
        store, skip_instance_cache=True, **({"token": "anon"} if store == "gs" else {})
    )
    remote = f"{data}/bridge_dataset/1.0.0"
    for name in os.listdir(local):
        fs.put_file(os.path.join(local, name), f"{remote.split('://', 1)[1]}/{name}")
    mixture = tmp_path / "mix.toml"
    mixture.write_text('name = "copied"\n[[datasets]]\nname = "bridge_dataset"\n')
    build = ["mix", "build", str(mixture), "--data-dir", data, "--out", str(tmp_path / "m.json")]
    out = oxe(*build)
    assert out.returncode == 2 and "without its commit marker" in out.stderr
    assert f"oxe publish {remote}" in out.stderr

    shard = sorted(stats.shard_files(local))[0]
    good = open(os.path.join(local, shard), "rb").read()
    fs.pipe_file(f"{remote.split('://', 1)[1]}/{shard}", good[:-1] + bytes([good[-1] ^ 1]))
    out = oxe("publish", remote)
    assert out.returncode == 2 and shard in out.stderr and "SHA-256 differs" in out.stderr
    assert not files.exists(files.join(remote, schema.COMMIT_FILE))

    fs.pipe_file(f"{remote.split('://', 1)[1]}/{shard}", good)
    out = oxe("publish", remote, "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["already"] is False
    out = oxe(*build)
    assert out.returncode == 0, out.stderr
    assert shard_hashes(remote) == shard_hashes(local)
