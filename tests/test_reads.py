"""Episode reads ahead of need (stream/reads.py): the same batches from an object store with
reads ahead as with one read at a time and as from local disk, and the bounds by count and
bytes held under a slow store."""

from __future__ import annotations

import os
import threading
import time
import uuid

import numpy as np
import pytest

from oxe_pipeline.core import files
from oxe_pipeline.stream import Stream, manifest
from oxe_pipeline.stream.reads import EpisodeReads, io_pool


@pytest.fixture(scope="module")
def memory_manifest(mixed_manifest) -> dict:
    """The mixed manifest with every dataset copied to fsspec's in-memory object store (a URL,
    so its episodes are read ahead)."""
    m = manifest.load_manifest(mixed_manifest)
    bucket = f"memory://reads-{uuid.uuid4().hex[:8]}"
    for d in m["datasets"]:
        url = files.join(bucket, d["name"])
        for name in os.listdir(d["path"]):
            files.copy(os.path.join(d["path"], name), files.join(url, name))
        d["path"] = url
    return m


def take(m: dict, n: int, **overrides) -> tuple[list[dict], dict]:
    with Stream(m, **overrides) as stream:
        out = [next(stream) for _ in range(n)]
        return out, stream.source.read_stats()


def test_reads_ahead_give_the_same_batches_as_reads_in_turn_and_local_disk(
    memory_manifest, mixed_manifest
):
    local, _ = take(manifest.load_manifest(mixed_manifest), 30)
    in_turn, _ = take(memory_manifest, 30, reads_in_flight=0)
    ahead, reads = take(memory_manifest, 30, reads_in_flight=6, read_ahead_mb=1)
    for a, b, c in zip(local, in_turn, ahead, strict=True):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
            np.testing.assert_array_equal(a[key], c[key], err_msg=key)
    assert all(r["episodes"] > 0 and r["bytes"] > 0 for r in reads.values()), reads


class SlowStore:
    """Episode reads that take ``seconds`` each, counting how many run at once."""

    def __init__(self, seconds: float, record_bytes: int):
        self.seconds, self.record_bytes = seconds, record_bytes
        self.running = self.most = 0
        self.lock = threading.Lock()

    def read(self, i: int) -> dict:
        with self.lock:
            self.running += 1
            self.most = max(self.most, self.running)
        time.sleep(self.seconds)
        with self.lock:
            self.running -= 1
        return {"episode": i}

    def length(self, i: int) -> int:
        return self.record_bytes


@pytest.mark.parametrize(("limit", "mb", "record_kb", "bound"), [(4, 64, 10, 4), (8, 0.05, 20, 3)])
def test_reads_ahead_stay_within_count_and_bytes(limit, mb, record_kb, bound):
    """bound: the reads ahead the count and bytes allow (0.05 MiB of 20 KB records: 3 started
    before the held bytes reach the bound)."""
    store = SlowStore(0.02, record_kb * 1000)
    pool = io_pool(1, limit)
    reads = EpisodeReads(store.read, store.length, True, pool, limit, mb)
    order = list(range(40))
    for k, episode in enumerate(order):
        assert reads.get(episode, order[k + 1 : k + 1 + limit]) == {"episode": episode}
        assert len(reads._pending) <= bound
        assert reads._held_bytes <= max(mb * (1 << 20), 0) + store.record_bytes
    pool.shutdown()
    # reads overlapped, never more at once than the count allows, nor than the bytes allow
    # ahead of the one being read now
    assert 1 < store.most <= min(limit, bound + 1)
    assert reads.stats.episodes == 40 and reads.stats.bytes == 40 * store.record_bytes


def test_local_datasets_are_not_read_ahead():
    store = SlowStore(0.0, 100)
    pool = io_pool(1, 4)
    reads = EpisodeReads(store.read, store.length, False, pool, 4, 64)
    reads.get(0, [1, 2, 3])
    assert not reads._pending and store.most == 1
    pool.shutdown()
