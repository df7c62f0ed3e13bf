"""Message conversions: every supported encoding, padded rows, byte order, bad data.

Each message built here also goes through rclpy's real CDR serializer and
back, so the tests prove the messages are what a subscriber receives, not just
Python objects with the right attribute names.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import ros_harness

ros_harness.require_ros()

import cv2  # noqa: E402
from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image  # noqa: E402

from camcal_ros.core.camera_yaml import CameraCalibration  # noqa: E402
from camcal_ros.core.intrinsics import Distortion, Intrinsics  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402


def _roundtrip(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def _padded_message(image: np.ndarray, encoding: str, pad: int, big_endian: bool = False) -> Image:
    """An Image whose rows carry ``pad`` garbage bytes (as drivers with aligned strides send)."""
    rng = np.random.default_rng(7)
    height, width = image.shape[:2]
    sample = image.astype(image.dtype.newbyteorder(">" if big_endian else "<"))
    rows = sample.reshape(height, -1).view(np.uint8).reshape(height, -1)
    padding = rng.integers(0, 256, size=(height, pad), dtype=np.uint8)
    data = np.hstack([rows, padding])
    msg = Image(height=height, width=width, encoding=encoding, is_bigendian=int(big_endian), step=data.shape[1])
    msg.data = data.tobytes()
    return _roundtrip(msg)


RGB_LIKE = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}


@pytest.mark.parametrize("encoding", ["mono8", "mono16", *RGB_LIKE])
def test_numpy_image_roundtrip_is_exact(encoding):
    rng = np.random.default_rng(1)
    dtype = np.uint16 if encoding.endswith("16") else np.uint8
    shape = (23, 37) if encoding.startswith("mono") else (23, 37, RGB_LIKE[encoding])
    image = rng.integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype, endpoint=True)

    msg = _roundtrip(conv.numpy_to_image(image, encoding, frame_id="cam_optical"))

    assert (msg.width, msg.height, msg.encoding, msg.header.frame_id) == (37, 23, encoding, "cam_optical")
    np.testing.assert_array_equal(conv.image_to_numpy(msg), image)


@pytest.mark.parametrize("encoding", ["mono8", "mono16", "rgb8", "bgra8"])
@pytest.mark.parametrize("big_endian", [False, True])
def test_row_padding_and_byte_order_are_honoured(encoding, big_endian):
    rng = np.random.default_rng(2)
    dtype = np.uint16 if encoding.endswith("16") else np.uint8
    channels = {"mono8": 1, "mono16": 1, "rgb8": 3, "bgra8": 4}[encoding]
    shape = (11, 13) if channels == 1 else (11, 13, channels)
    image = rng.integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype, endpoint=True)

    msg = _padded_message(image, encoding, pad=6, big_endian=big_endian)

    assert msg.step > 13 * channels * np.dtype(dtype).itemsize
    np.testing.assert_array_equal(conv.image_to_numpy(msg), image)


def test_mono16_big_endian_values_decode_as_numbers():
    # 0x0102 stored big-endian is bytes 01 02; read as little-endian it would be 0x0201.
    msg = Image(height=1, width=2, encoding="mono16", is_bigendian=1, step=4)
    msg.data = bytes([0x01, 0x02, 0xFF, 0x00])
    np.testing.assert_array_equal(conv.image_to_numpy(_roundtrip(msg)), [[0x0102, 0xFF00]])


def _smooth_bgr(height: int, width: int) -> np.ndarray:
    """A colour image with distinct, slowly varying channels (demosaicing is exact-ish on it)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    b = 40 + 0.5 * u
    g = 120 + 0.3 * v
    r = 200 - 0.4 * u
    return np.clip(np.dstack([b, g, r]), 0, 255).astype(np.uint8)


