"""Frame-level decode and augmentation."""

import numpy as np
import pytest

from oxe_pipeline.io import image_codec
from oxe_pipeline.stream import frames


def test_decode_roundtrip_and_error():
    img = np.zeros((40, 60, 3), np.uint8)
    img[:, :30] = (200, 10, 10)
    out = frames.decode(image_codec.encode_jpeg(img))
    assert out.shape == (40, 60, 3) and abs(int(out[5, 5, 0]) - 200) < 8  # RGB, not BGR
    with pytest.raises(frames.FrameDecodeError):
        frames.decode(b"not an image")


def test_no_augmentation_is_a_plain_resize():
    img = np.random.default_rng(0).integers(0, 255, (64, 64, 3)).astype(np.uint8)
    assert frames.process_image(img, (64, 64), None) is img
    assert frames.process_image(img, (32, 48), None).shape == (32, 48, 3)


def test_identity_jitter_matrix():
    a = frames.Augment(crop=None, brightness=0.0, contrast=1.0, saturation=1.0, hue=0.0)
    m = frames.colour_matrix(a, np.array([100.0, 50.0, 20.0], np.float32))
    np.testing.assert_allclose(m, np.hstack([np.eye(3), np.zeros((3, 1))]), atol=1e-5)


def test_jitter_and_crop_stay_in_range_and_are_seeded():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (128, 128, 3)).astype(np.uint8)
    a1 = frames.augment_params(np.random.default_rng(5), crop=True)
    a2 = frames.augment_params(np.random.default_rng(5), crop=True)
    assert a1 == a2
    y0, x0, y1, x1 = a1.crop
    assert 0 <= y0 < y1 <= 1 and 0 <= x0 < x1 <= 1 and 0.78 < (y1 - y0) * (x1 - x0) <= 1.0
    out = frames.process_image(img, (96, 96), a1)
    assert out.shape == (96, 96, 3) and out.dtype == np.uint8
    assert frames.augment_params(np.random.default_rng(5), crop=False).crop is None


def test_brightness_shifts_grey():
    grey = np.full((8, 8, 3), 100, np.uint8)
    a = frames.Augment(crop=None, brightness=0.1, contrast=1.0, saturation=1.0, hue=0.0)
    out = frames.process_image(grey, (8, 8), a)
    assert np.all(np.abs(out.astype(int) - 126) <= 1)
