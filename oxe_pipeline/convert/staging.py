"""Where a conversion writes before its output exists: a lock, a staging folder, a publish.

Layout next to the final ``DATA_DIR/NAME/VERSION``::

    DATA_DIR/NAME/.VERSION.lock          held (flock) by the one writer; says who it is
    DATA_DIR/NAME/.VERSION.incomplete/   shards and per-shard done markers, resumable
    DATA_DIR/NAME/VERSION/               appears only by a rename of the finished staging folder

A reader that lists ``DATA_DIR/NAME`` sees either nothing or a finished dataset: the hidden
staging folder has no dataset_info.json until the last moment, and a dot name that no TFDS
version matches.

On an object store (gs://, s3://) there is no rename of a folder and no flock, so the same three
names keep their promises another way: the lock is an object created only if absent (a
conditional create; its holder refreshes a heartbeat in it, and a lock whose holder is gone, a
dead pid on the same host or a heartbeat older than ``LOCK_STALE_S``, is taken over); the staging
prefix is resumed the same way; publishing copies the staged objects to ``VERSION/`` (server-side)
and writes ``schema.COMMIT_FILE`` last. Readers treat a dataset prefix without that object as
absent, so a reader never sees a half-published dataset; an overwrite deletes the old marker
first.

Working files in the staging folder, removed before it is published: ``plan.json`` (the run
fingerprint the folder belongs to), ``failure.json`` (what a failed worker reports), and per
unit ``SHARD.done.json``, ``SHARD.stats.pkl``, ``SHARD.progress`` (see ``convert.units``), the same
for each part ``SHARD.part-START-STOP`` of a unit run as pieces (see ``convert.pieces``), plus
``split-SPLIT.stats.pkl`` (a split's merged statistics).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import sys
import threading
import time
import uuid

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OutputError, StorageError
from oxe_pipeline.io.rlds import read_conversion

PLAN_FILE = "plan.json"
FAILURE_FILE = "failure.json"
MARKER_SUFFIX = ".done.json"
STATS_SUFFIX = ".stats.pkl"
PROGRESS_SUFFIX = ".progress"
PART_INFIX = ".part-"  # a piece's part of a shard (convert.pieces): SHARD.part-START-STOP


LOCK_STALE_S = 600  # an object-store lock whose heartbeat is older than this is abandoned
LOCK_HEARTBEAT_S = 60


def _holder_info() -> dict:
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": " ".join(sys.argv),
        "heartbeat": time.time(),
    }


class OutputLock:
    """An exclusive, non-blocking lock on one output; released on exit or when the process dies
    (on an object store: when its heartbeat stops, see the module docstring).

    Raises OutputError naming the holder (pid, host, start time, command) when taken.
    """

    def __init__(self, path: str):
        self.path = path
        self._fd: int | None = None
        self._beat: threading.Event | None = None

    def __enter__(self) -> OutputLock:
        if files.is_url(self.path):
            self._take_object()
            return self
        os.makedirs(os.path.dirname(self.path), exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise self._taken(holder) from None
        info = _holder_info()
        del info["heartbeat"]
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        os.fsync(fd)
        self._fd = fd
        return self

    def _taken(self, holder: str) -> OutputError:
        return OutputError(
            f"output {files.dirname(self.path)} is being written by another conversion: {holder}; "
            "wait for it to finish (or stop it) and run again"
        )

    def _take_object(self) -> None:
        files.makedirs(self.path)
        for _ in range(3):
            try:
                files.create_exclusive(self.path, json.dumps(_holder_info()).encode())
                break
            except FileExistsError:
                try:
                    holder = files.read_json(self.path)
                except (StorageError, ValueError):
                    continue  # released meanwhile (or half-visible): try again
                if not _abandoned(holder):
                    raise self._taken(_describe_holder(holder)) from None
                files.remove(self.path)
        else:
            raise self._taken("a writer that keeps taking it")
        self._beat = threading.Event()
        threading.Thread(target=self._heartbeat, args=(self._beat,), daemon=True).start()

    def _heartbeat(self, stop: threading.Event) -> None:
        while not stop.wait(LOCK_HEARTBEAT_S):
            files.write_json_atomically(self.path, _holder_info())

    def __exit__(self, *exc) -> None:
        if self._beat is not None:
            self._beat.set()
            self._beat = None
            files.remove(self.path)
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def _abandoned(holder: dict) -> bool:
    """An object-store lock whose writer is gone: a dead pid on this host, or a stale heartbeat."""
    if holder.get("host") == socket.gethostname():
        try:
            os.kill(int(holder.get("pid", -1)), 0)
        except (ProcessLookupError, ValueError):
            return True
        except PermissionError:
            return False
    return time.time() - float(holder.get("heartbeat", 0)) > LOCK_STALE_S


def _describe_holder(info: dict) -> str:
    if not info:
        return "an unknown process"
    return f"pid {info.get('pid')} on {info.get('host')} since {info.get('started')} (`{info.get('command')}`)"


def _read_holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (ValueError, OSError):
        info = {}
    return _describe_holder(info)


def paths(data_dir: str, name: str, version: str) -> dict[str, str]:
    """The final, staging and lock paths of one output."""
    base = files.join(data_dir, name)
    return {
        "final": files.join(base, version),
        "staging": files.join(base, f".{version}.incomplete"),
        "lock": files.join(base, f".{version}.lock"),
    }


def output_exists(final: str) -> bool:
    """Whether a published dataset is at ``final`` (on an object store: its commit marker)."""
    if files.is_url(final):
        return files.exists(files.join(final, schema.COMMIT_FILE))
    return os.path.exists(final)


def publish(staging: str, final: str, *, overwrite: bool) -> None:
    """Move the finished staging folder into place.

    With ``overwrite``, an existing output is first renamed aside and removed only after the new
    one is in place, so a crash leaves either the old or the new dataset under ``final``. On an
    object store, see the module docstring.
    """
    if files.is_url(final):
        _publish_objects(staging, final, overwrite=overwrite)
        return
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


def _publish_objects(staging: str, final: str, *, overwrite: bool) -> None:
    """Publish on an object store: copy every staged object to ``final``, the commit marker
    last; an old dataset there loses its marker first (so it is never half old, half new)."""
    marker = files.join(final, schema.COMMIT_FILE)
    if files.exists(final):
        if files.exists(marker) and not overwrite:
            raise OutputError(
                f"output {final} appeared while converting; not replacing it (use --overwrite)"
            )
        files.remove(marker)  # from here on, readers see no dataset at `final`
        files.rmtree(final)
    names = files.listdir(staging)
    for name in names:
        files.copy(files.join(staging, name), files.join(final, name))
    files.write_json_atomically(
        marker, {"published": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "objects": names}
    )
    files.rmtree(staging)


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
    info_path = files.join(final, "dataset_info.json")
    if not files.exists(info_path):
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
    info = files.join(final, "dataset_info.json")
    try:
        standardizer = read_conversion(final).get("standardizer")
        dataset = files.read_json(info).get("name")
    except (OSError, ValueError, StorageError):
        return False
    return standardizer == name and dataset == name


def prepare(staging_dir: str, fingerprint: str) -> None:
    """Make ``staging_dir`` ready for a run with ``fingerprint``: keep what a run with the same
    fingerprint left (to resume), else start empty; drop a failure report and cut-off writes."""
    plan_path = files.join(staging_dir, PLAN_FILE)
    if files.isdir(staging_dir):
        try:
            previous = files.read_json(plan_path).get("fingerprint")
        except (OSError, ValueError, StorageError):
            previous = None
        if previous != fingerprint:
            files.rmtree(staging_dir)  # left by a run with other settings: nothing to reuse
    files.makedirs(staging_dir)
    files.remove(files.join(staging_dir, FAILURE_FILE))
    for name in files.listdir(staging_dir):
        if ".tmp-" in name:  # a write cut off by a killed run (we hold the lock: nobody else's)
            files.remove(files.join(staging_dir, name))
    files.write_json_atomically(plan_path, {"fingerprint": fingerprint})


def remove_working_files(staging_dir: str) -> None:
    """Remove the markers, progress counters, statistics pickles, plan, cut-off writes and
    leftover parts from a finished ``staging_dir``, leaving only what is published."""
    for name in files.listdir(staging_dir):
        if (
            name.endswith((MARKER_SUFFIX, PROGRESS_SUFFIX, STATS_SUFFIX))
            or name == PLAN_FILE
            or ".tmp-" in name
            or PART_INFIX in name
        ):
            files.remove(files.join(staging_dir, name))
