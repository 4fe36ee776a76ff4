"""Files: atomic writes, JSON, content hashes. Every file the project writes goes through here, so
nothing appears half-written under its final name."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import uuid
from collections.abc import Iterator
from typing import IO, Any


@contextlib.contextmanager
def atomic_output(path: str, *, durable: bool = True) -> Iterator[IO[bytes]]:
    """Open ``PATH.tmp-XXXXXXXX`` for binary writing; when the block ends without an error, fsync
    it (``durable``) and rename it over ``path``. On any error (a full disk, a kill) the temporary
    file is removed and ``path`` is untouched. Resuming code removes leftover ``*.tmp-*`` files."""
    tmp = f"{path}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        with open(tmp, "wb") as f:
            yield f
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_bytes_atomically(path: str, data: bytes, *, durable: bool = True) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (see ``atomic_output``);
    ``durable=False`` skips the fsync, for files rewritten constantly like progress counters."""
    with atomic_output(path, durable=durable) as f:
        f.write(data)


def write_json_atomically(path: str, obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON, atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True) + "\n"
    write_bytes_atomically(path, text.encode())


def read_json(path: str) -> Any:
    """Parse the JSON file at ``path``."""
    with open(path) as f:
        return json.load(f)


def file_sha256(path: str) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
