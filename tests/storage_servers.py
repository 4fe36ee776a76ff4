"""Real object-storage servers for tests, started on 127.0.0.1 and stopped afterwards: a GCS
emulator (PyPI gcp-storage-emulator) and an S3 server (PyPI moto[server]). Nothing else on the
network is contacted; every wait is bounded."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

START_TIMEOUT_S = 30


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(port: int, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited with code {proc.returncode} before listening")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
            return
        time.sleep(0.1)
    raise RuntimeError(f"{what} did not listen on 127.0.0.1:{port} within {START_TIMEOUT_S} s")


def _tool(name: str) -> str:
    """A console script of this virtualenv (beside the interpreter), else from PATH."""
    here = os.path.join(os.path.dirname(sys.executable), name)
    return here if os.path.exists(here) else (shutil.which(name) or name)


@contextlib.contextmanager
def _server(cmd: list[str], port: int, what: str) -> Iterator[None]:
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(port, proc, what)
        yield
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@contextlib.contextmanager
def gcs_emulator() -> Iterator[dict[str, str]]:
    """A GCS emulator; yields the environment that points gcsfs at it."""
    port = free_port()
    cmd = [_tool("gcp-storage-emulator"), "start", "--host=127.0.0.1", f"--port={port}"]
    with _server([*cmd, "--in-memory"], port, "the GCS emulator"):
        yield {
            "STORAGE_EMULATOR_HOST": f"http://127.0.0.1:{port}",
            "GCSFS_EXPERIMENTAL_ZB_HNS_SUPPORT": "false",
        }


@contextlib.contextmanager
def s3_server() -> Iterator[dict[str, str]]:
    """A moto S3 server; yields the environment that points s3fs/botocore at it."""
    port = free_port()
    with _server([_tool("moto_server"), "-H", "127.0.0.1", "-p", str(port)], port, "moto"):
        yield {
            "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
            "AWS_ACCESS_KEY_ID": "testing",
            "AWS_SECRET_ACCESS_KEY": "testing",
            "AWS_DEFAULT_REGION": "us-east-1",
        }


@contextlib.contextmanager
def environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the block (subprocesses inherit them), then restore."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def make_bucket(url: str) -> None:
    """Create the bucket of ``url`` (gs://BUCKET/... or s3://BUCKET/...) on the test server."""
    import fsspec

    scheme, rest = url.split("://", 1)
    options = {"token": "anon"} if scheme == "gs" else {}
    fs = fsspec.filesystem(scheme, skip_instance_cache=True, **options)
    with contextlib.suppress(FileExistsError):
        fs.mkdir(rest.split("/", 1)[0])


def upload_tree(local: str, url: str) -> None:
    """Copy a local folder's files to ``url`` (one object per file, same relative names)."""
    from oxe_pipeline.core import files

    for root, _, names in os.walk(local):
        for name in names:
            rel = os.path.relpath(os.path.join(root, name), local).replace(os.sep, "/")
            files.copy(os.path.join(root, name), files.join(url, rel))
