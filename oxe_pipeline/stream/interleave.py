"""Across datasets, still cheap: the weighted interleave of the datasets' frames and the shuffle
buffer of encoded frames, entirely deterministic by seed, with a saved state that resumes them.

The state (``SampleSource.state``, JSON; format in ``stream_state.py``) is every generator's
state, each dataset's position (``DatasetFrames.snapshot``), the interleave's pending choices
(the state their block was drawn from and how many are used) and the shuffle buffer as frame
references, never image bytes. ``SampleSource.restore`` puts it back: the buffer holds the
references, and the first time one is emitted its episode is read once and every frame of that
episode the buffer references is rebuilt in place, so a restore reads no more than a handful of
episodes before its first batch and holds no more memory than an uninterrupted stream.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import frames, reads, stream_state
from oxe_pipeline.stream.episodes import OPEN_FILES, DatasetFrames, EpisodeIndex, OpenFiles
from oxe_pipeline.stream.manifest import StreamSettings

# uniforms one sample's augmentation consumes: (obs, goal) x cameras
SAMPLE_DRAWS = 2 * len(schema.STREAMED_CAMERA_ROLES) * frames.AUGMENT_DRAWS
CHOICE_BLOCK = 4096  # interleave choices drawn at a time


def ref_of(item) -> tuple:
    """The reference of a buffered item: a frame's ``ref``, or the reference itself."""
    return item["ref"] if isinstance(item, dict) else item


class ShuffleBuffer:
    """A buffer of ``size`` frames (images still encoded): fill, then for each new frame emit a
    random held one and keep the new one in its place.

    journal: None, or a list that records every change as (slot, reference of the item it
    replaced, None for an append), so a state can be taken back to an earlier position."""

    def __init__(self, size: int, rng: np.random.Generator):
        self.size = max(int(size), 1)
        self.rng = rng
        self.items: list = []
        self.journal: list | None = None

    def push_pop(self, item):
        """Add ``item``; once full, return a uniformly chosen held frame (else None)."""
        if len(self.items) < self.size:
            if self.journal is not None:
                self.journal.append((len(self.items), None))
            self.items.append(item)
            return None
        i = int(self.rng.integers(self.size))
        out, self.items[i] = self.items[i], item
        if self.journal is not None:
            self.journal.append((i, ref_of(out)))
        return out


