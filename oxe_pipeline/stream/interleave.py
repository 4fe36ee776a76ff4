"""Across datasets, still cheap: the weighted interleave of the datasets' frames and the shuffle
buffer of encoded frames, entirely deterministic by seed."""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import schema
from oxe_pipeline.stream import frames
from oxe_pipeline.stream.episodes import DatasetFrames, EpisodeIndex
from oxe_pipeline.stream.manifest import StreamSettings

# uniforms one sample's augmentation consumes: (obs, goal) x cameras
SAMPLE_DRAWS = 2 * len(schema.STREAMED_CAMERA_ROLES) * frames.AUGMENT_DRAWS


class ShuffleBuffer:
    """A buffer of ``size`` frames (images still encoded): fill, then for each new frame emit a
    random held one and keep the new one in its place."""

    def __init__(self, size: int, rng: np.random.Generator):
        self.size = max(int(size), 1)
        self.rng = rng
        self.items: list[dict] = []

    def push_pop(self, item: dict) -> dict | None:
        """Add ``item``; once full, return a uniformly chosen held frame (else None)."""
        if len(self.items) < self.size:
            self.items.append(item)
            return None
        i = int(self.rng.integers(self.size))
        out, self.items[i] = self.items[i], item
        return out


class SampleSource:
    """Stages before decoding: weighted interleave of the datasets' frames, then the shuffle
    buffer. ``next()`` returns (frame, the uniforms that fix its augmentation); entirely
    deterministic by seed."""

    def __init__(self, manifest: dict[str, Any], settings: StreamSettings, role: str, seed: int):
        self.settings = settings
        self.datasets = manifest["datasets"]
        weights = np.array([d["weight"] for d in self.datasets], np.float64)
        self.weights = weights / weights.sum()
        self.indexes = [EpisodeIndex(d["path"], role, settings) for d in self.datasets]
        self.sources = [
            DatasetFrames(ix, d, i, settings, manifest["action_dim"], manifest["proprio_dim"], seed)
            for i, (ix, d) in enumerate(zip(self.indexes, self.datasets, strict=True))
        ]
        self.rng = np.random.default_rng([seed, 1])
        self.buffer = ShuffleBuffer(settings.shuffle_buffer, np.random.default_rng([seed, 2]))
        self.aug_rng = np.random.default_rng([seed, 3])
        self._choices: list[int] = []
        self.emitted = 0

    def _pick(self) -> int:
        if not self._choices:
            self._choices = list(
                self.rng.choice(len(self.sources), size=4096, p=self.weights)[::-1]
            )
        return int(self._choices.pop())

    def next(self) -> tuple[dict[str, Any], np.ndarray]:
        while True:
            out = self.buffer.push_pop(self.sources[self._pick()].next())
            if out is not None:
                self.emitted += 1
                return out, self.aug_rng.random(SAMPLE_DRAWS)

    def close(self) -> None:
        for ix in self.indexes:
            ix.close()
