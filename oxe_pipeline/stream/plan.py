"""The cheap half of a stream, batch by batch: every row of each global batch drawn from the
``SampleSource`` (images still encoded), the rows one consumer decodes kept, and a mark per batch
so the state is exact as of the last batch consumed.

``Stream`` decodes a plan's rows in threads; the PyTorch loader (``torch_dataset``) sends them to
DataLoader worker processes. Either way the plan lives in the training process, once: the
shuffle buffer is held once and the interleave runs once, whatever the number of decoders.

Resuming: ``BatchPlan(..., resume=state)`` restores the source from a ``state()`` (at about the
cost of a fresh start, ``interleave.SampleSource.restore``); a state holding only ``samples``, or
``start_sample=n``, replays the cheap stages for n samples without decoding a pixel.
"""

from __future__ import annotations

import collections
import threading
from typing import Any

import numpy as np

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import stream_state
from oxe_pipeline.stream.interleave import SampleSource
from oxe_pipeline.stream.manifest import StreamSettings

Row = tuple[dict[str, Any], np.ndarray]  # (frame, the uniforms that fix its augmentation)


def check_rows(rows: tuple[int, int] | None, batch_size: int) -> tuple[int, int]:
    """(start, stop) of the rows a consumer decodes, checked to lie in a batch of
    ``batch_size``; None -> the whole batch."""
    out = (0, batch_size) if rows is None else (int(rows[0]), int(rows[1]))
    if not 0 <= out[0] < out[1] <= batch_size:
        raise OxeError(f"stream rows {out} do not lie in a batch of {batch_size}")
    return out


class BatchPlan:
    """The cheap stages of a stream: ``draw()`` -> this consumer's rows of the next global batch;
    ``consumed()`` once that batch is handed to the trainer; ``state()`` as of the last one.

    keep: a function of the drawn rows kept with the batch's mark and returned by ``consumed()``
    (what a layout needs of the frames after they are decoded, e.g. ``octo_layout.row_info``)."""

    def __init__(
        self,
        manifest: dict[str, Any],
        settings: StreamSettings,
        role: str,
        *,
        start_sample: int = 0,
        resume: dict[str, Any] | None = None,
        rows: tuple[int, int] | None = None,
        keep=None,
    ):
        self.settings = settings
        self.role = role
        self.rows = check_rows(rows, settings.batch_size)
        self.keep = keep
        seed = settings.seed + (0 if role == "train" else 1_000_003)
        self.source = SampleSource(manifest, settings, role, seed)
        self.names = [d["name"] for d in manifest["datasets"]]
        try:
            self.samples = self._resume(resume, start_sample)
        except BaseException:
            self.source.close()
            raise
        self.lock = threading.Lock()  # held while a batch is drawn
        self._marks_lock = threading.Lock()
        self._consumed, _ = self.source.mark()
        self.inflight: collections.deque = collections.deque()  # (mark, kept) per batch drawn

    def _resume(self, resume: dict[str, Any] | None, start_sample: int) -> int:
        """Restore the source from ``resume`` or replay it for ``start_sample`` samples (or the
        ``samples`` of a state without a saved source) -> the samples it has emitted."""
        self.replayed = 0  # samples replayed at start-up (0 when restored from a state)
        if resume is not None:
            _check_resumable(resume, self.role, self.settings)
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

    def draw(self) -> list[Row]:
        """The next global batch: every row drawn (so every consumer stays on the same
        sequence), this consumer's rows returned in order."""
        start, stop = self.rows
        with self.lock:
            drawn = [self.source.next() for _ in range(self.settings.batch_size)]
            ours = drawn[start:stop]
            kept = self.keep(ours) if self.keep is not None else None
            mark = self.source.mark()
            with self._marks_lock:
                self.inflight.append((mark, kept))
        return ours

    def consumed(self) -> Any:
        """The oldest drawn batch has reached the trainer -> what ``keep`` kept of it."""
        with self._marks_lock:
            (snapshot, _), kept = self.inflight.popleft()
            self._consumed = snapshot
        self.samples += self.settings.batch_size
        return kept

    def state(self) -> dict[str, Any]:
        """What a checkpoint needs to resume exactly after the batches consumed so far (JSON;
        ``source``: the cheap stages' state, see ``stream_state.py``)."""
        with self.lock, self._marks_lock:
            refs = self.source.buffer_refs()
            journals = [journal for (_, journal), _ in self.inflight]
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
        self.source.close()


def _check_resumable(state: dict[str, Any], role: str, settings: StreamSettings) -> None:
    for key, ours in (("role", role), ("seed", settings.seed)):
        if key in state and state[key] != ours:
            raise OxeError(f"stream state is of {key} {state[key]!r}, this stream's is {ours!r}")
