"""Fuzzing image buffers: any header fields and bytes give the right array or a typed error.

A camera driver with a bug, a bag from another robot, a message cut in
transit: whatever ``encoding``, ``width``, ``height``, ``step``,
``is_bigendian`` and data an image message carries, converting it must
either give exactly the array a byte-by-byte reference construction gives,
or raise a :class:`~camcal_ros.core.errors.CalibrationError` whose message
says what is wrong -- never an ``IndexError``, a ``cv2.error`` or a hang that
would take the node down with the user's session.

Profiles: ``CAMCAL_FUZZ_PROFILE=ci`` (default: derandomized, bounded) or
``long`` (50x the examples, random; ``bench/fuzz_long.py``); see ``fuzz_settings.py``.
"""

from __future__ import annotations

import array

import numpy as np
import pytest
from fuzz_settings import fuzz
from hypothesis import event, given
from hypothesis import strategies as st

from camcal_ros.core.errors import CalibrationError
from camcal_ros.core.image_encoding import ENCODINGS, image_from_buffer, image_to_buffer, to_bgr, to_gray
from camcal_ros.core.image_encoding import encoding_info as image_encoding_info


def assert_documented_error(exc: BaseException) -> None:
    """Only the CalibrationError family may escape, and it must say something."""
    assert isinstance(exc, CalibrationError), f"undocumented {type(exc).__name__}: {exc}"
    assert str(exc).strip(), f"{type(exc).__name__} without a message"


# ----------------------------------------------------------------------------- strategies

near_misses = [
    "MONO8",
    "mono8 ",
    " mono8",
    "mono",
    "mono32",
    "rgb",
    "bgr10",
    "bayer_rggb",
    "bayer_xyzw8",
    "bayer_rggb32",
    "8UC0",
    "8UC5",
    "16SC1",
    "32FC1",
    "64FC3",
    "yuv420",
    "YUYV",
    "nv24",
    "i420",
    "jpeg",
    "",
    "\x00",
    "mono8\x00",
]


@st.composite
def encodings(draw):
    # valid : near miss : random text = 3 : 1 : 1, so most examples reach the conversion itself
    branch = draw(st.integers(0, 4))
    if branch < 3:
        return draw(st.sampled_from(sorted(ENCODINGS)))
    return draw(st.sampled_from(near_misses) if branch == 3 else st.text(max_size=12))


huge = st.sampled_from([2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**40, 2**63 - 1, 2**63, 2**64 + 1])
sizes = st.integers(-3, 24) | huge | st.sampled_from([-(2**31), -(2**63)])
as_numpy_int = st.sampled_from([int, np.int64, np.uint32, np.int32])


def _as_type(value: int, kind):
    if kind is int:
        return value
    info = np.iinfo(kind)
    return kind(value) if info.min <= value <= info.max else value


@st.composite
def image_fields(draw):
    """Header fields and data: usually consistent (so the happy path is explored), often not."""
    encoding = draw(encodings())
    info = ENCODINGS.get(encoding) if isinstance(encoding, str) else None
    consistent = info is not None and draw(st.integers(0, 3)) > 0
    if consistent:
        width, height = draw(st.integers(1, 24)), draw(st.integers(1, 24))
        if info.yuv_order and draw(st.integers(0, 5)):  # mostly the even sizes chroma sharing needs
            width, height = width + width % 2, height + height % 2
        row = width * info.channels * info.bytes_per_channel
        step = row + info.bytes_per_channel * draw(st.integers(0, 3))
        length = step * _buffer_rows(info, height) + draw(st.sampled_from([0, 0, 0, 0, 0, 1, 7, -1, -step]))
    else:
        width, height, step = draw(sizes), draw(sizes), draw(sizes | st.integers(0, 200))
        length = draw(st.integers(0, 4096))
    length = max(0, min(length, 1 << 16))
    payload = (
        draw(st.binary(min_size=length, max_size=length))
        if length < 512
        else bytes(np.random.default_rng(draw(st.integers(0, 2**32 - 1))).integers(0, 256, size=length, dtype=np.uint8))
    )
    container = draw(st.sampled_from(["bytes", "bytearray", "memoryview", "array", "ndarray", "ndarray_strided"]))
    if container == "bytearray":
        data = bytearray(payload)
    elif container == "memoryview":
        data = memoryview(payload)
    elif container == "array":
        data = array.array("B", payload)
    elif container == "ndarray":
        data = np.frombuffer(payload, dtype=np.uint8)
    elif container == "ndarray_strided":
        data = np.repeat(np.frombuffer(payload, dtype=np.uint8), 2)[::2]  # same bytes, non-contiguous
    else:
        data = payload
    kind = draw(as_numpy_int)
    is_bigendian = draw(st.booleans() | st.integers(0, 255))
    return encoding, _as_type(width, kind), _as_type(height, kind), _as_type(step, kind), data, is_bigendian, payload


