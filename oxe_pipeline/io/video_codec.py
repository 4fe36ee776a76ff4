"""Video files of uint8 RGB frames through PyAV (FFmpeg), the way LeRobot stores cameras.

``encode`` writes frames [H, W, 3] as one MP4 stream at ``fps`` frames per second, frame ``i``
at presentation time ``i / fps``; ``decode`` reads every frame of a file back in order. The
encoder settings are LeRobot's defaults (huggingface/lerobot, src/lerobot/configs/video.py at
v0.6.1, commit 7e241bd630a3719a56157a497ce5d08f244784f1): AV1 through ``libsvtav1`` with
``g=2`` (a keyframe every 2 frames, so a reader seeks cheaply), ``crf=30``, ``preset=12``,
pixel format ``yuv420p``; H.264 through ``libx264`` with the same GOP and CRF. Both encoders
ship inside PyAV's wheels. H.264 may also keep full colour resolution (``yuv444p``, the High
4:4:4 profile): small frames with sharp colour edges lose several dB to 4:2:0's halved chroma
(docs/lerobot.md has the figures); SVT-AV1 encodes 4:2:0 only.

PyAV is an optional dependency (``pip install oxe-pipeline[lerobot]``): it is imported on first
use, and its absence is an error saying how to install it.
"""

from __future__ import annotations

import dataclasses
import fractions
import os
from collections.abc import Iterable, Iterator
from typing import IO

import numpy as np

from oxe_pipeline.core.errors import OxeError


@dataclasses.dataclass(frozen=True)
class VideoSettings:
    """How frames are encoded: codec ("av1" or "h264"), CRF (lower: better, larger), GOP size,
    encoder preset and pixel format. ``codec_name`` is what LeRobot records as video.codec."""

    codec: str = "av1"
    crf: int = 30
    gop: int = 2
    preset: int | str | None = None
    pix_fmt: str = "yuv420p"

    def __post_init__(self):
        if self.codec not in ENCODERS:
            raise OxeError(f"unknown video codec {self.codec!r}; known: {', '.join(ENCODERS)}")
        if self.pix_fmt not in PIXEL_FORMATS[self.codec]:
            raise OxeError(
                f"{self.codec} video takes pixel format {' or '.join(PIXEL_FORMATS[self.codec])}, "
                f"not {self.pix_fmt!r}"
            )

    @property
    def encoder(self) -> str:
        """The FFmpeg encoder: libsvtav1 for av1, libx264 for h264."""
        return ENCODERS[self.codec]

    def options(self) -> dict[str, str]:
        """The encoder's options as FFmpeg takes them (LeRobot's get_codec_options)."""
        preset = self.preset if self.preset is not None else DEFAULT_PRESETS[self.codec]
        return {"g": str(self.gop), "crf": str(self.crf), "preset": str(preset)}


ENCODERS = {"av1": "libsvtav1", "h264": "libx264"}
DEFAULT_PRESETS: dict[str, int | str] = {"av1": 12, "h264": "medium"}
PIXEL_FORMATS = {"av1": ("yuv420p",), "h264": ("yuv420p", "yuv444p")}


def _av():
    """PyAV, imported on first use; OxeError naming the extra to install when it is missing."""
    try:
        import av
    except ImportError:
        raise OxeError(
            "video needs PyAV: pip install 'oxe-pipeline[lerobot]' (or pip install av)"
        ) from None
    return av


class VideoWriter:
    """Frames pushed one at a time into an MP4 file object (seekable): ``add(frame)`` with
    uint8 [H, W, 3] RGB frames of one size, frame i at timestamp i / fps; ``close()`` flushes
    the encoder. Use as a context manager; ``frames`` counts what was added."""

    def __init__(self, out: IO[bytes], fps: float, settings: VideoSettings):
        self._av = _av()
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner per file otherwise
        self._container = self._av.open(out, "w", format="mp4")
        self._rate = fractions.Fraction(fps).limit_denominator(1000)
        self._settings = settings
        self._stream = None
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        """Encode one more frame."""
        if self._stream is None:
            s = self._settings
            stream = self._container.add_stream(s.encoder, self._rate, options=s.options())
            stream.pix_fmt = s.pix_fmt
            stream.height, stream.width = int(frame.shape[0]), int(frame.shape[1])
            stream.time_base = 1 / self._rate
            self._stream = stream
        picture = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
        picture.pts = self.frames
        for packet in self._stream.encode(picture):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and finish the file."""
        if self._stream is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
        self._container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def encode(
    out: IO[bytes], frames: Iterable[np.ndarray], fps: float, settings: VideoSettings
) -> int:
    """Encode ``frames`` (uint8 [H, W, 3] RGB, all one size) into the MP4 file object ``out``;
    frame i gets timestamp i / fps. Out: the number of frames written."""
    with VideoWriter(out, fps, settings) as writer:
        for frame in frames:
            writer.add(frame)
    return writer.frames


def decode(path_or_file) -> Iterator[tuple[float, np.ndarray]]:
    """(timestamp in seconds, uint8 [H, W, 3] RGB frame) of every frame of a video file, in
    presentation order."""
    av = _av()
    with av.open(path_or_file) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            if frame.pts is None:
                continue
            yield float(frame.pts * stream.time_base), frame.to_ndarray(format="rgb24")
