"""Where a conversion writes before its output exists: a lock, a staging folder, a publish.

Layout next to the final ``DATA_DIR/NAME/VERSION``::

    DATA_DIR/NAME/.VERSION.lock          held (flock) by the one writer; says who it is
    DATA_DIR/NAME/.VERSION.incomplete/   shards and per-shard done markers, resumable
    DATA_DIR/NAME/VERSION/               appears only by a rename of the finished staging folder

A reader that lists ``DATA_DIR/NAME`` sees either nothing or a finished dataset: the hidden
staging folder has no dataset_info.json until the last moment, and a dot name that no TFDS
version matches.

Working files in the staging folder, removed before it is published: ``plan.json`` (the run
fingerprint the folder belongs to), ``failure.json`` (what a failed worker reports), and per
unit ``SHARD.done.json``, ``SHARD.stats.pkl``, ``SHARD.progress`` (see ``convert.units``), plus
``split-SPLIT.stats.pkl`` (a split's merged statistics).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import sys
import time
import uuid

from oxe_pipeline.core import files
from oxe_pipeline.core.errors import OutputError
from oxe_pipeline.io.rlds import read_conversion

PLAN_FILE = "plan.json"
FAILURE_FILE = "failure.json"
MARKER_SUFFIX = ".done.json"
STATS_SUFFIX = ".stats.pkl"
PROGRESS_SUFFIX = ".progress"


class OutputLock:
    """An exclusive, non-blocking lock on one output; released on exit or when the process dies.

    Raises OutputError naming the holder (pid, host, start time, command) when taken.
    """

    def __init__(self, path: str):
        self.path = path
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        os.makedirs(os.path.dirname(self.path), exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise OutputError(
                f"output {os.path.dirname(self.path)} is being written by another conversion: {holder}; "
                "wait for it to finish (or stop it) and run again"
            ) from None
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "command": " ".join(sys.argv),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        os.fsync(fd)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def _read_holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (ValueError, OSError):
        info = {}
    if not info:
        return "an unknown process"
    return f"pid {info.get('pid')} on {info.get('host')} since {info.get('started')} (`{info.get('command')}`)"


def paths(data_dir: str, name: str, version: str) -> dict[str, str]:
    """The final, staging and lock paths of one output."""
    base = os.path.join(data_dir, name)
    return {
        "final": os.path.join(base, version),
        "staging": os.path.join(base, f".{version}.incomplete"),
        "lock": os.path.join(base, f".{version}.lock"),
    }


def publish(staging: str, final: str, *, overwrite: bool) -> None:
    """Move the finished staging folder into place.

    With ``overwrite``, an existing output is first renamed aside and removed only after the new
    one is in place, so a crash leaves either the old or the new dataset under ``final``.
    """
    aside = None
    if os.path.exists(final):
        if not overwrite:
            raise OutputError(
                f"output {final} appeared while converting; not replacing it (use --overwrite)"
            )
        aside = f"{final}.old-{uuid.uuid4().hex[:8]}"
        os.rename(final, aside)
    os.rename(staging, final)
    _fsync_dir(os.path.dirname(final))
    if aside:
        shutil.rmtree(aside, ignore_errors=True)


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def describe_existing(final: str) -> str:
    """A short description of what an existing output folder holds, for error messages."""
    info_path = os.path.join(final, "dataset_info.json")
    if not os.path.exists(info_path):
        return "a folder that is not a TFDS dataset"
    try:
        info = files.read_json(info_path)
    except ValueError:
        return "a folder with an unreadable dataset_info.json"
    try:
        conv = read_conversion(final)
    except ValueError:
        conv = {}
    what = f"dataset {info.get('name')!r} {info.get('version')}"
    if conv:
        what += f" converted from {conv.get('source_path')} by standardizer {conv.get('standardizer')} {conv.get('standardizer_version')}"
    return what


def holds_conversion_of(final: str, name: str) -> bool:
    """True when ``final`` is an oxe-pipeline conversion of dataset ``name`` (safe to replace)."""
    info = os.path.join(final, "dataset_info.json")
    try:
        standardizer = read_conversion(final).get("standardizer")
        dataset = files.read_json(info).get("name")
    except (OSError, ValueError):
        return False
    return standardizer == name and dataset == name


def prepare(staging_dir: str, fingerprint: str) -> None:
    """Make ``staging_dir`` ready for a run with ``fingerprint``: keep what a run with the same
    fingerprint left (to resume), else start empty; drop a failure report and cut-off writes."""
    plan_path = os.path.join(staging_dir, PLAN_FILE)
    if os.path.isdir(staging_dir):
        try:
            previous = files.read_json(plan_path).get("fingerprint")
        except (OSError, ValueError):
            previous = None
        if previous != fingerprint:
            shutil.rmtree(staging_dir)  # left by a run with other settings: nothing to reuse
    os.makedirs(staging_dir, exist_ok=True)
    failure = os.path.join(staging_dir, FAILURE_FILE)
    if os.path.exists(failure):
        os.remove(failure)
    for name in os.listdir(staging_dir):
        if ".tmp-" in name:  # a write cut off by a killed run (we hold the lock: nobody else's)
            os.remove(os.path.join(staging_dir, name))
    files.write_json_atomically(plan_path, {"fingerprint": fingerprint})


def remove_working_files(staging_dir: str) -> None:
    """Remove the markers, progress counters, statistics pickles, plan and cut-off writes from a
    finished ``staging_dir``, leaving only what is published."""
    for name in os.listdir(staging_dir):
        if (
            name.endswith((MARKER_SUFFIX, PROGRESS_SUFFIX, STATS_SUFFIX))
            or name == PLAN_FILE
            or ".tmp-" in name
        ):
            os.remove(os.path.join(staging_dir, name))
