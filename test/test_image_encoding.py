"""Image message buffers <-> arrays: every supported layout, padding, byte order, errors."""

from __future__ import annotations

import numpy as np
import pytest

from camcal_ros.core.errors import InvalidInputError
from camcal_ros.core.image_encoding import (
    ENCODINGS,
    UnsupportedEncodingError,
    encoding_info,
    image_from_buffer,
    image_to_buffer,
    to_bgr,
    to_gray,
    yuv_from_bgr,
    yuv_from_gray,
)

YUV = ["yuv422", "uyvy", "yuv422_yuy2", "yuyv", "nv12", "nv21"]
#: OpenCV's own conversions, the reference for each YUV encoding: (to BGR, to gray).
OPENCV_YUV = {
    "yuv422": ("COLOR_YUV2BGR_UYVY", "COLOR_YUV2GRAY_UYVY"),
    "uyvy": ("COLOR_YUV2BGR_UYVY", "COLOR_YUV2GRAY_UYVY"),
    "yuv422_yuy2": ("COLOR_YUV2BGR_YUY2", "COLOR_YUV2GRAY_YUY2"),
    "yuyv": ("COLOR_YUV2BGR_YUY2", "COLOR_YUV2GRAY_YUY2"),
    "nv12": ("COLOR_YUV2BGR_NV12", "COLOR_YUV2GRAY_NV12"),
    "nv21": ("COLOR_YUV2BGR_NV21", "COLOR_YUV2GRAY_NV21"),
}


def _random_image(encoding: str, rng, width=7, height=5) -> np.ndarray:
    info = encoding_info(encoding)
    if info.yuv_order:  # chroma is shared by pixel pairs (4:2:2) or 2x2 blocks (4:2:0): even sizes
        width, height = width + width % 2, height + height % 2
    if info.layout == "yuv420sp":
        shape: tuple = (height * 3 // 2, width)
    else:
        shape = (height, width) if info.channels == 1 else (height, width, info.channels)
    return rng.integers(0, np.iinfo(info.dtype).max, size=shape, endpoint=True).astype(info.dtype)


@pytest.mark.parametrize("encoding", sorted(ENCODINGS))
def test_every_encoding_round_trips(encoding):
    rng = np.random.default_rng(1)
    image = _random_image(encoding, rng)
    width, height, step, data = image_to_buffer(image, encoding)
    assert (width, height) == ((8, 6) if encoding in YUV else (7, 5))
    decoded = image_from_buffer(encoding, width, height, step, data, is_bigendian=False)
    assert decoded.dtype == image.dtype and decoded.shape == image.shape
    np.testing.assert_array_equal(decoded, image)


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "mono16", "rgba16", "yuv422", "yuv422_yuy2", "nv12", "nv21"])
def test_padded_rows_are_skipped(encoding):
    """Drivers pad rows to alignment; the padding must not leak into the pixels (nor, for
    NV12/NV21, shift the chroma plane, whose rows are padded to the same step)."""
    rng = np.random.default_rng(2)
    image = _random_image(encoding, rng)
    width, height, step, data = image_to_buffer(image, encoding)
    padded_step = step + 6  # keeps 16-bit samples aligned
    padded = bytearray()
    for row in range(len(data) // step):
        padded += data[row * step : (row + 1) * step] + b"\xab" * 6
    decoded = image_from_buffer(encoding, width, height, padded_step, bytes(padded))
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
        ({"encoding": "xyz"}, "encoding 'xyz' is not supported: supported are"),
        ({"encoding": "yuv422", "width": 3, "step": 6, "data": bytes(18)}, "needs an even width"),
        ({"encoding": "nv12", "width": 4, "height": 3, "data": bytes(18)}, "needs an even width and height"),
        ({"encoding": "nv21", "height": 4, "data": bytes(16)}, r"fewer than step \* height \* 3 / 2"),
        ({"step": 3}, "smaller than one row"),
        ({"data": bytes(10)}, "fewer than step"),
        ({"width": 0}, "must be positive"),
        ({"encoding": "mono16", "step": 9, "data": bytes(27)}, "not a multiple"),
    ],
)
def test_bad_fields_are_reported_by_name(kwargs, words):
    fields = {"encoding": "mono8", "width": 4, "height": 3, "step": 4, "data": bytes(12)}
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


