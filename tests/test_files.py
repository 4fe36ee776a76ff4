"""core.files: paths and URLs, all-or-nothing writes, retries of transient errors, errors that
name the object. (Against real object-store servers: tests/test_object_storage.py.)"""

from __future__ import annotations

import os
import uuid

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oxe_pipeline.core import files
from oxe_pipeline.core.block_reader import BlockReader
from oxe_pipeline.core.errors import StorageError


def test_urls_and_local_paths_are_told_apart():
    assert files.is_url("gs://bucket/a") and files.is_url("s3://bucket/a")
    assert not files.is_url("/data/a") and not files.is_url("relative/a")
    assert not files.is_url("http://example/a")  # not an object store we write to
    assert files.join("gs://b/data/", "bridge", "1.0.0") == "gs://b/data/bridge/1.0.0"
    assert files.join("/data", "bridge") == os.path.join("/data", "bridge")
    assert files.dirname("s3://b/data/bridge/1.0.0") == "s3://b/data/bridge"
    assert files.basename("gs://b/data/shard-00000/") == "shard-00000"
    assert files.absolute("gs://b/x/") == "gs://b/x"


def test_a_failed_local_write_leaves_nothing(tmp_path):
    path = str(tmp_path / "out.bin")
    files.write_bytes_atomically(path, b"old")
    with pytest.raises(RuntimeError), files.atomic_output(path) as f:
        f.write(b"new, half written")
        raise RuntimeError("killed")
    assert open(path, "rb").read() == b"old"
    assert os.listdir(tmp_path) == ["out.bin"]  # the temporary file is gone too


def test_exclusive_create_refuses_a_second_writer(tmp_path):
    path = str(tmp_path / "lock")
    files.create_exclusive(path, b"first")
    with pytest.raises(FileExistsError):
        files.create_exclusive(path, b"second")
    assert files.read_bytes(path) == b"first"


def test_entries_give_size_and_a_change_token(tmp_path):
    (tmp_path / "a").write_bytes(b"12345")
    (tmp_path / "sub").mkdir()
    entries = files.entries(str(tmp_path))
    assert set(entries) == {"a"} and entries["a"][0] == 5
    assert entries["a"][1] == files.change_token(str(tmp_path / "a"))


class Flaky:
    """Fails ``times`` times with ``error``, then returns "ok"."""

    def __init__(self, times: int, error: Exception):
        self.times, self.error, self.calls = times, error, 0

    def __call__(self):
        self.calls += 1
        if self.calls <= self.times:
            raise self.error
        return "ok"


class HttpError(Exception):
    def __init__(self, code: int):
        super().__init__(f"HTTP {code}")
        self.code = code


def test_transient_errors_are_retried_with_backoff(monkeypatch):
    monkeypatch.setattr(files.time, "sleep", lambda s: None)
    for error in (ConnectionError("reset"), TimeoutError("slow"), HttpError(503), HttpError(429)):
        op = Flaky(2, error)
        assert files._retrying("read", "gs://b/x", op) == "ok" and op.calls == 3


def test_lasting_and_permanent_errors_name_the_object(monkeypatch):
    monkeypatch.setattr(files.time, "sleep", lambda s: None)
    op = Flaky(99, ConnectionError("reset"))
    with pytest.raises(StorageError, match="cannot read gs://b/x"):
        files._retrying("read", "gs://b/x", op)
    assert op.calls == files.RETRIES
    denied = Flaky(99, PermissionError("403 Forbidden"))
    with pytest.raises(StorageError, match="cannot write s3://b/y: permission denied"):
        files._retrying("write", "s3://b/y", denied)
    assert denied.calls == 1  # not transient: no retry
    missing = Flaky(99, FileNotFoundError("no such object"))
    with pytest.raises(StorageError, match="not found"):
        files._retrying("read", "gs://b/z", missing)


# ------------------------------------------------------------------ block reads of objects

OBJECT = bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8))


def fetch_from(path: str):
    """The block reader's fetch for ``path``: ranged reads through core.files."""
    return lambda start, length: files.read_range(path, start, length)


@pytest.fixture(scope="module")
def memory_object() -> str:
    path = f"memory://blocks-{uuid.uuid4().hex[:8]}/object.bin"
    files.write_bytes_atomically(path, OBJECT)
    return path


@settings(max_examples=60, deadline=None)
@given(
    block=st.integers(1, 700),
    ahead=st.integers(0, 3),
    ops=st.lists(st.tuples(st.integers(-10, 5200), st.integers(-1, 1500)), max_size=12),
)
def test_block_reads_give_the_objects_bytes_at_any_seek(memory_object, block, ahead, ops):
    with BlockReader(fetch_from(memory_object), len(OBJECT), block_bytes=block, ahead=ahead) as f:
        pos = 0
        for seek, n in ops:
            if seek >= 0:
                pos = f.seek(seek)
            want = OBJECT[pos:] if n < 0 else OBJECT[pos : pos + n]
            assert f.read(n) == want
            pos += len(want)
            assert f.tell() == pos


def test_a_scan_in_order_fetches_each_block_once(memory_object):
    with files.open_read(memory_object) as f:
        assert f.read() == OBJECT
    with BlockReader(fetch_from(memory_object), len(OBJECT), block_bytes=512, ahead=3) as f:
        while f.read(100):
            pass
        assert f.requests == -(-len(OBJECT) // 512)