def _mosaic(bgr: np.ndarray, pattern: str) -> np.ndarray:
    """Sample ``bgr`` through a Bayer filter whose top-left 2x2 block is ``pattern``."""
    channel = {"b": 0, "g": 1, "r": 2}
    out = np.empty(bgr.shape[:2], np.uint8)
    for (dy, dx), colour in zip([(0, 0), (0, 1), (1, 0), (1, 1)], pattern):
        out[dy::2, dx::2] = bgr[dy::2, dx::2, channel[colour]]
    return out


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_is_debayered_to_the_scene_colours(pattern):
    scene = _smooth_bgr(40, 60)
    msg = _padded_message(_mosaic(scene, pattern), f"bayer_{pattern}8", pad=4)

    bgr = conv.image_to_bgr(msg)
    gray = conv.image_to_gray(msg)

    # Interior only: demosaicing borders are extrapolated. On this linear ramp
    # bilinear demosaicing is exact up to rounding, so 3 levels is generous;
    # a swapped R/B (the wrong OpenCV code for the pattern) errs by > 100.
    inner = (slice(4, -4), slice(4, -4))
    assert np.max(np.abs(bgr[inner].astype(int) - scene[inner].astype(int))) <= 3
    expected_gray = cv2.cvtColor(scene, cv2.COLOR_BGR2GRAY)
    assert gray.shape == (40, 60) and gray.dtype == np.uint8
    assert np.max(np.abs(gray[inner].astype(int) - expected_gray[inner].astype(int))) <= 3


def test_colour_and_16bit_images_reach_detection_as_8bit_gray():
    scene = _smooth_bgr(20, 30)
    rgb = conv.numpy_to_image(np.ascontiguousarray(scene[:, :, ::-1]), "rgb8")
    bgr = conv.numpy_to_image(scene, "bgr8")
    np.testing.assert_array_equal(conv.image_to_gray(rgb), cv2.cvtColor(scene, cv2.COLOR_BGR2GRAY))
    np.testing.assert_array_equal(conv.image_to_gray(bgr), cv2.cvtColor(scene, cv2.COLOR_BGR2GRAY))

    mono16 = np.full((5, 7), 0xAB12, np.uint16)
    gray = conv.image_to_gray(conv.numpy_to_image(mono16, "mono16"))
    assert gray.dtype == np.uint8 and np.all(gray == 0xAB)  # high byte, as cv_bridge


def test_bad_images_are_rejected_with_a_reason():
    good = conv.numpy_to_image(np.zeros((4, 6), np.uint8), "mono8")

    short = _roundtrip(good)
    short.data = bytes(4 * 6 - 1)
    zero = Image(height=0, width=6, encoding="mono8", step=6)
    unknown = _roundtrip(good)
    unknown.encoding = "yuv422_yuy2_weird"
    narrow_step = _roundtrip(good)
    narrow_step.step = 5

    cases = {"data": short, "size": zero, "encoding": unknown}
    for reason, msg in cases.items():
        with pytest.raises(conv.RejectedMessage) as info:
            conv.image_to_numpy(msg)
        assert info.value.reason == reason
    with pytest.raises(conv.RejectedMessage, match="step 5"):
        conv.image_to_numpy(narrow_step)
    with pytest.raises(conv.RejectedMessage, match="fewer than step"):
        conv.image_to_gray(short)


@pytest.mark.parametrize("extension", [".png", ".jpg"])
def test_compressed_images_decode_to_gray(extension):
    scene = _smooth_bgr(48, 64)
    ok, payload = cv2.imencode(extension, scene)
    assert ok
    msg = _roundtrip(CompressedImage(format=extension[1:], data=payload.tobytes()))

    gray = conv.compressed_image_to_gray(msg)

    expected = cv2.cvtColor(scene, cv2.COLOR_BGR2GRAY).astype(int)
    tolerance = 0 if extension == ".png" else 4  # JPEG is lossy; a smooth ramp loses little
    assert gray.shape == (48, 64)
    assert np.max(np.abs(gray.astype(int) - expected)) <= tolerance


def test_undecodable_compressed_image_is_rejected():
    with pytest.raises(conv.RejectedMessage) as info:
        conv.compressed_image_to_numpy(CompressedImage(format="jpeg", data=b"\xff\xd8 not a jpeg"))
    assert info.value.reason == "decode"
    with pytest.raises(conv.RejectedMessage) as info:
        conv.compressed_image_to_numpy(CompressedImage(format="jpeg", data=b""))
    assert info.value.reason == "data"


