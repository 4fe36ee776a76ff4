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
compute. So a seed gives the same batches every run, whatever the thread timing. Resuming:
``Stream(..., start_sample=n)`` replays the cheap stages for n samples without decoding a pixel
and continues exactly where a run that emitted n samples stopped.

Memory: the shuffle buffer holds frames whose images are references to the encoded bytes of
their episode (no copies, no decoded pixels); decoded images exist only for the batches in
flight. No TensorFlow in the process (its import alone is ~700 MB of RSS).
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
from typing import Any

import numpy as np

from oxe_pipeline.stream.batches import allocate_batch, materialize
from oxe_pipeline.stream.interleave import SampleSource
from oxe_pipeline.stream.manifest import load_manifest, settings_of


class Stream:
    """An endless iterator of numpy batches in Octo's layout (see ``batches.allocate_batch``).

    role: "train" or "val"; start_sample: resume after that many samples; settings overrides
    the manifest's stream settings (e.g. batch_size)."""

    def __init__(
        self, manifest: dict[str, Any], *, role: str = "train", start_sample: int = 0, **overrides
    ):
        self.manifest = manifest
        self.settings = settings_of(manifest, **overrides)
        self.role = role
        seed = self.settings.seed + (0 if role == "train" else 1_000_003)
        self.source = SampleSource(manifest, self.settings, role, seed)
        self.names = [d["name"] for d in manifest["datasets"]]
        for _ in range(start_sample):  # replay the cheap stages: no image is decoded
            self.source.next()
        self.samples = start_sample
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max(1, self.settings.workers), thread_name_prefix="oxe-decode"
        )
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, self.settings.prefetch))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, daemon=True, name="oxe-stream")
        self._thread.start()

    def _produce(self) -> None:
        s = self.settings
        try:
            while not self._stop.is_set():
                out = allocate_batch(
                    s,
                    s.batch_size,
                    self.manifest["action_dim"],
                    self.manifest["proprio_dim"],
                    s.action_horizon,
                )
                futures = []
                for b in range(s.batch_size):
                    frame, seed = self.source.next()
                    futures.append(
                        self._pool.submit(materialize, frame, seed, b, out, s, self.names)
                    )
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

    def __next__(self) -> dict[str, np.ndarray]:
        out, futures = self._queue.get()
        if futures is None:
            raise out
        for f in futures:
            f.result()
        self.samples += len(futures)
        return out

    def state(self) -> dict[str, Any]:
        """What a checkpoint needs to resume this stream exactly."""
        return {
            "role": self.role,
            "samples": self.samples,
            "seed": self.settings.seed,
            "batch_size": self.settings.batch_size,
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


def open_stream(manifest_path: str, **kwargs) -> Stream:
    """A Stream from a manifest file (checked against the data's fingerprints)."""
    return Stream(load_manifest(manifest_path), **kwargs)
