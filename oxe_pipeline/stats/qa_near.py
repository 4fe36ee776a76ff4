"""Near-duplicate episodes for ``oxe qa``: one episode's compact signature, its bucket keys and
the comparison of two signatures.

A near duplicate is the same episode re-encoded (another JPEG quality, a resize) or with its
actions rounded or offset by sensor noise: its exact content key (``EpisodeQA.key``) differs,
its signature does not, by much. The signature (``signature``) holds

- the action trajectory resampled to NEAR_POINTS points, the motion dims divided by the
  episode's own scale (the RMS of its motion dims, so it does not depend on the dataset's
  units), the gripper dims as they are, quantized to 1/32;
- grayscale thumbnails NEAR_THUMB of NEAR_FRAMES of the frames the camera check decodes anyway
  (none are decoded for it), at fixed shares of the episode.

``close(a, b)`` says two signatures are near copies: the same number of steps and action
width, trajectories within NEAR_ACTION_TOL relative RMS, scales within the same share, and
every thumbnail pixel within NEAR_THUMB_TOL gray levels (when both have frames).

``near_keys`` are LSH bucket keys: NEAR_BANDS keys, each the hash of the band number, the step
count and the coarse features (the trajectory averaged over 4 segments; the first and last
thumbnail averaged over a 4x4 grid, less the frame's mean, in 32-level units) on a grid of
NEAR_BIN shifted by a fixed random offset per band and feature. Two near copies differ in each
feature by a small share of a bin, so each band puts them in the same bucket with high
probability and one of the bands almost surely; unrelated episodes differ by whole bins in
some feature of every band (where the block lies, which way the robot goes) and rarely share a
key."""

from __future__ import annotations

import functools
import hashlib
import struct
from collections.abc import Sequence

import numpy as np

from oxe_pipeline.stats import qa_checks as checks

VERSION = 1
_HEADER = struct.Struct("<BIBBf")  # version, steps, action width, frames, scale
_QUANT = 32.0  # trajectory quantum: 1/32 of the episode's scale
_SEGMENTS = 4  # coarse trajectory features per dim
_GRID = 4  # coarse thumbnail features: a GRID x GRID average of a frame
_LEVELS = 32.0  # coarse thumbnail unit, gray levels
_SEED = 0x5E1F


def _trajectory(action: np.ndarray, motion: Sequence[int]) -> tuple[np.ndarray, float]:
    """action [T, A] (T >= 1) -> (float64 [NEAR_POINTS, A] resampled, the motion dims over
    the scale; the scale: RMS of the motion dims, 1 when they never move)."""
    a = np.asarray(action, np.float64)
    motion = list(motion)
    scale = float(np.sqrt(np.mean(a[:, motion] ** 2))) if motion else 0.0
    if not np.isfinite(scale) or scale <= 0.0:
        scale = 1.0
    norm = a.copy()
    norm[:, motion] /= scale
    at = np.linspace(0.0, len(a) - 1, checks.NEAR_POINTS)
    steps = np.arange(len(a), dtype=np.float64)
    resampled = np.stack([np.interp(at, steps, norm[:, d]) for d in range(a.shape[1])], axis=1)
    return resampled, scale


def _frames(thumbs: np.ndarray) -> np.ndarray:
    """The sampled frames' thumbnails [n, h, w] -> NEAR_FRAMES of them (all when fewer) at
    evenly spread positions, uint8."""
    t = np.asarray(thumbs, np.uint8)
    if len(t) <= checks.NEAR_FRAMES:
        return t
    pick = np.rint(np.linspace(0, len(t) - 1, checks.NEAR_FRAMES)).astype(int)
    return t[pick]


def signature(action: np.ndarray, motion: Sequence[int], thumbs: np.ndarray | None = None) -> bytes:
    """One episode's near-duplicate signature. In: its actions [T, A] (T >= 1, finite), the
    motion dims (``action_dims``) and the thumbnails of its sampled frames uint8 [n, h, w]
    (``CameraFindings.thumbs``; None or n = 0: no camera). Out: bytes (about 2 KB)."""
    a = np.asarray(action, np.float64).reshape(len(action), -1)
    traj, scale = _trajectory(a, motion)
    q = np.clip(np.rint(traj * _QUANT), -127, 127).astype(np.int8)
    frames = _frames(thumbs if thumbs is not None else np.zeros((0, *checks.NEAR_THUMB)))
    head = _HEADER.pack(VERSION, len(a), a.shape[1], len(frames), scale)
    return head + q.tobytes() + np.ascontiguousarray(frames, np.uint8).tobytes()


