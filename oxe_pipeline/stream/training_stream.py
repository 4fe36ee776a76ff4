"""The training stream: trajectories -> frames -> weighted interleave -> shuffle -> decode -> batch.

Composed in one place (``Stream``), in Octo's order:

    per dataset (cheap, images still encoded; trajectory.py):
        episode -> normalize action/proprio -> goal indices -> task choice -> history window
                -> action chunks -> subsample <= 100 steps -> frames
    across datasets (cheap):
        interleave by the manifest's weights -> shuffle buffer of N encoded frames
    per sample (costly, parallel threads; frames.py):
        decode each distinct image once -> crop/resize -> colour jitter -> [-1, 1] -> batch

Determinism: everything random up to the shuffle is drawn in one producer thread from seeded
generators, in order, including one augmentation seed per sample; the worker threads only
compute. So a seed gives the same batches every run, whatever the thread timing.

Resuming: ``Stream.state()`` is the state of the cheap stages as of the last batch handed to
the consumer (JSON, no image bytes; ``stream_state.py``): the producer takes a snapshot with
every batch it makes and the shuffle buffer's changes since the previous one, so batches made
but not consumed (in the prefetch queue) are taken back out of it. ``Stream(..., resume=state)``
continues exactly there in about the time a fresh start takes, at any depth (see
``interleave.SampleSource.restore``). A state holding only ``samples`` (older checkpoints), or
``start_sample=n``, replays the cheap stages for n samples without decoding a pixel instead.

Memory: the shuffle buffer holds frames whose images are references to the encoded bytes of
their episode (no copies, no decoded pixels); decoded images exist only for the batches in
flight. No TensorFlow in the process (its import alone is ~700 MB of RSS).
"""

from __future__ import annotations

import collections
import concurrent.futures
import queue
import threading
from typing import Any

import numpy as np

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import stream_state
from oxe_pipeline.stream.batches import allocate_batch, materialize
from oxe_pipeline.stream.interleave import SampleSource
from oxe_pipeline.stream.manifest import load_manifest, settings_of


class Stream:
    """An endless iterator of numpy batches in Octo's layout (see ``batches.allocate_batch``).

    role: "train" or "val"; resume: a ``state()`` to continue from (one with only "samples"
    is replayed); start_sample: replay that many samples; rows: (start, stop) to decode only
    those rows of every batch (a process's part of a multi-process run: every process runs the
    same cheap stages, so the global batches are the same whatever the process count, and each
    decodes only its own rows); settings overrides the manifest's stream settings (e.g.
    batch_size, the global batch). ``replayed`` counts the samples replayed at start-up."""

    def __init__(
        self,
        manifest: dict[str, Any],
        *,
        role: str = "train",
        start_sample: int = 0,
        resume: dict[str, Any] | None = None,
        rows: tuple[int, int] | None = None,
        **overrides,
    ):
        self.manifest = manifest
        self.settings = settings_of(manifest, **overrides)
        self.role = role
        self.rows = (0, self.settings.batch_size) if rows is None else (int(rows[0]), int(rows[1]))
        if not 0 <= self.rows[0] < self.rows[1] <= self.settings.batch_size:
            raise OxeError(
                f"stream rows {self.rows} do not lie in a batch of {self.settings.batch_size}"
            )
        seed = self.settings.seed + (0 if role == "train" else 1_000_003)
        self.source = SampleSource(manifest, self.settings, role, seed)
        self.names = [d["name"] for d in manifest["datasets"]]
        try:
            self.samples = self._resume(resume, start_sample)
        except BaseException:
            self.source.close()
            raise
        # the snapshot of the last consumed batch, and the marks of batches made, not consumed
        self._lock = threading.Lock()  # held by the producer while it draws a batch
        self._marks_lock = threading.Lock()
        self._consumed, _ = self.source.mark()
        self._inflight: collections.deque = collections.deque()
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max(1, self.settings.workers), thread_name_prefix="oxe-decode"
        )
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, self.settings.prefetch))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, daemon=True, name="oxe-stream")
        self._thread.start()

    def _resume(self, resume: dict[str, Any] | None, start_sample: int) -> int:
        """Restore the source from ``resume`` or replay it for ``start_sample`` samples (or the
        ``samples`` of a state without a saved source) -> the samples it has emitted."""
        self.replayed = 0  # samples replayed at start-up (0 when restored from a state)
        if resume is not None:
            _check_resumable(resume, self.role, self.settings.seed)
            start_sample = int(resume["samples"])
        if resume is not None and resume.get("source") is not None:
            self.source.restore(resume["source"])
            if self.source.emitted != start_sample:
                raise OxeError(
                    f"stream state: {self.source.emitted} samples emitted, not {start_sample}"
                )
            return start_sample
        for _ in range(start_sample):  # replay the cheap stages: no image is decoded
            self.source.next()
        self.replayed = start_sample
        return start_sample

    def _produce(self) -> None:
        s = self.settings
        start, stop = self.rows
        try:
            while not self._stop.is_set():
                out = allocate_batch(
                    s,
                    stop - start,
                    self.manifest["action_dim"],
                    self.manifest["proprio_dim"],
                    s.action_horizon,
                )
                futures = []
                with self._lock:
                    for b in range(s.batch_size):  # every row is drawn; only ours is decoded
                        frame, seed = self.source.next()
                        if start <= b < stop:
                            futures.append(
                                self._pool.submit(
                                    materialize, frame, seed, b - start, out, s, self.names
                                )
                            )
                    mark = self.source.mark()
                    with self._marks_lock:
                        self._inflight.append(mark)
                while not self._stop.is_set():
                    try:
                        self._queue.put((out, futures, mark), timeout=0.2)
                        break
                    except queue.Full:
                        continue
        except BaseException as exc:  # hand the error to the consumer
            self._queue.put((exc, None, None))

    def __iter__(self):
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        out, futures, mark = self._queue.get()
        if futures is None:
            raise out
        for f in futures:
            f.result()
        with self._marks_lock:
            self._inflight.popleft()
            self._consumed = mark[0]
        self.samples += self.settings.batch_size
        return out

    def state(self) -> dict[str, Any]:
        """What a checkpoint needs to resume this stream exactly after the batches consumed so
        far (JSON; ``source``: the cheap stages' state, see ``stream_state.py``)."""
        with self._lock, self._marks_lock:
            refs = self.source.buffer_refs()
            journals = [journal for _, journal in self._inflight]
            snapshot = self._consumed
        stream_state.undo(refs, journals)
        return {
            "role": self.role,
            "samples": self.samples,
            "seed": self.settings.seed,
            "batch_size": self.settings.batch_size,
            "source": self.source.state(snapshot, refs),
        }

    def close(self) -> None:
        self._stop.set()
        try:
            while True:
                self._queue.get_nowait()
        except queue.Empty:
            pass
        self._thread.join(timeout=5)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.source.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _check_resumable(state: dict[str, Any], role: str, seed: int) -> None:
    for key, ours in (("role", role), ("seed", seed)):
        if key in state and state[key] != ours:
            raise OxeError(f"stream state is of {key} {state[key]!r}, this stream's is {ours!r}")


def open_stream(manifest_path: str, **kwargs) -> Stream:
    """A Stream from a manifest file (checked against the data's fingerprints)."""
    return Stream(load_manifest(manifest_path), **kwargs)