@pytest.mark.parametrize("model, coefficients", [
    ("plumb_bob", (-0.21, 0.034, 1e-4, -2e-4, 0.01)),
    ("rational_polynomial", (-0.3, 0.1, 1e-4, 2e-4, 0.01, 0.02, -0.03, 0.004)),
    ("equidistant", (0.01, -0.002, 3e-4, -1e-5)),
    ("none", ()),
])
def test_camera_info_roundtrip_keeps_every_value(model, coefficients):
    intrinsics = Intrinsics(fx=612.5, fy=611.25, cx=319.75, cy=241.5)
    calibration = CameraCalibration.from_intrinsics(intrinsics, Distortion(model, coefficients), (640, 480), "front")
    stamp = conv.ns_to_stamp(1_700_000_000_123_456_789)

    msg = _roundtrip(conv.calibration_to_camera_info(calibration, "front_optical", stamp))

    # ROS knows no "none": an undistorted camera goes out as plumb_bob with zeros (issue 13)
    published = ("plumb_bob", [0.0] * 5) if model == "none" else (model, list(coefficients))
    assert (msg.width, msg.height, msg.distortion_model, list(msg.d)) == (640, 480, *published)
    assert msg.header.frame_id == "front_optical"
    assert conv.stamp_to_ns(msg.header.stamp) == 1_700_000_000_123_456_789
    assert (msg.binning_x, msg.binning_y) == (0, 0)
    np.testing.assert_array_equal(np.reshape(msg.r, (3, 3)), np.eye(3))
    np.testing.assert_array_equal(np.reshape(msg.p, (3, 4))[:, 3], 0.0)
    back = conv.camera_info_to_calibration(msg, camera_name="front")
    assert back.distortion == Distortion(*published) and np.array_equal(back.K, calibration.K)
    assert back == (calibration if model != "none" else CameraCalibration(
        calibration.image_size, "front", calibration.K, back.distortion, calibration.R, calibration.P))


def test_uncalibrated_camera_info_is_rejected():
    msg = CameraInfo(width=640, height=480)  # what a driver sends before calibration: K = 0
    with pytest.raises(conv.RejectedMessage, match="uncalibrated") as info:
        conv.camera_info_to_calibration(msg)
    assert info.value.reason == "camera_info"


def _random_transform(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    from camcal_ros.core.transforms import quaternion_to_matrix

    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(q)
    T[:3, 3] = rng.uniform(-3, 3, size=3)
    return T


def test_transform_and_pose_messages_roundtrip_to_matrices():
    rng = np.random.default_rng(3)
    for _ in range(50):
        T_world_tracked = _random_transform(rng)
        msg = _roundtrip(conv.matrix_to_transform_stamped(T_world_tracked, "world", "tracked",
                                                          conv.ns_to_stamp(5)))
        assert (msg.header.frame_id, msg.child_frame_id) == ("world", "tracked")
        # float64 on the wire; 1e-12 allows the quaternion round trip's rounding
        np.testing.assert_allclose(conv.transform_to_matrix(msg), T_world_tracked, atol=1e-12)

        pose = PoseStamped()
        pose.header = msg.header
        t, q = msg.transform.translation, msg.transform.rotation
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = t.x, t.y, t.z
        pose.pose.orientation = q
        np.testing.assert_allclose(conv.pose_to_matrix(_roundtrip(pose)), T_world_tracked, atol=1e-12)


def test_nearly_unit_quaternions_are_normalised_and_bad_ones_rejected():
    msg = TransformStamped()
    half = math.sqrt(0.5)
    q = msg.transform.rotation
    q.x, q.y, q.z, q.w = 0.0, 0.0, half * (1 + 2e-7), half  # float32 rounding of a 90 deg yaw
    T = conv.transform_to_matrix(msg)
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)

    q.x, q.y, q.z, q.w = 0.0, 0.0, 0.0, 0.0  # a tracker that lost the body
    with pytest.raises(conv.RejectedMessage) as info:
        conv.transform_to_matrix(msg)
    assert info.value.reason == "quaternion"

    q.x, q.y, q.z, q.w = 0.0, 0.0, 0.0, 1.0
    msg.transform.translation.y = float("nan")
    with pytest.raises(conv.RejectedMessage) as info:
        conv.transform_to_matrix(msg)
    assert info.value.reason == "non_finite"

    pose = PoseStamped()
    pose.pose.orientation.w = 1.0
    pose.pose.position.z = float("inf")
    with pytest.raises(conv.RejectedMessage) as info:
        conv.pose_to_matrix(pose)
    assert info.value.reason == "non_finite"


def test_non_rigid_matrix_is_not_published():
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(conv.InvalidInputError):
        conv.matrix_to_transform_stamped(T, "world", "camera")