def _buffer_rows(info, height: int) -> int:
    """Rows of ``step`` bytes the message holds: NV12/NV21 add height / 2 chroma rows after the luma."""
    return height * 3 // 2 if info.layout == "yuv420sp" else height


def reference_image(encoding: str, width: int, height: int, step: int, payload: bytes, big: bool) -> np.ndarray:
    """Byte-by-byte construction from the sensor_msgs/Image definition (slow, obviously right).

    YUV: 4:2:2 is two bytes per pixel (U Y or V Y for UYVY, Y U or Y V for YUYV) and
    comes out as (height, width, 2); NV12/NV21 are the luma rows then the chroma rows,
    each ``width`` bytes of a ``step``-byte row, as one (height * 3 / 2, width) plane.
    """
    info = ENCODINGS[encoding]
    if info.yuv_order:
        assert width % 2 == 0 and (info.layout == "yuv422" or height % 2 == 0), "odd sizes must be rejected"
    rows = _buffer_rows(info, height)
    out = np.empty((rows, width, info.channels), dtype=np.uint16 if info.bytes_per_channel == 2 else np.uint8)
    for r in range(rows):
        for c in range(width):
            for k in range(info.channels):
                o = r * step + (c * info.channels + k) * info.bytes_per_channel
                sample = payload[o : o + info.bytes_per_channel]
                out[r, c, k] = int.from_bytes(sample, "big" if big else "little")
    return out[:, :, 0] if info.channels == 1 else out


# ----------------------------------------------------------------------------- properties


@fuzz(600)
@given(image_fields())
def test_any_image_fields_give_the_reference_array_or_a_typed_error(fields):
    encoding, width, height, step, data, is_bigendian, payload = fields
    try:
        image = image_from_buffer(encoding, width, height, step, data, is_bigendian)
    except Exception as exc:
        assert_documented_error(exc)
        event(f"rejected: {str(exc)[:12]}")
        return
    event(f"accepted: {ENCODINGS[encoding].layout}")
    info = ENCODINGS[encoding]
    w, h, s = int(width), int(height), int(step)
    expected = reference_image(encoding, w, h, s, payload, bool(is_bigendian))
    assert image.shape == expected.shape
    assert image.dtype == expected.dtype and image.dtype.isnative
    np.testing.assert_array_equal(image, expected)
    # accepted only if it fits
    assert len(payload) >= s * _buffer_rows(info, h) and s >= w * info.channels * info.bytes_per_channel


@fuzz(300)
@given(image_fields())
def test_detection_conversions_accept_every_decodable_image(fields):
    """to_gray / to_bgr of whatever image_from_buffer accepted: the detector's input, or a typed error."""
    encoding, width, height, step, data, is_bigendian, _ = fields
    try:
        image = image_from_buffer(encoding, width, height, step, data, is_bigendian)
    except CalibrationError:
        return
    h, w = int(height), int(width)
    info = ENCODINGS[encoding]
    for convert, shape in ((to_gray, (h, w)), (to_bgr, (h, w, 3))):
        try:
            out = convert(image, encoding)
        except Exception as exc:
            assert_documented_error(exc)
            # only OpenCV-style 8UC2 / 16UC2, whose two channels mean nothing known, may refuse
            assert info.layout == "generic" and info.channels == 2, f"{encoding} should convert: {exc}"
            continue
        assert out.shape == shape, f"{convert.__name__}({encoding}) gave {out.shape}"
        assert out.dtype in (np.uint8, np.uint16)