def test_an_unsupported_encoding_is_its_own_error_naming_the_choices():
    """The node and the CLI report a camera setting once, apart from damaged frames: a distinct type."""
    with pytest.raises(UnsupportedEncodingError) as raised:
        image_from_buffer("xyz", 4, 2, 4, bytes(8))
    error = raised.value
    assert isinstance(error, InvalidInputError)  # callers catching the family still catch it
    assert error.encoding == "xyz" and "yuv422_yuy2" in error.supported and "mono8" in error.supported
    assert str(error).startswith("encoding 'xyz' is not supported: supported are ")
    for call in (lambda: to_gray(np.zeros((2, 2), np.uint8), "jpeg"), lambda: to_bgr(np.zeros((2, 2)), "")):
        with pytest.raises(UnsupportedEncodingError):
            call()
    with pytest.raises(UnsupportedEncodingError, match="None"):
        encoding_info(None)  # type: ignore[arg-type]


@pytest.mark.parametrize("encoding", YUV)
@pytest.mark.parametrize("size", [(8, 6), (640, 480), (34, 2)])
def test_yuv_decodes_as_opencv_converts(encoding, size):
    """Any bytes are a valid YUV image: message bytes with padded rows, decoded to BGR and gray,
    must equal OpenCV's own conversion of the unpadded array, bit for bit."""
    import cv2

    rng = np.random.default_rng(sum(map(ord, encoding)) + size[0])
    image = _random_image(encoding, rng, *size)
    width, height, step, data = image_to_buffer(image, encoding)
    padding = 10
    rows = [
        data[r * step : (r + 1) * step] + bytes(rng.integers(0, 256, padding, dtype=np.uint8))
        for r in range(len(data) // step)
    ]
    decoded = image_from_buffer(encoding, width, height, step + padding, b"".join(rows))
    to_bgr_code, to_gray_code = (getattr(cv2, name) for name in OPENCV_YUV[encoding])
    np.testing.assert_array_equal(to_bgr(decoded, encoding), cv2.cvtColor(image, to_bgr_code))
    gray = to_gray(decoded, encoding)
    assert gray.shape == (height, width) and gray.dtype == np.uint8
    np.testing.assert_array_equal(gray, cv2.cvtColor(image, to_gray_code))


def test_uyvy_and_yuyv_bytes_are_read_in_their_order():
    """By hand from the definitions: UYVY is U0 Y0 V0 Y1, YUYV is Y0 U0 Y1 V0; NV12 has U before V."""
    uyvy = bytes([128, 200, 128, 50])
    yuyv = bytes([200, 128, 50, 128])
    np.testing.assert_array_equal(to_gray(image_from_buffer("yuv422", 2, 1, 4, uyvy), "yuv422"), [[200, 50]])
    np.testing.assert_array_equal(to_gray(image_from_buffer("yuv422_yuy2", 2, 1, 4, yuyv), "yuv422_yuy2"), [[200, 50]])
    # a 2x2 NV12 image: four Y, then one U V pair: blue-ish (U high) must come out with B > R
    nv12 = bytes([120, 120, 120, 120, 200, 80])
    bgr = to_bgr(image_from_buffer("nv12", 2, 2, 2, nv12), "nv12")
    assert (bgr[..., 0] > bgr[..., 2] + 100).all()
    bgr_nv21 = to_bgr(image_from_buffer("nv21", 2, 2, 2, nv12), "nv21")  # the same bytes as V U: red-ish
    assert (bgr_nv21[..., 2] > bgr_nv21[..., 0] + 100).all()


@pytest.mark.parametrize("encoding", YUV)
def test_a_flat_colour_encoded_as_a_camera_does_decodes_to_that_colour(encoding):
    """yuv_from_bgr (BT.601 studio swing) and OpenCV's decoder agree: the colour comes back within the
    rounding of 8-bit Y, U, V (2 grey levels); a swapped chroma order would be off by ~100."""
    for colour in ([40, 120, 220], [230, 30, 60], [128, 128, 128], [16, 235, 16]):
        bgr = np.tile(np.array(colour, np.uint8), (6, 8, 1))
        back = to_bgr(yuv_from_bgr(bgr, encoding), encoding)
        assert np.abs(back.astype(int) - bgr).max() <= 2, (colour, back[0, 0])


def test_yuv_from_gray_keeps_the_luma_exactly():
    rng = np.random.default_rng(5)
    gray = rng.integers(0, 256, size=(6, 10), dtype=np.uint8)
    for encoding in YUV:
        np.testing.assert_array_equal(to_gray(yuv_from_gray(gray, encoding, chroma=(90, 170)), encoding), gray)
    with pytest.raises(InvalidInputError, match="even width"):
        yuv_from_gray(gray[:, :9], "yuyv")
    with pytest.raises(InvalidInputError, match="not a YUV encoding"):
        yuv_from_gray(gray, "mono8")


def _twin_scene(seed: int):
    """A rendered board in colour (a tinted copy of the mono render), as a colour camera and its mono8 twin see it."""
    import cv2

    from camcal_ros.core.intrinsics import Distortion, Intrinsics
    from camcal_ros.core.targets import Chessboard
    from camcal_ros.core.transforms import make_transform, rodrigues_to_matrix
    from camcal_ros.sim.render import render_target

    rng = np.random.default_rng(seed)
    board = Chessboard(cols=9, rows=6, square_size_m=0.025)
    intrinsics = Intrinsics(fx=600.0, fy=601.0, cx=321.3, cy=238.6)
    distortion = Distortion("plumb_bob", (-0.1, 0.02, 0.0, 0.0, 0.0))
    R = rodrigues_to_matrix(rng.uniform(-0.4, 0.4, 3))
    T = make_transform(R, [-0.1 + rng.uniform(-0.03, 0.03), -0.06, 0.55 + rng.uniform(0, 0.1)])
    gray = render_target(board, intrinsics, distortion, T, (640, 480), blur_sigma_px=0.8, background="clutter", rng=rng)
    tint = np.array([0.75, 1.0, 0.9])  # B, G, R gains: a warm light
    bgr = np.clip(gray[:, :, None].astype(float) * tint + [10.0, 0.0, 25.0], 0, 255).round().astype(np.uint8)
    return board, bgr, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)


