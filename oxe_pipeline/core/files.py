"""Files and objects: the one place that knows local paths from URLs (gs://, s3://).

Every path a user gives (a source, a data dir, a dataset in a manifest) goes through these
functions. Local paths use the operating system directly; URLs go through fsspec (gcsfs, s3fs),
with its retries plus ours (``_retrying``) for transient errors, and errors that name the
object: a missing bucket or object, missing credentials or a denied permission is a
``StorageError`` (exit code 2).

Writes are all-or-nothing everywhere: locally through a temporary file and a rename, on an object
store by uploading a finished local file as one object (an object appears only when its upload
completes). The local side of what takes more than a line is ``local_files.py``. Object stores have no rename of a folder: see ``convert/staging.py`` for how a
dataset is published there (a commit marker written last).

Object stores are reached as configured by the usual environment: Google's application
credentials or ``STORAGE_EMULATOR_HOST`` (then anonymous) for gs://, the AWS variables
(``AWS_ENDPOINT_URL``, keys, region) for s3://.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import posixpath
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from typing import IO, Any

from oxe_pipeline.core import local_files
from oxe_pipeline.core.block_reader import BlockReader
from oxe_pipeline.core.errors import StorageError

URL_SCHEMES = ("gs", "gcs", "s3", "memory")
# attempts for a transient error (5xx, 429, a dropped connection), with backoff, around the
# client's own (gcsfs: 6 attempts, botocore: 5), so an object gets up to 3 x 6 tries;
# OXE_STORAGE_RETRIES sets it (1: only the client's)
RETRIES = 3


def is_url(path: str) -> bool:
    """True for ``gs://...``, ``s3://...`` (and fsspec's ``memory://``); False for local paths."""
    return "://" in str(path) and str(path).split("://", 1)[0] in URL_SCHEMES


def join(base: str, *parts: str) -> str:
    """Join path parts: ``/`` for URLs, the OS separator for local paths."""
    if is_url(base):
        return posixpath.join(str(base).rstrip("/"), *parts)
    return os.path.join(base, *parts)


def dirname(path: str) -> str:
    """The folder of ``path`` (the prefix, for a URL)."""
    if is_url(path):
        scheme, rest = path.split("://", 1)
        return f"{scheme}://{posixpath.dirname(rest.rstrip('/'))}"
    return os.path.dirname(path)


def basename(path: str) -> str:
    """The last part of ``path``."""
    return posixpath.basename(path.rstrip("/")) if is_url(path) else os.path.basename(path)


def absolute(path: str) -> str:
    """An absolute form of ``path`` (URLs are already absolute)."""
    return str(path).rstrip("/") if is_url(path) else os.path.abspath(path)


# ------------------------------------------------------------------ the object-store backend

_FILESYSTEMS: dict[tuple, Any] = {}


def _filesystem(path: str):
    """(fsspec filesystem, path without scheme) for a URL; instances cached per endpoint."""
    import fsspec  # lazily: only object-store paths need it

    scheme = path.split("://", 1)[0]
    protocol = "gs" if scheme == "gcs" else scheme
    options: dict[str, Any] = {}
    if protocol == "gs":
        os.environ.setdefault("GCSFS_EXPERIMENTAL_ZB_HNS_SUPPORT", "false")  # no gRPC probe
        if os.environ.get("STORAGE_EMULATOR_HOST"):
            options["token"] = "anon"
    key = (protocol, os.environ.get("STORAGE_EMULATOR_HOST"), os.environ.get("AWS_ENDPOINT_URL"))
    if key not in _FILESYSTEMS:
        # our own cache, keyed by the endpoint: fsspec's would hand back a client of another one
        _FILESYSTEMS[key] = fsspec.filesystem(protocol, skip_instance_cache=True, **options)
    return _FILESYSTEMS[key], path.split("://", 1)[1]


def _is_transient(exc: BaseException) -> bool:
    if isinstance(exc, (ConnectionError, TimeoutError)):
        return True
    code = getattr(exc, "code", None) or getattr(exc, "status", None)
    response = getattr(exc, "response", None)
    if isinstance(response, dict):  # botocore ClientError
        code = response.get("ResponseMetadata", {}).get("HTTPStatusCode", code)
    return isinstance(code, int) and (code == 429 or code >= 500)


def _storage_error(exc: BaseException, what: str, path: str) -> StorageError:
    name = type(exc).__name__
    text = str(exc) or name
    if isinstance(exc, FileNotFoundError):
        reason = f"not found ({text}): check the bucket and the path"
    elif isinstance(exc, PermissionError) or "403" in text or "Forbidden" in text:
        reason = f"permission denied ({text})"
    elif "credential" in (text + name).lower() or "token" in name.lower():
        reason = f"no usable credentials ({name}: {text})"
    else:
        reason = f"{name}: {text}"
    return StorageError(f"cannot {what} {path}: {reason}")