class SampleSource:
    """Stages before decoding: weighted interleave of the datasets' frames, then the shuffle
    buffer. ``next()`` returns (frame, the uniforms that fix its augmentation); entirely
    deterministic by seed. All its datasets read through one LRU of ``open_files`` shards."""

    def __init__(
        self,
        manifest: dict[str, Any],
        settings: StreamSettings,
        role: str,
        seed: int,
        open_files: int = OPEN_FILES,
    ):
        self.settings = settings
        self.datasets = manifest["datasets"]
        weights = np.array([d["weight"] for d in self.datasets], np.float64)
        self.weights = weights / weights.sum()
        self.files = OpenFiles(open_files)
        self.indexes = [
            EpisodeIndex(d["path"], role, settings, self.files, d.get("qa")) for d in self.datasets
        ]
        self.io = reads.io_pool(len(self.datasets), settings.reads_in_flight)
        self.reads = [
            reads.EpisodeReads(
                ix.read,
                ix.record_bytes,
                ix.remote,
                self.io,
                settings.reads_in_flight,
                settings.read_ahead_mb,
            )
            for ix in self.indexes
        ]
        dims = (manifest["action_dim"], manifest["proprio_dim"])
        self.sources = [
            DatasetFrames(ix, d, i, settings, *dims, seed, reads=r)
            for i, (ix, d, r) in enumerate(
                zip(self.indexes, self.datasets, self.reads, strict=True)
            )
        ]
        self.rng = np.random.default_rng([seed, 1])
        self.buffer = ShuffleBuffer(settings.shuffle_buffer, np.random.default_rng([seed, 2]))
        self.aug_rng = np.random.default_rng([seed, 3])
        self._block: np.ndarray | None = None  # the interleave's current block of choices
        self._block_state: dict | None = None  # the generator's state it was drawn from
        self._block_used = 0
        self._unresolved: dict[tuple[int, int], list[int]] = {}  # restored refs: episode -> slots
        self.emitted = 0
        self.episodes_rebuilt = 0  # episodes read to rebuild restored frames
        self.rebuilt_at_restore = 0  # of those, read by restore() itself

    def _pick(self) -> int:
        if self._block is None or self._block_used == len(self._block):
            self._block_state = self.rng.bit_generator.state
            self._block = self.rng.choice(len(self.sources), size=CHOICE_BLOCK, p=self.weights)
            self._block_used = 0
        self._block_used += 1
        return int(self._block[self._block_used - 1])

    def next(self) -> tuple[dict[str, Any], np.ndarray]:
        while True:
            out = self.buffer.push_pop(self.sources[self._pick()].next())
            if out is not None:
                if not isinstance(out, dict):
                    out = self._resolve(out)
                self.emitted += 1
                return out, self.aug_rng.random(SAMPLE_DRAWS)

    def _resolve(self, ref: tuple) -> dict[str, Any]:
        """A restored reference leaving the buffer -> its frame; every other frame of its
        episode the buffer references is rebuilt too, from the same single read."""
        d, episode = ref[0], ref[1]
        items = self.buffer.items
        slots = [i for i in self._unresolved.pop((d, episode)) if not isinstance(items[i], dict)]
        rebuilt = self.sources[d].rebuild(episode, [ref[2:]] + [items[i][2:] for i in slots])
        self.episodes_rebuilt += 1
        for i, frame in zip(slots, rebuilt[1:], strict=True):
            items[i] = frame
        return rebuilt[0]

    # ------------------------------------------------------------------------------ state

    def mark(self) -> tuple[tuple, list]:
        """(this position's snapshot, the buffer changes since the last mark); cheap: the
        stream's producer takes one per batch."""
        journal, self.buffer.journal = self.buffer.journal, []
        return self._snapshot(), journal or []

    def _snapshot(self) -> tuple:
        return (
            self.emitted,
            self.rng.bit_generator.state,
            self._block_state,
            self._block_used,
            self.buffer.rng.bit_generator.state,
            self.aug_rng.bit_generator.state,
            [s.snapshot() for s in self.sources],
        )

    def buffer_refs(self) -> list[tuple]:
        return [ref_of(x) for x in self.buffer.items]

    def state(self, snapshot: tuple | None = None, refs: list[tuple] | None = None) -> dict:
        """The JSON state of this source: now, or at ``snapshot`` with the buffer ``refs``."""
        if snapshot is None:
            snapshot, refs = self._snapshot(), self.buffer_refs()
        return stream_state.encode(
            snapshot,
            refs,
            [d["name"] for d in self.datasets],
            [len(ix) for ix in self.indexes],
            self.buffer.size,
        )

    def restore(self, state: dict[str, Any]) -> None:
        """Continue exactly where ``state`` (from ``state()``) was taken."""
        st = stream_state.decode(state)
        names = [d["name"] for d in self.datasets]
        if st["datasets"] != names or st["episodes"] != [len(ix) for ix in self.indexes]:
            raise OxeError(
                "the saved stream state is of another mixture or data "
                f"({st['datasets']} with {st['episodes']} episodes, not {names} with "
                f"{[len(ix) for ix in self.indexes]}); resume with the run's own manifest"
            )
        if st["shuffle_buffer"] != self.buffer.size:
            raise OxeError(
                f"the saved stream state has a shuffle buffer of {st['shuffle_buffer']} frames, "
                f"this stream {self.buffer.size}"
            )
        self.emitted = st["emitted"]
        self._block_state, self._block_used = st["block_rng"], st["block_used"]
        if self._block_state is not None:
            self.rng.bit_generator.state = self._block_state
            self._block = self.rng.choice(len(self.sources), size=CHOICE_BLOCK, p=self.weights)
        self.rng.bit_generator.state = st["rng"]
        self.buffer.rng.bit_generator.state = st["shuffle_rng"]
        self.aug_rng.bit_generator.state = st["augment_rng"]
        self.buffer.items = list(st["buffer"])
        self._unresolved = {}
        for i, ref in enumerate(self.buffer.items):
            self._unresolved.setdefault(ref[:2], []).append(i)
        for src, ds in zip(self.sources, st["per_dataset"], strict=True):
            src.restore(**ds)
            if ds["episode"] is not None and ds["pending"]:
                self._rebuild_pending(src, ds["episode"], ds["pending"])
        self.rebuilt_at_restore = self.episodes_rebuilt  # before any batch is drawn

    def _rebuild_pending(self, src: DatasetFrames, episode: int, pending: list) -> None:
        """The pending frames of a dataset's current episode, with the buffer's frames of the
        same episode, from one read."""
        slots = self._unresolved.pop((src.id, episode), [])
        items = self.buffer.items
        refs = [tuple(r) for r in pending] + [items[i][2:] for i in slots]
        rebuilt = src.rebuild(episode, refs)
        self.episodes_rebuilt += 1
        src.set_pending_frames(rebuilt[: len(pending)])
        for i, frame in zip(slots, rebuilt[len(pending) :], strict=True):
            items[i] = frame

    def read_stats(self) -> dict[str, dict[str, Any]]:
        """Per dataset name: its reads so far (``reads.ReadStats.as_dict``)."""
        return {
            d["name"]: r.stats.as_dict() for d, r in zip(self.datasets, self.reads, strict=True)
        }

    def close(self) -> None:
        for r in self.reads:
            r.drop()
        self.io.shutdown(wait=True, cancel_futures=True)
        self.files.close()
