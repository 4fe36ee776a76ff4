"""Image decode / resize / encode for conversion (OpenCV; no TensorFlow graph per frame).

Frames move through the converter as encoded bytes. ``standardize_frame`` decodes every frame
(a corrupt one fails here, not in a reader later) and re-encodes only a frame that must change
(other size, other encoding): a JPEG already at the target size passes through byte for byte.

The pixels of a changed frame (``CODEC_VERSION`` names this recipe; it is part of a conversion's
fingerprint, so shards of an older recipe are never mixed with new ones):

- decode with libjpeg-turbo through OpenCV, at 1/2, 1/4 or 1/8 scale (libjpeg's scaled IDCT)
  when that is still at least the target size on both axes, so a 480x640 frame bound for
  128x128 decodes 4x smaller and costs a fraction of a full decode;
- resize with ``cv2.INTER_AREA`` on an axis that shrinks (an area-weighted average over each
  output pixel's footprint: a proper antialiased downscale, as Octo's lanczos3 with antialias
  is, without the ringing) and ``cv2.INTER_LANCZOS4`` on an axis that grows;
- encode as JPEG at ``JPEG_QUALITY`` (4:2:0, OpenCV's default).

Deterministic: the same frame gives the same bytes in every process (OpenCV's resize works row
by row, the same result whatever its thread count). The synthetic-sample generator keeps PIL
(``encode_jpeg``), so generated sources do not change with this recipe.
"""

from __future__ import annotations

import functools
import io

import numpy as np
from PIL import Image

from oxe_pipeline.core.schema import JPEG_QUALITY

# the recipe of a re-encoded frame: decoder, scaled decode rule, filters, encoder settings
CODEC_VERSION = "opencv-area-lanczos4-q95-v1"

_REDUCED = (
    (8, "IMREAD_REDUCED_COLOR_8"),
    (4, "IMREAD_REDUCED_COLOR_4"),
    (2, "IMREAD_REDUCED_COLOR_2"),
)
# JPEG start-of-frame markers (C0-CF but DHT C4, JPG C8, DAC CC): they carry the frame size
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


class ImageDecodeError(ValueError):
    """A frame that is not a decodable image."""


@functools.cache
def _cv2():
    """OpenCV, imported on first use (``oxe --help`` imports this module, not OpenCV), single
    threaded: a conversion's parallelism is its workers, one frame at a time each."""
    import cv2

    cv2.setNumThreads(1)
    return cv2


def decode(frame) -> np.ndarray:
    """Encoded bytes (JPEG/PNG) or a uint8 array -> uint8 array [H, W, 3], RGB (PIL)."""
    if isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.ndim == 3:
        img = frame
    else:
        try:
            with Image.open(io.BytesIO(bytes(frame))) as im:
                img = np.asarray(im.convert("RGB"))
        except Exception as exc:  # PIL raises several types for corrupt data
            raise ImageDecodeError(
                f"cannot decode image ({len(bytes(frame))} bytes): {exc}"
            ) from None
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, axis=-1)
    if img.shape[-1] == 4:
        img = img[..., :3]
    return img


def decode_small(frame, size: tuple[int, int]) -> np.ndarray:
    """Encoded bytes or a uint8 array -> uint8 [h, w, 3] RGB with h >= size[0] and w >= size[1]
    where the picture is that large: a JPEG is decoded at the smallest of libjpeg's DCT scales
    (1/2, 1/4, 1/8) that keeps it at least ``size`` (OpenCV's reduced reads: a 256x256 frame
    decodes as 32x32 for a 32x32 thumbnail, several times faster than in full); anything else
    in full. For thumbnails, whose area averages it approximates. ImageDecodeError when the
    bytes do not decode (a truncated JPEG included: every entropy-coded byte is still read)."""
    if isinstance(frame, np.ndarray) and frame.dtype != object:
        return decode(frame)
    data = frame if isinstance(frame, bytes) else bytes(frame)
    src = jpeg_size(data)
    if src is None:
        return decode(data)
    return np.ascontiguousarray(_decode_bgr(data, _reduced_flag(src, size))[..., ::-1])


def resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 [H, W, C] -> uint8 [h, w, C]: INTER_AREA along an axis that shrinks, LANCZOS4
    along one that grows (one pass when both do the same, else one pass per axis)."""
    cv2 = _cv2()
    h, w = size
    src_h, src_w = img.shape[:2]
    if (src_h, src_w) == (h, w):
        return img
    down_h, down_w = h <= src_h, w <= src_w
    if down_h and down_w:
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    if not down_h and not down_w:
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_LANCZOS4)
    # one axis shrinks, the other grows: antialias the shrinking one first
    if down_h:
        img = cv2.resize(img, (src_w, h), interpolation=cv2.INTER_AREA)
    else:
        img = cv2.resize(img, (w, src_h), interpolation=cv2.INTER_AREA)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_LANCZOS4)


def encode_jpeg(img: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """uint8 [H, W, 3] RGB -> JPEG bytes (PIL; the sample generator's encoder)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def _encode_bgr(img: np.ndarray) -> bytes:
    ok, buf = _cv2().imencode(".jpg", img, [_cv2().IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ImageDecodeError(f"cannot encode a {img.shape} image as JPEG")
    return buf.tobytes()


@functools.lru_cache(maxsize=16)
def blank_jpeg(size: tuple[int, int]) -> bytes:
    """The padding frame for a missing camera: black, of the given (h, w), as JPEG."""
    return encode_jpeg(np.zeros((*size, 3), np.uint8))


def jpeg_size(frame) -> tuple[int, int] | None:
    """(h, w) of a JPEG from its start-of-frame header (no pixels decoded); None when ``frame``
    is not JPEG bytes with such a header."""
    if not isinstance(frame, (bytes, bytearray)) or frame[:2] != b"\xff\xd8":
        return None
    pos, end = 2, len(frame)
    while pos + 4 <= end:
        if frame[pos] != 0xFF:
            return None
        marker = frame[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _SOF:
            if pos + 9 > end:
                return None
            return int.from_bytes(frame[pos + 5 : pos + 7], "big"), int.from_bytes(
                frame[pos + 7 : pos + 9], "big"
            )
        if marker == 0xDA:  # start of scan before any frame header: not a valid JPEG
            return None
        pos += 2 + int.from_bytes(frame[pos + 2 : pos + 4], "big")
    return None


def _reduced_flag(src: tuple[int, int] | None, size: tuple[int, int]) -> int:
    """The OpenCV read flag that decodes a JPEG of ``src`` (h, w) at the smallest libjpeg scale
    (1/8, 1/4, 1/2) still at least ``size`` on both axes; a full-size colour read otherwise."""
    cv2 = _cv2()
    flag = cv2.IMREAD_COLOR
    if src is not None:
        for k, name in _REDUCED:
            if -(-src[0] // k) >= size[0] and -(-src[1] // k) >= size[1]:
                flag = getattr(cv2, name)
                break
    return flag | cv2.IMREAD_IGNORE_ORIENTATION  # pixels as stored, as PIL and TF read them


def _decode_bgr(frame, flag: int) -> np.ndarray:
    """Encoded bytes -> uint8 [H, W, 3] BGR; ImageDecodeError when they do not decode."""
    data = bytes(frame) if not isinstance(frame, bytes) else frame
    img = None
    if data:
        try:
            img = _cv2().imdecode(np.frombuffer(data, np.uint8), flag)
        except Exception:  # cv2.error
            img = None
    if img is None:
        raise ImageDecodeError(f"cannot decode image ({len(data)} bytes)")
    return img


def standardize_frame(frame, size: tuple[int, int]) -> bytes:
    """One raw frame (JPEG/PNG bytes or a uint8 RGB array) -> JPEG bytes at ``size`` (h, w).

    Every frame is decoded (a corrupt one raises ImageDecodeError here, not in a reader later);
    a JPEG already of that size passes through byte for byte, without re-encoding (it is
    decoded at 1/8 scale: that still reads every entropy-coded byte, so truncation is caught).
    """
    size = (int(size[0]), int(size[1]))
    if isinstance(frame, np.ndarray) and frame.dtype != object:
        img = decode(frame)  # an unencoded RGB frame
        return _encode_bgr(resize(np.ascontiguousarray(img[..., ::-1]), size))
    src = jpeg_size(frame)
    if src == size:
        _decode_bgr(frame, _cv2().IMREAD_REDUCED_COLOR_8 | _cv2().IMREAD_IGNORE_ORIENTATION)
        return bytes(frame)
    img = _decode_bgr(frame, _reduced_flag(src, size))
    return _encode_bgr(resize(img, size))