def _retrying(what: str, path: str, fn: Callable[[], Any]) -> Any:
    """Run ``fn`` (an object-store call on ``path``), retrying transient errors with backoff;
    any other error becomes a StorageError naming the object."""
    retries = max(1, int(os.environ.get("OXE_STORAGE_RETRIES", RETRIES)))
    for attempt in range(retries):
        try:
            return fn()
        except StorageError:
            raise
        except FileExistsError:
            raise
        except Exception as exc:
            if _is_transient(exc) and attempt < retries - 1:
                time.sleep(min(0.2 * 2**attempt, 5.0))
                continue
            raise _storage_error(exc, what, path) from exc
    raise AssertionError("unreachable")


# ------------------------------------------------------------------------------- queries


def exists(path: str) -> bool:
    """True when a file, folder or object (or a prefix holding objects) is at ``path``."""
    if not is_url(path):
        return os.path.exists(path)
    fs, p = _filesystem(path)
    return bool(_retrying("look up", path, lambda: fs.exists(p)))


def forget_listings(path: str) -> None:
    """Drop this process's cached listings of an object-store prefix, so the next look-ups see
    what other processes (pipeline workers) wrote there since; nothing for a local path."""
    if is_url(path):
        fs, p = _filesystem(path)
        fs.invalidate_cache(p)


def isdir(path: str) -> bool:
    """True for a local folder, or a prefix that holds objects."""
    if not is_url(path):
        return os.path.isdir(path)
    fs, p = _filesystem(path)
    return bool(_retrying("look up", path, lambda: fs.isdir(p)))


def listdir(path: str) -> list[str]:
    """The names directly under a folder or prefix, sorted ([] for an absent prefix)."""
    if not is_url(path):
        return sorted(os.listdir(path))
    fs, p = _filesystem(path)
    if not _retrying("look up", path, lambda: fs.exists(p)):
        return []
    fs.invalidate_cache(p)
    names = _retrying("list", path, lambda: fs.ls(p, detail=False))
    return sorted(
        posixpath.basename(n.rstrip("/")) for n in names if n.rstrip("/") != p.rstrip("/")
    )


def size(path: str) -> int:
    """Size in bytes of a file or object."""
    if not is_url(path):
        return os.path.getsize(path)
    fs, p = _filesystem(path)
    return int(_retrying("look up", path, lambda: fs.size(p)))


def change_token(path: str) -> int | str:
    """Something that changes when the file is rewritten: the local mtime in ns, or the object's
    content hash (md5 / crc32c / ETag), which a server-side copy keeps."""
    if not is_url(path):
        return os.stat(path).st_mtime_ns
    fs, p = _filesystem(path)
    return _token(_retrying("look up", path, lambda: fs.info(p)))


def _token(info: dict) -> str:
    """An object's content-derived change token (md5 / crc32c / ETag survive a server-side copy)."""
    for key in ("md5Hash", "crc32c", "ETag", "etag", "generation", "mtime"):
        if info.get(key):
            return str(info[key]).strip('"')
    return ""


def entries(path: str) -> dict[str, tuple[int, int | str]]:
    """Name -> (size, change token) of the files directly in a folder or prefix, in one listing
    (one request on an object store; see ``change_token``)."""
    if not is_url(path):
        return local_files.entries(path)
    fs, p = _filesystem(path)
    fs.invalidate_cache(p)
    listing = _retrying("list", path, lambda: fs.ls(p, detail=True))
    return {
        posixpath.basename(i["name"].rstrip("/")): (int(i.get("size") or 0), _token(i))
        for i in listing
        if i.get("type") == "file"
    }


def walk_datasets(path: str, marker: str) -> list[str]:
    """Folders at or below ``path`` (not hidden ones) that hold a file named ``marker``, sorted;
    the search does not descend into a folder it returns."""
    if not is_url(path):
        return local_files.walk_datasets(path, marker)
    fs, p = _filesystem(path)
    scheme = path.split("://", 1)[0]
    hits = _retrying("list", path, lambda: fs.glob(posixpath.join(p.rstrip("/"), "**", marker)))
    folders = sorted({posixpath.dirname(h) for h in hits})
    folders = [f for f in folders if not any(part.startswith(".") for part in f.split("/"))]
    return [f"{scheme}://{f}" for f in folders if not any(f.startswith(o + "/") for o in folders)]


# -------------------------------------------------------------------------------- reading


def open_read(path: str) -> IO[bytes]:
    """A binary file object for reading; an object is read in blocks of ranged requests, the
    next ones fetched concurrently while it is read in order (``block_reader.py``)."""
    if not is_url(path):
        return open(path, "rb")  # the caller closes it
    return BlockReader(lambda start, length: read_range(path, start, length), size(path))


def read_bytes(path: str) -> bytes:
    """The whole content of a file or object."""
    if not is_url(path):
        return local_files.read_bytes(path)
    fs, p = _filesystem(path)
    return _retrying("read", path, lambda: fs.cat_file(p))


