"""io.video_codec through PyAV: frames come back in order at their timestamps, the pixel format
asked for is the one in the file, full colour (yuv444p) keeps sharp colour edges that 4:2:0
loses, and a codec / pixel format pair the encoder cannot write is refused up front."""

from __future__ import annotations

import io

import numpy as np
import pytest

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import video_codec

av = pytest.importorskip("av", reason="PyAV is the [lerobot] extra; make setup installs it")


def checkerboard_frames(n: int, size: int = 32) -> list[np.ndarray]:
    """Red/blue 4-pixel checks (chroma detail 4:2:0 halves), shifted one pixel per frame."""
    y, x = np.mgrid[:size, :size]
    frames = []
    for i in range(n):
        check = (((x + i) // 4 + y // 4) % 2).astype(bool)
        frame = np.zeros((size, size, 3), np.uint8)
        frame[check] = (220, 30, 30)
        frame[~check] = (30, 30, 220)
        frames.append(frame)
    return frames


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def round_trip(frames, settings, fps=10):
    buf = io.BytesIO()
    assert video_codec.encode(buf, frames, fps, settings) == len(frames)
    buf.seek(0)
    with av.open(buf) as container:
        pix_fmt = container.streams.video[0].codec_context.pix_fmt
    buf.seek(0)
    return pix_fmt, list(video_codec.decode(buf))


@pytest.mark.parametrize("codec", ["av1", "h264"])
def test_frames_come_back_in_order_at_their_times(codec):
    frames = checkerboard_frames(6)
    pix_fmt, got = round_trip(frames, video_codec.VideoSettings(codec=codec), fps=5)
    assert pix_fmt == "yuv420p"
    assert [t for t, _ in got] == pytest.approx([i / 5 for i in range(6)])
    assert all(f.shape == (32, 32, 3) and f.dtype == np.uint8 for _, f in got)


def test_full_colour_keeps_sharp_colour_edges():
    frames = checkerboard_frames(4)
    fmt420, got420 = round_trip(frames, video_codec.VideoSettings(codec="h264", crf=14))
    fmt444, got444 = round_trip(
        frames, video_codec.VideoSettings(codec="h264", crf=14, pix_fmt="yuv444p")
    )
    assert (fmt420, fmt444) == ("yuv420p", "yuv444p")
    worst420 = min(psnr(f, w) for (_, f), w in zip(got420, frames, strict=True))
    worst444 = min(psnr(f, w) for (_, f), w in zip(got444, frames, strict=True))
    assert worst444 >= 35.0 and worst444 > worst420 + 5.0, (worst420, worst444)


@pytest.mark.parametrize(
    ("codec", "pix_fmt", "message"),
    [
        ("av1", "yuv444p", "av1 video takes pixel format yuv420p, not 'yuv444p'"),
        ("h264", "rgb24", "h264 video takes pixel format yuv420p or yuv444p"),
        ("vp9", "yuv420p", "unknown video codec 'vp9'"),
    ],
)
def test_unwritable_settings_are_refused(codec, pix_fmt, message):
    with pytest.raises(OxeError, match=message):
        video_codec.VideoSettings(codec=codec, pix_fmt=pix_fmt)