@pytest.mark.parametrize("encoding", ["yuv422_yuy2", "yuv422", "nv12"])
def test_a_yuv_camera_detects_the_corners_its_mono8_twin_detects(encoding):
    """Render, encode as the camera does, send as an image message, decode as the node does, detect:
    the corners are those of the mono8 twin. The YUV camera's luma is BT.601 studio swing
    (16 + 219/255 of the twin's grey, rounded), an affine change of intensity that corner refinement
    does not see, apart from the rounding and the refinement window it picks from the measured edge
    width: measured <= 0.006 px with OpenCV 5.1, <= 0.02 px with 4.6; bounded at 0.03 px."""
    from camcal_ros.core.detection import detect

    for seed in (1, 2):
        board, bgr, mono = _twin_scene(seed)
        width, height, step, data = image_to_buffer(yuv_from_bgr(bgr, encoding), encoding)
        gray = to_gray(image_from_buffer(encoding, width, height, step, data), encoding)
        ours, twin = detect(gray, board), detect(mono, board)
        assert ours is not None and twin is not None
        np.testing.assert_array_equal(ours.ids, twin.ids)
        assert np.abs(ours.image_points - twin.image_points).max() < 0.03
        # a colour camera whose luma *is* the mono image: bit-identical input, identical corners
        exact = to_gray(yuv_from_gray(mono, encoding, chroma=(100, 160)), encoding)
        np.testing.assert_array_equal(detect(exact, board).image_points, twin.image_points)
