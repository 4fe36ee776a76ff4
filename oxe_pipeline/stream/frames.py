"""Frame-level image work, after the shuffle: decode once, resize, augment (OpenCV, GIL-free).

``augment_params`` draws one sample's augmentation from its own seed (so results do not depend
on which thread runs it); ``process_image`` applies it. The augmentation is Octo's (appendix
"Training Hyperparameters"): on the primary camera a random resized crop (area 0.8-1.0, aspect
0.9-1.1) back to the target size, then colour jitter (brightness +-0.1, contrast and saturation
0.9-1.1, hue +-0.05); on the wrist camera the same jitter without the crop. The jitter is one
affine colour transform (brightness, contrast around the image mean, saturation towards grey,
hue as a rotation in YIQ space), applied in one pass.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

cv2.setNumThreads(1)  # parallelism comes from the stream's worker threads

_RGB_TO_YIQ = np.array(
    [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], np.float32
)
_YIQ_TO_RGB = np.linalg.inv(_RGB_TO_YIQ).astype(np.float32)
_GREY = np.array([0.299, 0.587, 0.114], np.float32)


class FrameDecodeError(ValueError):
    """An encoded frame that does not decode."""


@dataclasses.dataclass(frozen=True)
class Augment:
    """One image's augmentation: crop box (y0, x0, y1, x1) as fractions, and jitter values."""

    crop: tuple[float, float, float, float] | None
    brightness: float
    contrast: float
    saturation: float
    hue: float


AUGMENT_DRAWS = 8  # uniform numbers one augmentation consumes


def augment_params(rng_or_uniforms, *, crop: bool) -> Augment:
    """An augmentation in Octo's ranges, from a Generator or from ``AUGMENT_DRAWS`` uniforms in
    [0, 1) (the stream draws those in its producer, so workers need no generator).
    ``crop=False`` for the wrist camera."""
    if isinstance(rng_or_uniforms, np.random.Generator):
        u = rng_or_uniforms.random(AUGMENT_DRAWS)
    else:
        u = rng_or_uniforms
    box = None
    if crop:
        area = 0.8 + 0.2 * u[0]
        ratio = math.exp(math.log(0.9) + (math.log(1.1) - math.log(0.9)) * u[1])
        h = min(1.0, math.sqrt(area / ratio))
        w = min(1.0, math.sqrt(area * ratio))
        y0 = (1 - h) * u[2]
        x0 = (1 - w) * u[3]
        box = (float(y0), float(x0), float(y0 + h), float(x0 + w))
    return Augment(
        crop=box,
        brightness=float(-0.1 + 0.2 * u[4]),
        contrast=float(0.9 + 0.2 * u[5]),
        saturation=float(0.9 + 0.2 * u[6]),
        hue=float(-0.05 + 0.1 * u[7]),
    )


def decode(data: bytes) -> np.ndarray:
    """JPEG/PNG bytes -> uint8 RGB [H, W, 3]."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    if img is None:
        raise FrameDecodeError(f"cannot decode a {len(data)}-byte frame")
    return img


def _hue_basis() -> tuple[np.ndarray, ...]:
    """A hue rotation by theta in YIQ space, seen in RGB, is H0 + cos(theta) Hc + sin(theta) Hs;
    these three 3x3 matrices (and their grey rows) make a jitter matrix a few multiply-adds."""
    rot_fixed = np.diag([1.0, 0.0, 0.0]).astype(np.float32)
    rot_cos = np.diag([0.0, 1.0, 1.0]).astype(np.float32)
    rot_sin = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]], np.float32)
    basis = [_YIQ_TO_RGB @ r @ _RGB_TO_YIQ for r in (rot_fixed, rot_cos, rot_sin)]
    return (*basis, *(_GREY @ b for b in basis))


_H0, _HC, _HS, _G0, _GC, _GS = _hue_basis()


def _colour_linear(a: Augment) -> np.ndarray:
    """(saturation @ hue) of a jitter, 3x3: the part that does not depend on the image."""
    theta = a.hue * 2.0 * math.pi  # hue +-0.05 of a full turn, as tf.image.adjust_hue
    c, s = math.cos(theta), math.sin(theta)
    hue = _H0 + c * _HC + s * _HS
    grey = _G0 + c * _GC + s * _GS  # the grey row of the hue-rotated image
    # saturation: s * x + (1 - s) * grey(x), every channel moving towards the same grey
    return a.saturation * hue + (1.0 - a.saturation) * grey[None, :]


def colour_matrix(a: Augment, mean_rgb: np.ndarray) -> np.ndarray:
    """The 3x4 affine colour transform of a jitter (applied to uint8 RGB values)."""
    sh = _colour_linear(a)
    # contrast scales around the (jittered) image mean; brightness shifts by a fraction of 255
    out = np.empty((3, 4), np.float32)
    out[:, :3] = a.contrast * sh
    out[:, 3] = (1 - a.contrast) * (sh @ mean_rgb) + a.brightness * 255.0
    return out


def process_image(
    img: np.ndarray, size: tuple[int, int], aug: Augment | None, out: np.ndarray | None = None
) -> np.ndarray:
    """Decoded uint8 [H, W, 3] -> uint8 [h, w, 3]: crop (if any), resize, colour jitter (if any).

    ``out``: a contiguous uint8 [h, w, 3] array to write into (e.g. a slot of a batch). The crop
    and the resize are one bilinear affine warp (pixel centres aligned as ``cv2.resize``), and
    the jitter is applied in place: the image is written once and never copied."""
    h, w = size
    if out is None:
        if aug is None and img.shape[:2] == (h, w):
            return img  # nothing to do
        out = np.empty((h, w, 3), np.uint8)
    if aug is not None and aug.crop is not None:
        H, W = img.shape[:2]
        y0, x0, y1, x1 = aug.crop
        sy = max((y1 - y0) * H, 1.0) / h  # source pixels per output pixel
        sx = max((x1 - x0) * W, 1.0) / w
        to_source = np.array(
            [[sx, 0.0, x0 * W + 0.5 * sx - 0.5], [0.0, sy, y0 * H + 0.5 * sy - 0.5]], np.float32
        )
        done = cv2.warpAffine(
            img,
            to_source,
            (w, h),
            dst=out,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
    elif img.shape[:2] != (h, w):
        done = cv2.resize(img, (w, h), dst=out, interpolation=cv2.INTER_LINEAR)
    else:
        done = img
    if done is not out:  # cv2 writes into ``out`` only when it fits exactly; else copy
        np.copyto(out, done)
    if aug is not None:
        mean = np.asarray(cv2.mean(out)[:3], np.float32)
        done = cv2.transform(out, colour_matrix(aug, mean), dst=out)  # saturates to [0, 255]
        if done is not out:
            np.copyto(out, done)
    return out


def decode_floor(frames: list[bytes], size: tuple[int, int]) -> int:
    """The benchmark floor: decode + resize each frame once in a plain loop. Returns a checksum."""
    total = 0
    for data in frames:
        img = decode(data)
        if img.shape[:2] != tuple(size):
            img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
        total += int(img[0, 0, 0])
    return total
