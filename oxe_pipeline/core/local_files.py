"""The local side of ``files.py``: what it does with a local path in more than a line. Callers
go through ``files``, which sends a URL to the object store instead."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator
from typing import IO


def entries(path: str) -> dict[str, tuple[int, int]]:
    """Name -> (size, mtime in ns) of the files directly in folder ``path``, by one scandir."""
    out = {}
    with os.scandir(path) as it:
        for e in it:
            if e.is_file():
                st = e.stat()
                out[e.name] = (st.st_size, st.st_mtime_ns)
    return out


def walk_datasets(path: str, marker: str) -> list[str]:
    """Folders at or below ``path`` (not hidden ones) holding a file named ``marker``, sorted; a
    returned folder is not searched further."""
    found = []
    for root, dirs, names in os.walk(path):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        if marker in names:
            found.append(root)
            dirs[:] = []
    return found


def read_bytes(path: str) -> bytes:
    """The whole content of the file at ``path``."""
    with open(path, "rb") as f:
        return f.read()


def read_range(path: str, start: int, length: int) -> bytes:
    """``length`` bytes of the file at ``path`` from ``start``."""
    with open(path, "rb") as f:
        f.seek(start)
        return f.read(length)


@contextlib.contextmanager
def atomic_output(path: str, *, durable: bool = True) -> Iterator[IO[bytes]]:
    """A binary file written as ``PATH.tmp-XXXXXXXX``, fsynced (``durable``) and renamed over
    ``path`` when the block ends without an error; on an error it is removed."""
    tmp = f"{path}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        with open(tmp, "wb") as f:
            yield f
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def create_exclusive(path: str, data: bytes) -> None:
    """Create ``path`` holding ``data`` (O_EXCL); FileExistsError when something is there."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def remove(path: str) -> None:
    """Delete the file at ``path`` (absent is fine)."""
    with contextlib.suppress(FileNotFoundError):
        os.remove(path)


@contextlib.contextmanager
def downloaded(named: list[tuple[str, str]], read: Callable[[str], bytes]) -> Iterator[list[str]]:
    """Local files in a temporary folder (removed afterwards), one per (file name, source):
    each holds ``read(source)`` (``files.read_bytes``) -> their paths, in order."""
    tmp = tempfile.mkdtemp(prefix="oxe-remote-")
    try:
        out = []
        for name, source in named:
            local = os.path.join(tmp, name)
            with open(local, "wb") as f:
                f.write(read(source))
            out.append(local)
        yield out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