@fuzz(200)
@given(st.sampled_from(sorted(ENCODINGS)), st.integers(1, 16), st.integers(1, 16), st.integers(0, 2**32 - 1))
def test_packing_then_unpacking_gives_the_same_image(encoding, width, height, seed):
    info = ENCODINGS[encoding]
    rng = np.random.default_rng(seed)
    if info.yuv_order:
        width, height = width + width % 2, height + height % 2
    shape = (height, width) if info.channels == 1 else (height, width, info.channels)
    if info.layout == "yuv420sp":
        shape = (height * 3 // 2, width)
    image = rng.integers(0, np.iinfo(info.dtype).max, size=shape, endpoint=True, dtype=info.dtype)
    w, h, step, data = image_to_buffer(image, encoding)
    row = width * info.channels * info.bytes_per_channel
    assert (w, h, step, len(data)) == (width, height, row, step * _buffer_rows(info, height))
    np.testing.assert_array_equal(image_from_buffer(encoding, w, h, step, data, False), image)


def _encoded(extension: str, shape: tuple, dtype, seed: int) -> bytes:
    import cv2

    image = np.random.default_rng(seed).integers(0, np.iinfo(dtype).max, size=shape, endpoint=True, dtype=dtype)
    ok, payload = cv2.imencode(extension, image)
    assert ok
    return payload.tobytes()


#: Valid payloads to damage: 8-bit gray/BGR/BGRA PNG, 16-bit PNG, JPEG.
COMPRESSED = [
    _encoded(".png", (5, 7), np.uint8, 1),
    _encoded(".png", (6, 4, 3), np.uint8, 2),
    _encoded(".png", (3, 5, 4), np.uint8, 3),
    _encoded(".png", (4, 6), np.uint16, 4),
    _encoded(".jpg", (16, 16, 3), np.uint8, 5),
]


@st.composite
def compressed_payloads(draw):
    """A valid PNG/JPEG cut, with bytes replaced or inserted, or arbitrary bytes."""
    if draw(st.integers(0, 4)) == 0:
        return draw(st.binary(max_size=64))
    data = bytearray(draw(st.sampled_from(COMPRESSED)))
    for _ in range(draw(st.integers(0, 3))):
        i = draw(st.integers(0, len(data)))
        kind = draw(st.integers(0, 2))
        if kind == 0:
            del data[i:]
        elif kind == 1 and i < len(data):
            data[i] = draw(st.integers(0, 255))
        else:
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
    return bytes(data)


@fuzz(300)
@given(compressed_payloads(), st.sampled_from(["png", "jpeg", "", "bgr8; jpeg compressed bgr8", "\x00"]))
def test_compressed_payloads_give_a_gray_image_or_a_typed_error(data, format):
    """CompressedImage decoding (node and recordings): a detector input, or a CompressedImageError."""
    from camcal_ros.core.image_encoding import CompressedImageError, compressed_to_gray

    try:
        gray = compressed_to_gray(data, format, eight_bit=False)
    except Exception as exc:
        assert isinstance(exc, CompressedImageError), f"undocumented {type(exc).__name__}: {exc}"
        assert exc.reason in ("data", "decode") and str(exc).strip()
        event(f"rejected: {exc.reason}")
        return
    event("decoded")
    assert gray.ndim == 2 and gray.size > 0 and gray.dtype in (np.uint8, np.uint16)


def test_a_message_truncated_in_transit_is_rejected_not_misread():
    """The classic: a 640x480 mono8 header with the last row missing."""
    data = bytes(640 * 479)
    with pytest.raises(CalibrationError, match="truncated"):
        image_from_buffer("mono8", 640, 480, 640, data)


# ----------------------------------------------------------------------------- the ROS adapter


@fuzz(300)
@given(image_fields())
def test_ros_image_messages_give_an_array_or_a_rejection(fields):
    """``conversions.image_to_numpy`` on a real sensor_msgs/Image: only RejectedMessage escapes.

    rclpy does not range-check fields by default, so a message may carry any
    width/height/step a buggy publisher set.
    """
    sensor_msgs = pytest.importorskip("sensor_msgs.msg", reason="rclpy message packages not installed")
    from camcal_ros.ros import conversions

    encoding, width, height, step, _, is_bigendian, payload = fields
    if not isinstance(encoding, str):
        return
    msg = sensor_msgs.Image()
    try:
        msg.encoding = encoding
        msg.width, msg.height, msg.step = int(width), int(height), int(step)
        msg.is_bigendian = int(is_bigendian)
        msg.data = payload
    except (AssertionError, TypeError, ValueError, OverflowError):
        return  # rclpy refused to build such a message: nothing can receive it
    try:
        image = conversions.image_to_numpy(msg)
    except Exception as exc:
        assert isinstance(exc, conversions.RejectedMessage), f"undocumented {type(exc).__name__}: {exc}"
        assert exc.reason and str(exc).strip()
        return
    assert image.shape[:2] == (_buffer_rows(image_encoding_info(encoding), int(height)), int(width))
    try:
        gray = conversions.image_to_gray(msg, eight_bit=False)  # what the node's worker calls
    except Exception as exc:
        assert_documented_error(exc)  # the node catches the CalibrationError family per frame
        return
    assert gray.shape == (int(height), int(width)) and gray.dtype in (np.uint8, np.uint16)