def read_range(path: str, start: int, length: int) -> bytes:
    """``length`` bytes from ``start``: one ranged request on an object store."""
    if not is_url(path):
        return local_files.read_range(path, start, length)
    fs, p = _filesystem(path)
    return _retrying("read", path, lambda: fs.cat_file(p, start=start, end=start + length))


def read_json(path: str) -> Any:
    """Parse the JSON file or object at ``path``."""
    return json.loads(read_bytes(path))


def file_sha256(path: str) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open_read(path) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@contextlib.contextmanager
def local_copies(paths: list[str]) -> Iterator[list[str]]:
    """Local files holding the content of ``paths`` (the paths themselves when local; downloads
    into a temporary folder, removed afterwards, for URLs). For libraries that read local files
    only, like TFDS's metadata reader."""
    if not any(is_url(p) for p in paths):
        yield list(paths)
        return
    with local_files.downloaded([(basename(p), p) for p in paths], read_bytes) as out:
        yield out


# -------------------------------------------------------------------------------- writing


def check_bucket(path: str, what: str = "read") -> None:
    """For a URL, raise StorageError naming the bucket when it does not exist (local: nothing)."""
    if not is_url(path):
        return
    fs, p = _filesystem(path)
    bucket = p.split("/", 1)[0]
    if not _retrying("look up the bucket of", path, lambda: fs.exists(bucket)):
        raise StorageError(f"cannot {what} {path}: bucket {bucket!r} does not exist")


def makedirs(path: str) -> None:
    """Create a local folder and its parents; for a URL, check that the bucket exists (object
    stores have no folders)."""
    if not is_url(path):
        os.makedirs(path, exist_ok=True)
        return
    check_bucket(path, "write")


@contextlib.contextmanager
def atomic_output(path: str, *, durable: bool = True) -> Iterator[IO[bytes]]:
    """A binary file to write ``path`` through: locally ``PATH.tmp-XXXXXXXX``, fsynced
    (``durable``) and renamed over ``path`` when the block ends without an error; for a URL a
    local temporary file uploaded as one object at the end. On any error (a full disk, a kill)
    nothing appears under ``path``. Resuming code removes leftover ``*.tmp-*`` files."""
    if not is_url(path):
        with local_files.atomic_output(path, durable=durable) as f:
            yield f
        return
    fd, tmp = tempfile.mkstemp(prefix="oxe-upload-")
    os.close(fd)
    try:
        with open(tmp, "wb") as f:
            yield f
        fs, p = _filesystem(path)
        _retrying("write", path, lambda: fs.put_file(tmp, p))
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_bytes_atomically(path: str, data: bytes, *, durable: bool = True) -> None:
    """Write ``data`` to ``path`` all-or-nothing (see ``atomic_output``); ``durable=False`` skips
    the fsync, for files rewritten constantly like progress counters."""
    if is_url(path):
        fs, p = _filesystem(path)
        _retrying("write", path, lambda: fs.pipe_file(p, data))
        return
    with atomic_output(path, durable=durable) as f:
        f.write(data)


def write_json_atomically(path: str, obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON, atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True) + "\n"
    write_bytes_atomically(path, text.encode())


def create_exclusive(path: str, data: bytes) -> None:
    """Create ``path`` holding ``data`` only if nothing is there; raises FileExistsError
    otherwise. Local: O_EXCL. Objects: a conditional create (S3 If-None-Match, GCS
    ifGenerationMatch=0), exclusive where the store honours it."""
    if not is_url(path):
        local_files.create_exclusive(path, data)
        return
    fs, p = _filesystem(path)

    def create():
        if fs.exists(p):
            raise FileExistsError(path)
        with fs.open(p, "xb") as f:
            f.write(data)

    _retrying("create", path, create)


def remove(path: str) -> None:
    """Delete one file or object (absent is fine)."""
    if not is_url(path):
        local_files.remove(path)
        return
    fs, p = _filesystem(path)

    def delete():
        with contextlib.suppress(FileNotFoundError):
            fs.rm_file(p)

    _retrying("delete", path, delete)


def rmtree(path: str) -> None:
    """Delete a folder or every object under a prefix (absent is fine)."""
    if not is_url(path):
        shutil.rmtree(path, ignore_errors=True)
        return
    fs, p = _filesystem(path)
    if _retrying("look up", path, lambda: fs.exists(p)):
        _retrying("delete", path, lambda: fs.rm(p, recursive=True))
    fs.invalidate_cache()


def copy(src: str, dst: str) -> None:
    """Copy one file or object (server-side between objects of one store)."""
    if not is_url(src) and not is_url(dst):
        shutil.copyfile(src, dst)
        return
    if is_url(src) and is_url(dst) and src.split("://")[0] == dst.split("://")[0]:
        fs, s = _filesystem(src)
        _, d = _filesystem(dst)
        _retrying("copy", src, lambda: fs.copy(s, d))
        return
    write_bytes_atomically(dst, read_bytes(src))