def parse(sig: bytes) -> tuple[int, int, float, np.ndarray, np.ndarray]:
    """A ``signature`` -> (steps, action width, scale, trajectory float64 [NEAR_POINTS, A],
    frames uint8 [k, h, w]). ValueError for bytes that are not one of this version."""
    if len(sig) < _HEADER.size:
        raise ValueError("not a near-duplicate signature: too short")
    version, steps, width, k, scale = _HEADER.unpack_from(sig)
    h, w = checks.NEAR_THUMB
    n_traj = checks.NEAR_POINTS * width
    if version != VERSION or len(sig) != _HEADER.size + n_traj + k * h * w:
        raise ValueError(f"not a near-duplicate signature of version {VERSION}")
    body = np.frombuffer(sig, np.int8, n_traj, _HEADER.size).astype(np.float64) / _QUANT
    frames = np.frombuffer(sig, np.uint8, k * h * w, _HEADER.size + n_traj).reshape(k, h, w)
    return steps, width, scale, body.reshape(checks.NEAR_POINTS, width), frames


def close(sig_a: bytes, sig_b: bytes) -> bool:
    """Whether two signatures are near copies of one episode (see the module docstring)."""
    ta, wa, sa, xa, fa = parse(sig_a)
    tb, wb, sb, xb, fb = parse(sig_b)
    if ta != tb or wa != wb or len(fa) != len(fb):
        return False
    if abs(np.log(sa / sb)) > np.log1p(checks.NEAR_ACTION_TOL):
        return False
    size = np.sqrt(np.mean((xa**2 + xb**2) / 2.0))
    diff = np.sqrt(np.mean((xa - xb) ** 2))
    if diff > checks.NEAR_ACTION_TOL * size:
        return False
    if len(fa):
        gap = np.abs(fa.astype(np.int16) - fb.astype(np.int16))
        return bool(gap.max() <= checks.NEAR_THUMB_TOL)
    return True


def _features(traj: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """The coarse features of a parsed signature: the trajectory's segment means [4 * A] and,
    with frames, the first and last frame's GRID x GRID means less the frame mean [2 * 16]."""
    seg = np.array_split(traj, _SEGMENTS, axis=0)
    out = [np.stack([s.mean(axis=0) for s in seg]).reshape(-1)]
    if len(frames):
        h, w = frames.shape[1:]
        for f in (frames[0], frames[-1]):
            cells = f.astype(np.float64).reshape(_GRID, h // _GRID, _GRID, w // _GRID)
            cells = cells.mean(axis=(1, 3)).reshape(-1)
            out.append((cells - cells.mean()) / _LEVELS)
    return np.concatenate(out)


@functools.cache
def _band_offsets(band: int, width: int) -> np.ndarray:
    """The random bin offsets [width] in [0, 1) of one band: fixed by the seed, band and width
    (the same on every worker), drawn once per process."""
    offsets = np.random.default_rng([_SEED, band, width]).uniform(0.0, 1.0, width)
    offsets.setflags(write=False)
    return offsets


def near_keys(sig: bytes) -> tuple[bytes, ...]:
    """A signature's NEAR_BANDS bucket keys, 8 bytes each (see the module docstring)."""
    steps, width, _, traj, frames = parse(sig)
    feats = _features(traj, frames)
    keys = []
    for band in range(checks.NEAR_BANDS):
        offset = _band_offsets(band, len(feats))
        bins = np.floor(feats / checks.NEAR_BIN + offset).astype(np.int64)
        h = hashlib.blake2b(struct.pack("<BIB", band, steps, width), digest_size=8)
        h.update(bins.tobytes())
        keys.append(h.digest())
    return tuple(keys)
