"""Image message buffers <-> arrays: every supported layout, padding, byte order, errors."""

from __future__ import annotations

import numpy as np
import pytest

from camcal_ros.core.errors import InvalidInputError
from camcal_ros.core.image_encoding import (
    ENCODINGS,
    encoding_info,
    image_from_buffer,
    image_to_buffer,
    to_bgr,
    to_gray,
)


def _random_image(encoding: str, rng, width=7, height=5) -> np.ndarray:
    info = encoding_info(encoding)
    shape = (height, width) if info.channels == 1 else (height, width, info.channels)
    return rng.integers(0, np.iinfo(info.dtype).max, size=shape, endpoint=True).astype(info.dtype)


@pytest.mark.parametrize("encoding", sorted(ENCODINGS))
def test_every_encoding_round_trips(encoding):
    rng = np.random.default_rng(1)
    image = _random_image(encoding, rng)
    width, height, step, data = image_to_buffer(image, encoding)
    assert (width, height) == (7, 5)
    decoded = image_from_buffer(encoding, width, height, step, data, is_bigendian=False)
    assert decoded.dtype == image.dtype and decoded.shape == image.shape
    np.testing.assert_array_equal(decoded, image)


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "mono16", "rgba16"])
def test_padded_rows_are_skipped(encoding):
    """Drivers pad rows to alignment; the padding must not leak into the pixels."""
    rng = np.random.default_rng(2)
    image = _random_image(encoding, rng)
    _, height, step, data = image_to_buffer(image, encoding)
    padded_step = step + 6  # keeps 16-bit samples aligned
    padded = bytearray()
    for row in range(height):
        padded += data[row * step:(row + 1) * step] + b"\xAB" * 6
    decoded = image_from_buffer(encoding, image.shape[1], height, padded_step, bytes(padded))
    np.testing.assert_array_equal(decoded, image)


def test_big_endian_mono16_is_read_in_native_order():
    values = np.array([[1, 256, 65535], [4660, 0, 43981]], dtype=np.uint16)
    data = values.astype(">u2").tobytes()
    decoded = image_from_buffer("mono16", 3, 2, 6, data, is_bigendian=True)
    assert decoded.dtype == np.uint16 and decoded.dtype.isnative
    np.testing.assert_array_equal(decoded, values)


def test_decoding_is_zero_copy_for_8_bit():
    data = bytes(range(12))
    decoded = image_from_buffer("mono8", 4, 3, 4, data)
    assert not decoded.flags.writeable  # a view of the message bytes, not a copy


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(encoding="yuv422_yuy2"), "unsupported image encoding"),
        (dict(step=3), "smaller than one row"),
        (dict(data=bytes(10)), "fewer than step"),
        (dict(width=0), "must be positive"),
        (dict(encoding="mono16", step=9, data=bytes(27)), "not a multiple"),
    ],
)
def test_bad_fields_are_reported_by_name(kwargs, words):
    fields = dict(encoding="mono8", width=4, height=3, step=4, data=bytes(12))
    fields.update(kwargs)
    with pytest.raises(InvalidInputError, match=words):
        image_from_buffer(**fields)


def test_image_to_buffer_rejects_wrong_shape_and_range():
    with pytest.raises(InvalidInputError, match="shape"):
        image_to_buffer(np.zeros((4, 4), np.uint8), "bgr8")
    with pytest.raises(InvalidInputError, match="uint8"):
        image_to_buffer(np.full((4, 4), 300), "mono8")


def test_colour_orders_give_the_same_bgr_and_gray():
    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, size=(6, 8, 3)).astype(np.uint8)
    rgb = bgr[:, :, ::-1].copy()
    bgra = np.concatenate([bgr, np.full((6, 8, 1), 255, np.uint8)], axis=2)
    rgba = np.concatenate([rgb, np.full((6, 8, 1), 255, np.uint8)], axis=2)
    for image, encoding in [(bgr, "bgr8"), (rgb, "rgb8"), (bgra, "bgra8"), (rgba, "rgba8")]:
        np.testing.assert_array_equal(to_bgr(image, encoding), bgr)
        np.testing.assert_array_equal(to_gray(image, encoding), to_gray(bgr, "bgr8"))


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_mosaic_of_a_flat_colour_debayers_to_that_colour(pattern):
    """Mosaic a uniform BGR colour with the named pattern; demosaicing must restore it
    (a wrong OpenCV code swaps red and blue or mixes in green)."""
    b, g, r = 40, 120, 220
    channel = {"r": r, "g": g, "b": b}
    mosaic = np.empty((8, 10), np.uint8)
    for dy in range(2):
        for dx in range(2):
            mosaic[dy::2, dx::2] = channel[pattern[2 * dy + dx]]
    bgr = to_bgr(mosaic, f"bayer_{pattern}8")
    interior = bgr[2:-2, 2:-2].reshape(-1, 3)
    np.testing.assert_array_equal(interior, np.tile([b, g, r], (len(interior), 1)))


def test_16_bit_to_gray_keeps_the_high_byte():
    image = np.array([[0, 255, 256, 65535]], dtype=np.uint16)
    np.testing.assert_array_equal(to_gray(image, "mono16"), [[0, 0, 1, 255]])
    np.testing.assert_array_equal(to_gray(image, "mono16", eight_bit=False), image)
