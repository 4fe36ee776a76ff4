"""`oxe qa`'s camera checks, pure functions of an episode's encoded frames: which frames are
decoded (``sampled_steps``), thumbnails and their blankness, the duplicate hash of a frame, runs
of byte-identical frames while the robot moves (frozen), and one camera's findings
(``camera_findings``). Their thresholds live with the others in ``qa_checks``."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from oxe_pipeline.io import image_codec
from oxe_pipeline.stats.qa_checks import (
    BLANK_STD,
    FRAME_STRIDE,
    FROZEN_MIN_FRAMES,
    HASH_LEVELS,
    HASH_SIZE,
    NEAR_THUMB,
    THUMB_SIZE,
    runs,
    stalled_runs,
)


def sampled_steps(num_steps: int) -> list[int]:
    """The steps whose frames are decoded: every FRAME_STRIDE-th from 0, and the last."""
    if num_steps <= 0:
        return []
    return sorted({*range(0, num_steps, FRAME_STRIDE), num_steps - 1})


def thumbnail(frame: Any) -> np.ndarray:
    """An encoded frame (JPEG/PNG bytes) or a decoded uint8 [H, W, 3] -> float32 [h, w]
    grayscale at THUMB_SIZE (area average). Raises image_codec.ImageDecodeError when it does
    not decode. A JPEG is decoded at a reduced DCT scale (``image_codec.decode_small``)."""
    img = image_codec.decode_small(frame, THUMB_SIZE)
    return image_codec.resize(img, THUMB_SIZE).astype(np.float32).mean(axis=-1)


def is_blank(thumb: np.ndarray) -> bool:
    """A near-constant frame: the std of its thumbnail [h, w] is below BLANK_STD levels."""
    return float(np.std(np.asarray(thumb, np.float64))) < BLANK_STD


def frame_signature(frame: Any) -> bytes:
    """An encoded frame or a decoded uint8 [H, W, 3] -> bytes of HASH_SIZE x 3 values, the frame
    downscaled and quantized to HASH_LEVELS levels: equal for the same picture re-encoded."""
    img = image_codec.resize(image_codec.decode(frame), HASH_SIZE)
    return (img.astype(np.uint16) * HASH_LEVELS // 256).astype(np.uint8).tobytes()


def repeated_frames(frames: Sequence[bytes]) -> np.ndarray:
    """In: an episode's encoded frames [T]. Out: bool [T], True at t >= 1 where frame t has
    the same bytes as frame t-1 (the project's codec is deterministic, so the same pixels
    give the same bytes); no frame is decoded."""
    out = np.zeros(len(frames), bool)
    for t in range(1, len(frames)):
        out[t] = bytes(frames[t]) == bytes(frames[t - 1])
    return out


def frozen_runs(
    repeated: np.ndarray, idle: np.ndarray, min_frames: int = FROZEN_MIN_FRAMES
) -> list[tuple[int, int]]:
    """Runs of frames that stay the same while the robot moves (the primary camera's rule).

    In: ``repeated_frames`` bool [T] and ``idle_mask`` bool [T]. Frame t repeating frame t-1
    is suspicious only when step t-1 was not idle (an idle robot in a still scene gives the
    same picture). Out: the frame ranges [start, end) of at least ``min_frames`` frames
    linked by suspicious repeats that lie inside the episode (a changing frame before and
    after) or cover all of it. A run touching only the first or the last frame is left out:
    without sensor noise (a renderer, a simulator) it is what a robot that has not yet entered
    the camera's view looks like (3% of generated episodes start so); a camera that starts
    late is missed for it."""
    n = len(repeated)
    found = stalled_runs(repeated, idle, min_frames)
    return [(s, e) for s, e in found if (s > 0 and e < n) or (s, e) == (0, n)]


def frozen_throughout(repeated: np.ndarray, idle: np.ndarray) -> list[tuple[int, int]]:
    """The wrist camera's frozen rule. In: ``repeated_frames`` and ``idle_mask``, bool [T].
    Out: [(0, T)] when all T >= FROZEN_MIN_FRAMES frames are the same and the robot moved at
    some step, else []. A wrist camera that carries a held object over an unchanging
    background legitimately repeats its picture for a while (the generated scene's wrist view
    does so all through the lift), so only a picture stuck for the whole episode counts."""
    rep, still = np.asarray(repeated, bool), np.asarray(idle, bool)
    n = len(rep)
    if n >= FROZEN_MIN_FRAMES and rep[1:].all() and not still[:-1].all():
        return [(0, n)]
    return []


@dataclasses.dataclass(frozen=True)
class CameraFindings:
    """What ``camera_findings`` saw in one camera of one episode: the number of blank frames,
    of frozen frames (not counting blank ones), the frozen frame ranges [start, end), the
    blank frame ranges, the signature of the sampled frames (for the duplicate hash) and their
    grayscale thumbnails uint8 [n, *NEAR_THUMB] (``sampled_steps`` order, for the near-duplicate
    signature)."""

    blank_frames: int
    frozen_frames: int
    frozen_ranges: list[tuple[int, int]]
    signature: bytes
    blank_ranges: list[tuple[int, int]] = dataclasses.field(default_factory=list)
    thumbs: np.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros((0, *NEAR_THUMB), np.uint8)
    )


def small_thumb(thumb: np.ndarray) -> np.ndarray:
    """A ``thumbnail`` float [THUMB_SIZE] -> uint8 [NEAR_THUMB] by block averages."""
    (h, w), (sh, sw) = NEAR_THUMB, thumb.shape
    blocks = np.asarray(thumb, np.float64).reshape(h, sh // h, w, sw // w).mean(axis=(1, 3))
    return np.clip(np.rint(blocks), 0, 255).astype(np.uint8)


def camera_findings(frames: Sequence[bytes], idle: np.ndarray, wrist: bool) -> CameraFindings:
    """Blank and frozen frames of one present camera.

    In: the episode's encoded frames [T] and ``idle_mask`` bool [T]; ``wrist`` picks the wrist
    rule (``frozen_throughout``) over ``frozen_runs``. Decoded: the ``sampled_steps`` frames
    and the first frame of every run of byte-identical frames no sampled frame covers, so a
    blank run shorter than FRAME_STRIDE is still seen when its frames are identical. A frame's
    blankness holds for its whole identical run; frozen runs of blank frames count as blank.
    Raises image_codec.ImageDecodeError for a frame that does not decode."""
    n = len(frames)
    repeated = repeated_frames(frames)
    group = np.cumsum(~repeated) - 1  # frames of one identical run share a group number
    sizes = np.bincount(group, minlength=int(group[-1]) + 1 if n else 0)
    blank_group: dict[int, bool] = {}
    signature, thumbs = [], []
    for t in sampled_steps(n):
        img = image_codec.decode_small(frames[t], THUMB_SIZE)  # thumbnails are all it feeds
        thumb = thumbnail(img)
        blank_group[int(group[t])] = is_blank(thumb)
        signature.append(frame_signature(img))
        thumbs.append(small_thumb(thumb))
    for g in np.flatnonzero(sizes >= 2):
        if int(g) not in blank_group:
            first = int(np.flatnonzero(group == g)[0])
            blank_group[int(g)] = is_blank(thumbnail(frames[first]))
    blank = np.array([blank_group.get(int(g), False) for g in group], bool)
    ranges = (frozen_throughout if wrist else frozen_runs)(repeated, idle)
    frozen = [(s, e) for s, e in ranges if not blank[s:e].all()]
    return CameraFindings(
        blank_frames=int(blank.sum()),
        frozen_frames=sum(e - s for s, e in frozen),
        frozen_ranges=frozen,
        signature=b"".join(signature),
        blank_ranges=runs(blank),
        thumbs=np.stack(thumbs) if thumbs else np.zeros((0, *NEAR_THUMB), np.uint8),
    )
