"""Image decode / resize / encode for conversion (PIL; no TensorFlow graph per frame).

Frames move through the converter as encoded bytes. ``standardize_frame`` decodes only when the
frame must change (other size, other encoding); a JPEG already at the target size passes
through byte for byte.
"""

from __future__ import annotations

import functools
import io

import numpy as np
from PIL import Image

from oxe_pipeline.core.schema import JPEG_QUALITY


class ImageDecodeError(ValueError):
    """A frame that is not a decodable image."""


def decode(frame) -> np.ndarray:
    """Encoded bytes (JPEG/PNG) or a uint8 array -> uint8 array [H, W, 3]."""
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


def resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 [H, W, 3] -> uint8 [h, w, 3] with Lanczos filtering (Octo resizes with lanczos3)."""
    h, w = size
    if img.shape[:2] == (h, w):
        return img
    return np.asarray(Image.fromarray(img).resize((w, h), Image.Resampling.LANCZOS))


def encode_jpeg(img: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """uint8 [H, W, 3] -> JPEG bytes."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


@functools.lru_cache(maxsize=16)
def blank_jpeg(size: tuple[int, int]) -> bytes:
    """The padding frame for a missing camera: black, of the given (h, w), as JPEG."""
    return encode_jpeg(np.zeros((*size, 3), np.uint8))


def jpeg_size(frame) -> tuple[int, int] | None:
    """(h, w) of a JPEG without decoding its pixels; None when ``frame`` is not JPEG bytes."""
    if not isinstance(frame, (bytes, bytearray)) or frame[:2] != b"\xff\xd8":
        return None
    try:
        with Image.open(io.BytesIO(frame)) as im:
            return im.size[1], im.size[0]
    except Exception:
        return None


def standardize_frame(frame, size: tuple[int, int]) -> bytes:
    """One raw frame -> JPEG bytes at ``size`` (h, w).

    Every frame is decoded (a corrupt one raises ImageDecodeError here, not in a reader later);
    a JPEG already of that size passes through byte for byte, without re-encoding.
    """
    img = decode(frame)
    if img.shape[:2] == tuple(size) and jpeg_size(frame) is not None:
        return bytes(frame)
    return encode_jpeg(resize(img, size))
