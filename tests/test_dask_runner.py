"""`oxe convert` on a distributed engine: Beam's DaskRunner on a dask.distributed cluster of two
worker processes started here on 127.0.0.1, against the in-process DirectRunner.

The same conversion must give the same bytes on both: shards, dataset_info.json, features.json,
and dataset_statistics.json but for its timestamps. A worker's failure must come back as the
project's one-line error naming the dataset, split, episode and field.
"""

import contextlib
import hashlib
import json
import os
import signal

import pytest
from oxe_cli import oxe

from oxe_pipeline import convert
from oxe_pipeline.core.errors import EpisodeError
from oxe_pipeline.io import tfrecord
from oxe_pipeline.synth import samples
from standardizers import registry

BRIDGE = "bridge_dataset"
OPTIONS = dict(progress=False, image_size=(32, 32), wrist_size=(16, 16), episodes_per_shard=2)
SECONDS = 90  # each conversion, and the cluster's start, must finish within this


@contextlib.contextmanager
def deadline(seconds: int = SECONDS):
    """Fail (TimeoutError) instead of hanging when the block runs past ``seconds``."""

    def expire(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _worker_process():
    """Where a worker runs and where it imports the project from (runs on the workers)."""
    import oxe_pipeline.convert.units

    return os.getpid(), oxe_pipeline.convert.units.__file__


@pytest.fixture(scope="module")
def cluster():
    """A dask.distributed cluster of 2 single-threaded worker processes; yields (scheduler
    address, a client of it); closed after the module."""
    distributed = pytest.importorskip(
        "distributed", reason="the DaskRunner needs dask and distributed (apache-beam[dask])"
    )
    pytest.importorskip("dask", reason="the DaskRunner needs dask (apache-beam[dask])")
    with deadline():
        local = distributed.LocalCluster(
            n_workers=2,
            processes=True,
            threads_per_worker=1,
            host="127.0.0.1",
            dashboard_address=None,
        )
    try:
        with distributed.Client(local) as client:
            yield local.scheduler_address, client
    finally:
        local.close(timeout=30)


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> str:
    return samples.generate_dataset(
        BRIDGE,
        str(tmp_path_factory.mktemp("dask") / "raw"),
        episodes={"train": 6, "val": 2},
        length=(5, 8),
    )


@pytest.fixture(scope="module")
def direct(raw, tmp_path_factory) -> str:
    """The raw sample converted by the in-process DirectRunner (the reference)."""
    out = tmp_path_factory.mktemp("direct")
    return convert.convert(
        registry.get(BRIDGE), raw, str(out), convert.ConvertOptions(**OPTIONS)
    ).path


def on_dask(address: str, **options) -> convert.ConvertOptions:
    return convert.ConvertOptions(
        **{**OPTIONS, **options},
        runner="DaskRunner",
        pipeline_args=(f"--dask_client_address={address}", "--dask_connection_timeout=30"),
    )


def shard_hashes(path: str) -> dict[str, str]:
    shards = sorted(f for f in os.listdir(path) if ".tfrecord-" in f)
    return {f: hashlib.sha256(open(os.path.join(path, f), "rb").read()).hexdigest() for f in shards}


def statistics_without_timestamps(path: str) -> dict:
    doc = json.load(open(os.path.join(path, "dataset_statistics.json")))
    table = doc.pop("shard_table")
    doc.pop("computed")
    doc["shard_table"] = {name: {**row, "mtime": None} for name, row in table.items()}
    return doc


def assert_same_dataset(ours: str, reference: str) -> None:
    assert sorted(os.listdir(ours)) == sorted(os.listdir(reference))
    hashes = shard_hashes(ours)
    assert len(hashes) == 4 and hashes == shard_hashes(reference)  # 3 train + 1 val units
    for name in ("dataset_info.json", "features.json"):
        with (
            open(os.path.join(ours, name), "rb") as a,
            open(os.path.join(reference, name), "rb") as b,
        ):
            assert a.read() == b.read(), name
    assert statistics_without_timestamps(ours) == statistics_without_timestamps(reference)


def test_dask_conversion_is_the_direct_runners_byte_for_byte(cluster, raw, direct, tmp_path):
    """Both worker processes convert units (they import the project themselves, in processes
    other than this one) and the output is the DirectRunner's."""
    from distributed import get_task_stream

    address, client = cluster
    with deadline(), get_task_stream(client) as tasks:
        result = convert.convert(registry.get(BRIDGE), raw, str(tmp_path), on_dask(address))
    assert_same_dataset(result.path, direct)
    assert result.episodes == {"train": 6, "val": 2}
    workers = client.run(_worker_process)
    assert len(workers) == 2 and os.getpid() not in {pid for pid, _ in workers.values()}
    assert all(path.startswith(os.path.dirname(convert.__file__)) for _, path in workers.values())
    assert {t["worker"] for t in tasks.data} == set(workers)  # the work was spread over both


def convert_args(raw: str, out) -> list[str]:
    """`oxe convert` of the raw sample into ``out`` with the test's sizes and shards."""
    sizes = ["--image-size", "32", "--wrist-size", "16", "--episodes-per-shard", "2"]
    return ["convert", BRIDGE, "--src", raw, "--out", str(out), "--no-progress", *sizes]


def test_dask_through_the_command_line(cluster, raw, direct, tmp_path):
    """`oxe convert ... --runner DaskRunner --dask_client_address=HOST:PORT` (the Beam option
    passes through the command line) writes the DirectRunner's dataset."""
    address, _ = cluster
    proc = oxe(
        *convert_args(raw, tmp_path),
        "--runner",
        "DaskRunner",
        f"--dask_client_address={address.removeprefix('tcp://')}",
        "--dask_connection_timeout=30",
        timeout=SECONDS,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert_same_dataset(str(tmp_path / BRIDGE / "1.0.0"), direct)


def corrupt_fourth_record(tmp_path) -> str:
    """A raw sample whose 4th train episode has a flipped byte in its record's data."""
    src = samples.generate_dataset(
        BRIDGE, str(tmp_path / "raw"), episodes={"train": 4}, length=(5, 8)
    )
    shard = os.path.join(src, next(f for f in sorted(os.listdir(src)) if ".tfrecord-" in f))
    off, length = tfrecord.record_offsets(shard)[3]
    with open(shard, "r+b") as f:
        f.seek(off + length // 2)
        byte = f.read(1)
        f.seek(off + length // 2)
        f.write(bytes([byte[0] ^ 0xFF]))
    return src


@pytest.mark.parametrize("engine", ["dask", "local workers"])
def test_a_workers_bad_episode_is_the_one_line_error(engine, request, tmp_path):
    """A corrupt record read on a worker (Dask's, or --workers') fails the run with the
    EpisodeError the worker reported, naming the dataset, split, episode and field; nothing is
    published."""
    src = corrupt_fourth_record(tmp_path)
    if engine == "dask":
        options = on_dask(request.getfixturevalue("cluster")[0])
    else:
        options = convert.ConvertOptions(**OPTIONS, workers=2)
    with deadline(), pytest.raises(EpisodeError) as info:
        convert.convert(registry.get(BRIDGE), src, str(tmp_path / "out"), options)
    err = info.value
    assert (err.dataset, err.split, err.episode, err.field) == (BRIDGE, "train", "3", "record")
    assert "CRC" in str(err) and "\n" not in str(err)
    assert not os.path.exists(tmp_path / "out" / BRIDGE / "1.0.0")


def test_workers_converts_on_processes_of_its_own(raw, direct, tmp_path):
    """`oxe convert --workers 2` needs no Beam option: it starts 2 worker processes, converts
    on them (the DirectRunner's bytes) and leaves no process behind."""
    import psutil

    before = {p.pid for p in psutil.Process().children(recursive=True)}
    proc = oxe(
        *convert_args(raw, tmp_path),
        "--workers",
        "2",
        "--json",
        timeout=SECONDS,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert_same_dataset(str(tmp_path / BRIDGE / "1.0.0"), direct)
    assert {p.pid for p in psutil.Process().children(recursive=True)} <= before


def test_workers_with_another_runner_is_refused(raw, tmp_path):
    from oxe_pipeline.core.errors import OutputError

    options = convert.ConvertOptions(**OPTIONS, workers=2, runner="FlinkRunner")
    with pytest.raises(OutputError, match="--workers 2 runs the conversion on this machine"):
        convert.convert(registry.get(BRIDGE), raw, str(tmp_path), options)
