"""Through the bucket's faults with nothing lost or changed: the S3 and GCS emulators behind a
fault-injecting proxy of our own (tests/fault_proxy.py: latency, 503/429 answers, connections
dropped mid-response, stalls), started here on 127.0.0.1 and stopped after.

A conversion bucket-to-bucket with 5% of requests failing writes the same bytes as a clean one,
the stream yields the same batches, `oxe train` has the same losses; a fault that persists past
the retries is one clear error naming the object, and nothing is published."""

from __future__ import annotations

import contextlib
import json
import uuid

import numpy as np
import pytest
from fault_proxy import FaultProxy, Faults
from oxe_cli import oxe
from storage_servers import environment, gcs_emulator, make_bucket, s3_server, upload_tree

from oxe_pipeline import convert, stats
from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import StorageError
from oxe_pipeline.stream import manifest as manifest_lib
from oxe_pipeline.stream.training_stream import Stream
from oxe_pipeline.synth import samples
from standardizers import registry

OPTIONS = dict(image_size=(32, 32), wrist_size=(16, 16), progress=False, episodes_per_shard=3)
# 5% of requests fail: 3% answered 503/429, 2% dropped mid-response; a few stall
FAULTY = dict(latency_s=0.005, error_fraction=0.03, drop_fraction=0.02, stall_fraction=0.01)
FAULTY_STALL_S = 0.5
ENDPOINT = {"gs": "STORAGE_EMULATOR_HOST", "s3": "AWS_ENDPOINT_URL"}


@pytest.fixture(scope="module", params=["gs", "s3"])
def store(request):
    """(scheme, the server's environment) of a running object store, set for this process."""
    server = gcs_emulator if request.param == "gs" else s3_server
    with server() as env, environment(env):
        yield request.param, env


@contextlib.contextmanager
def through_proxy(store, **faults):
    """The block's storage requests (this process's and its subprocesses') go through a fault
    proxy in front of the store's server; yields the proxy (its ``counts``)."""
    scheme, env = store
    key = ENDPOINT[scheme]
    with FaultProxy(env[key], Faults(stall_s=FAULTY_STALL_S, **faults)) as proxy:
        with environment({key: proxy.url}):
            yield proxy


def new_bucket(scheme: str, what: str) -> str:
    url = f"{scheme}://oxe-{what}-{uuid.uuid4().hex[:8]}"
    make_bucket(url)
    return url


@pytest.fixture(scope="module")
def source(store, tmp_path_factory) -> str:
    """A generated raw bridge_dataset (8 train, 2 val episodes) uploaded to a bucket."""
    raw = samples.generate_dataset(
        "bridge_dataset",
        str(tmp_path_factory.mktemp("raw")),
        episodes={"train": 8, "val": 2},
        length=(6, 10),
    )
    src = f"{new_bucket(store[0], 'src')}/bridge_dataset/1.0.0"
    upload_tree(raw, src)
    return src


@pytest.fixture(scope="module")
def clean(store, source) -> str:
    """The source converted into another bucket with nothing injected."""
    out = new_bucket(store[0], "clean")
    return convert.convert(
        registry.get("bridge_dataset"), source, out, convert.ConvertOptions(**OPTIONS)
    ).path


def contents(dataset: str) -> dict[str, str]:
    """The published shards' hashes and the statistics (without paths or times)."""
    out = {n: files.file_sha256(files.join(dataset, n)) for n in stats.shard_files(dataset)}
    statistics = files.read_json(files.join(dataset, "dataset_statistics.json"))
    out["statistics"] = json.dumps(
        {k: statistics[k] for k in ("action", "proprio", "num_transitions")}, sort_keys=True
    )
    return out


def test_conversion_under_faults_writes_the_same_bytes(store, source, clean):
    out = new_bucket(store[0], "faulty")
    with through_proxy(store, **FAULTY, seed=1) as proxy:
        result = convert.convert(
            registry.get("bridge_dataset"), source, out, convert.ConvertOptions(**OPTIONS)
        )
    assert proxy.counts["error"] > 0 and proxy.counts["drop"] > 0, proxy.counts
    assert files.exists(files.join(result.path, schema.COMMIT_FILE))
    assert contents(result.path) == contents(clean)


@pytest.fixture(scope="module")
def bucket_manifest(clean, tmp_path_factory) -> str:
    """A manifest over the clean bucket conversion."""
    tmp = tmp_path_factory.mktemp("mix")
    mixture = tmp / "mix.toml"
    mixture.write_text(
        'name = "faults_mix"\n[[datasets]]\nname = "bridge_dataset"\n'
        "[stream]\nshuffle_buffer = 20\nbatch_size = 4\nworkers = 1\n"
        "image_sizes = {primary = [32, 32], wrist = [16, 16]}\n"
    )
    data_dir = clean.rsplit("/", 2)[0]
    path = str(tmp / "manifest.json")
    manifest_lib.write_manifest(manifest_lib.build_manifest(str(mixture), data_dir), path)
    return path


def batches(manifest_path: str, n: int, **overrides) -> list[dict[str, np.ndarray]]:
    with Stream(manifest_lib.load_manifest(manifest_path), **overrides) as stream:
        return [next(stream) for _ in range(n)]


def test_stream_under_faults_yields_the_same_batches(store, bucket_manifest):
    want = batches(bucket_manifest, 12, reads_in_flight=0)  # clean, one read at a time
    with through_proxy(store, **FAULTY, seed=2) as proxy:
        got = batches(bucket_manifest, 12, reads_in_flight=4)
    assert proxy.counts["error"] + proxy.counts["drop"] > 0, proxy.counts
    for a, b in zip(want, got, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_training_under_faults_has_the_same_losses(store, bucket_manifest, tmp_path):
    if store[0] == "gs":  # the stream's reads are tested on both; a training run costs 15 s
        pytest.skip("training through the proxy runs on s3 only (the stream test covers gs)")
    args = ["--config", "dummy", "--steps", "3", "--batch-size", "4", "--log-every", "1"]
    args += ["--text-encoder", "hash"]

    def losses(run: str) -> list[float]:
        out = oxe("train", bucket_manifest, "--out", str(tmp_path / run), *args, "--json")
        assert out.returncode == 0, out.stderr
        lines = (tmp_path / run / "metrics.jsonl").read_text().splitlines()
        return [json.loads(x)["loss"] for x in lines if '"loss"' in x]

    want = losses("clean")
    with through_proxy(store, **FAULTY, seed=3) as proxy:
        got = losses("faulty")
    assert proxy.counts["requests"] > 0
    assert len(want) >= 3 and got == want


def test_a_persistent_fault_is_one_clear_error_and_nothing_is_published(store, source):
    out = new_bucket(store[0], "broken")
    shard = "train.tfrecord-00000-of-00001"  # the generated source's one train shard
    assert files.exists(files.join(source, f"bridge_dataset-{shard}"))
    with (
        environment({"OXE_STORAGE_RETRIES": "1"}),
        through_proxy(store, always_fail=(shard,)),
        pytest.raises(StorageError) as err,
    ):
        convert.convert(
            registry.get("bridge_dataset"), source, out, convert.ConvertOptions(**OPTIONS)
        )
    message = str(err.value)
    assert f"{source}/bridge_dataset-{shard}" in message, message
    assert "503" in message or "Service Unavailable" in message, message
    assert not files.exists(files.join(out, "bridge_dataset", "1.0.0", schema.COMMIT_FILE))
    assert not files.exists(files.join(out, "bridge_dataset", "1.0.0", "dataset_info.json"))
