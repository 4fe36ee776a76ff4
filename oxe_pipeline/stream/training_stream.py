"""The training stream: trajectories -> frames -> weighted interleave -> shuffle -> decode -> batch.

Composed in one place (``Stream``, with its cheap half in ``plan.BatchPlan``), in Octo's order:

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

import concurrent.futures
import queue
import threading
from typing import Any

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import octo_layout
from oxe_pipeline.stream.batches import allocate_batch, materialize
from oxe_pipeline.stream.manifest import load_manifest, settings_of
from oxe_pipeline.stream.plan import BatchPlan

LAYOUTS = ("stream", "octo")  # flat keys (allocate_batch), or the nested batch Octo's loader yields


class Stream:
    """An endless iterator of numpy batches in Octo's layout (see ``batches.allocate_batch``).

    role: "train" or "val"; resume: a ``state()`` to continue from (one with only "samples"
    is replayed); start_sample: replay that many samples; rows: (start, stop) to decode only
    those rows of every batch (a process's part of a multi-process run: every process runs the
    same cheap stages, so the global batches are the same whatever the process count, and each
    decodes only its own rows); layout: "stream" (flat keys) or "octo" (exactly the nested
    batch of Octo's ``make_interleaved_dataset``, ``octo_layout.py``); settings overrides the
    manifest's stream settings (e.g. batch_size, the global batch). ``replayed`` counts the
    samples replayed at start-up."""

    def __init__(
        self,
        manifest: dict[str, Any],
        *,
        role: str = "train",
        start_sample: int = 0,
        resume: dict[str, Any] | None = None,
        rows: tuple[int, int] | None = None,
        layout: str = "stream",
        **overrides,
    ):
        self.manifest = manifest
        self.settings = settings_of(manifest, **overrides)
        self.role = role
        self.layout = check_layout(layout, self.settings)
        keep = octo_layout.row_info if layout == "octo" else None
        self.plan = BatchPlan(
            manifest,
            self.settings,
            role,
            start_sample=start_sample,
            resume=resume,
            rows=rows,
            keep=keep,
        )
        self.rows, self.source, self.names = self.plan.rows, self.plan.source, self.plan.names
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max(1, self.settings.workers), thread_name_prefix="oxe-decode"
        )
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, self.settings.prefetch))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, daemon=True, name="oxe-stream")
        self._thread.start()

    @property
    def samples(self) -> int:
        """Samples of the batches consumed so far (with those resumed from)."""
        return self.plan.samples

    @property
    def replayed(self) -> int:
        """Samples replayed at start-up (0 when restored from a state)."""
        return self.plan.replayed

    @property
    def _inflight(self):
        return self.plan.inflight  # the marks of batches made, not consumed

    def _produce(self) -> None:
        s = self.settings
        start, stop = self.rows
        dims = (self.manifest["action_dim"], self.manifest["proprio_dim"])
        try:
            while not self._stop.is_set():
                out = allocate_batch(s, stop - start, *dims, s.action_horizon)
                futures = [
                    self._pool.submit(materialize, frame, seed, b, out, s, self.names)
                    for b, (frame, seed) in enumerate(self.plan.draw())
                ]
                while not self._stop.is_set():
                    try:
                        self._queue.put((out, futures), timeout=0.2)
                        break
                    except queue.Full:
                        continue
        except BaseException as exc:  # hand the error to the consumer
            self._queue.put((exc, None))

    def __iter__(self):
        return self

    def __next__(self) -> dict[str, Any]:
        out, futures = self._queue.get()
        if futures is None:
            raise out
        for f in futures:
            f.result()
        kept = self.plan.consumed()
        if self.layout == "octo":
            return octo_layout.to_octo(out, kept, self.settings)
        return out

    def state(self) -> dict[str, Any]:
        """What a checkpoint needs to resume this stream exactly after the batches consumed so
        far (JSON; ``source``: the cheap stages' state, see ``stream_state.py``)."""
        return self.plan.state()

    def close(self) -> None:
        self._stop.set()
        try:
            while True:
                self._queue.get_nowait()
        except queue.Empty:
            pass
        self._thread.join(timeout=5)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.plan.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def check_layout(layout: str, settings) -> str:
    """``layout`` checked against the stream settings: one of ``LAYOUTS``; "octo" takes uint8
    images (as Octo's loader yields them)."""
    if layout not in LAYOUTS:
        raise OxeError(f"stream layout {layout!r}: use one of {', '.join(LAYOUTS)}")
    if layout == "octo" and settings.image_format != "uint8":
        raise OxeError(
            f"stream layout 'octo' yields uint8 images, as Octo's loader does; this stream's "
            f'image_format is {settings.image_format!r} (set image_format = "uint8")'
        )
    return layout


def open_stream(manifest_path: str, **kwargs) -> Stream:
    """A Stream from a manifest file (checked against the data's fingerprints)."""
    return Stream(load_manifest(manifest_path), **kwargs)
