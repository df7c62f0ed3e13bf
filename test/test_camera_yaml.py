"""camera_calibration_parsers YAML: exact round trips, ROS layout, strict errors naming the key."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
import yaml

from camcal_ros.core import fileio
from camcal_ros.core.camera_yaml import (
    CameraCalibration,
    format_camera_yaml,
    new_camera_matrix,
    parse_camera_yaml,
    parse_camera_yaml_with_warnings,
    read_camera_yaml,
    read_camera_yaml_with_warnings,
    sanitize_camera_name,
    write_camera_yaml,
)
from camcal_ros.core.errors import FileFormatError
from camcal_ros.core.intrinsics import DISTORTION_COEFFICIENTS, Distortion, Intrinsics

SIZE = (640, 480)


def _random_calibration(rng, model: str) -> CameraCalibration:
    # Values with full 17-digit mantissas and awkward magnitudes (1e-5, 1e-20) that a
    # "%.6f" writer would mangle or a bare "1e-05" would turn into a YAML string.
    intrinsics = Intrinsics(
        fx=rng.uniform(400, 900),
        fy=rng.uniform(400, 900),
        cx=rng.uniform(300, 340),
        cy=rng.uniform(220, 260),
        skew=rng.uniform(-1e-3, 1e-3),
    )
    n = len(DISTORTION_COEFFICIENTS[model])
    scales = np.array([0.3, 0.1, 1e-3, 1e-5, 1e-20, 1e-2, 1e-3, 1e-4])[:n]
    distortion = Distortion(model, tuple(rng.normal(size=n) * scales))
    R = cv2.Rodrigues(rng.normal(size=3) * 0.05)[0]
    P = np.hstack([intrinsics.K * rng.uniform(0.9, 1.0), rng.normal(size=(3, 1))])
    P[2] = [0.0, 0.0, 1.0, 0.0]
    return CameraCalibration(SIZE, "narrow_stereo", intrinsics.K, distortion, R, P)


@pytest.mark.parametrize("model", sorted(DISTORTION_COEFFICIENTS))
def test_write_read_round_trip_is_exact(tmp_path, model):
    rng = np.random.default_rng(7)
    for trial in range(5):
        calib = _random_calibration(rng, model)
        if model == "none":  # written as plumb_bob with zeros (test_no_distortion_is_written_as_plumb_bob_with_zeros)
            calib = CameraCalibration(
                SIZE, calib.camera_name, calib.K, Distortion("plumb_bob", (0.0,) * 5), calib.R, calib.P
            )
        path = tmp_path / f"{model}_{trial}.yaml"
        write_camera_yaml(path, calib)
        back, warnings = read_camera_yaml_with_warnings(path)
        assert back == calib and warnings == []  # bit-identical floats, not approximately equal
        np.testing.assert_array_equal(back.K, calib.K)
        assert back.distortion.coefficients == calib.distortion.coefficients


def test_layout_is_camera_calibration_parsers():
    calib = _random_calibration(np.random.default_rng(1), "plumb_bob")
    text = format_camera_yaml(calib)
    doc = yaml.safe_load(text)
    assert list(doc) == [
        "image_width",
        "image_height",
        "camera_name",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
    ]
    assert doc["camera_matrix"]["rows"] == 3 and doc["camera_matrix"]["cols"] == 3
    assert doc["distortion_coefficients"]["rows"] == 1 and doc["distortion_coefficients"]["cols"] == 5
    assert doc["projection_matrix"]["cols"] == 4
    # every number must load as a float (PyYAML needs "1.0e-05", not "1e-05")
    for key in ("camera_matrix", "distortion_coefficients", "rectification_matrix", "projection_matrix"):
        assert all(isinstance(v, float) for v in doc[key]["data"]), key


def test_reads_file_as_ros_camera_calibration_writes_it():
    # Integers where ROS' writer prints them, and an extra key camera_info_manager ignores.
    text = """image_width: 1280
image_height: 720
camera_name: head_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [903.61, 0, 640.2, 0, 904.05, 360.8, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0812, 0.0723, 0.00031, -0.00042, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [890.1, 0, 641.0, 0, 0, 892.3, 361.2, 0, 0, 0, 1, 0]
binning_x: 1
"""
    calib = parse_camera_yaml(text)
    assert calib.image_size == (1280, 720)
    assert calib.camera_name == "head_camera"
    assert calib.intrinsics.fx == 903.61 and calib.intrinsics.cy == 360.8
    assert calib.distortion.model == "plumb_bob"
    assert calib.distortion.coefficients == (-0.0812, 0.0723, 0.00031, -0.00042, 0.0)
    np.testing.assert_array_equal(calib.R, np.eye(3))


def test_camera_name_is_sanitised_for_camera_info_manager():
    assert sanitize_camera_name("/stereo/left-cam.1") == "_stereo_left_cam_1"
    assert sanitize_camera_name("") == "camera"
    assert sanitize_camera_name("ok_Name_42") == "ok_Name_42"
    calib = CameraCalibration.from_intrinsics(Intrinsics(500, 500, 320, 240), Distortion("none"), SIZE, "my cam!")
    assert calib.camera_name == "my_cam_"


@pytest.mark.parametrize("name", ["123", "yes", "null", "1_000", "true"])
def test_names_yaml_would_misread_survive(name):
    calib = CameraCalibration.from_intrinsics(Intrinsics(500, 500, 320, 240), Distortion("none"), SIZE, name)
    assert parse_camera_yaml(format_camera_yaml(calib)).camera_name == name


def test_projection_is_new_camera_matrix_of_undistorted_image():
    # Mono ROS convention: P = [K' | 0] with K' from getOptimalNewCameraMatrix, alpha 0:
    # the rectified image then has no invalid (black) pixels along its border.
    intrinsics = Intrinsics(600.0, 602.0, 321.0, 239.0)
    distortion = Distortion("plumb_bob", (-0.3, 0.1, 0.001, -0.0005, 0.0))
    calib = CameraCalibration.from_intrinsics(intrinsics, distortion, SIZE)
    np.testing.assert_array_equal(calib.P[:, 3], 0.0)
    np.testing.assert_array_equal(calib.R, np.eye(3))
    expected, _ = cv2.getOptimalNewCameraMatrix(intrinsics.K, distortion.as_array(), SIZE, 0.0, SIZE)
    np.testing.assert_allclose(calib.P[:, :3], expected, rtol=1e-12)

    map_x, map_y = cv2.initUndistortRectifyMap(
        intrinsics.K, distortion.as_array(), np.eye(3), calib.P[:, :3], SIZE, cv2.CV_32FC1
    )
    border = (
        np.concatenate([map_x[0], map_x[-1], map_x[:, 0], map_x[:, -1]]),
        np.concatenate([map_y[0], map_y[-1], map_y[:, 0], map_y[:, -1]]),
    )
    # 1 px slack: cv2 finds the inscribed rectangle on a coarse grid of the image
    assert border[0].min() >= -1.0 and border[0].max() <= SIZE[0]
    assert border[1].min() >= -1.0 and border[1].max() <= SIZE[1]


def test_fisheye_projection_uses_fisheye_estimate():
    intrinsics = Intrinsics(300.0, 300.0, 320.0, 240.0)
    distortion = Distortion("equidistant", (0.05, -0.01, 0.002, -0.0003))
    calib = CameraCalibration.from_intrinsics(intrinsics, distortion, SIZE)
    expected = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
        intrinsics.K, distortion.as_array().reshape(4, 1), SIZE, np.eye(3), balance=0.0
    )
    np.testing.assert_allclose(calib.P[:, :3], expected, rtol=1e-12)


def test_no_distortion_keeps_K_exactly():
    intrinsics = Intrinsics(500.5, 501.25, 319.5, 239.5)
    np.testing.assert_array_equal(new_camera_matrix(intrinsics, Distortion("none"), SIZE), intrinsics.K)


def test_failed_write_keeps_previous_yaml(tmp_path, monkeypatch):
    path = tmp_path / "camera.yaml"
    old = _random_calibration(np.random.default_rng(3), "plumb_bob")
    write_camera_yaml(path, old)

    def fail(fd, payload):
        os.write(fd, payload[:40])
        raise OSError("disk full")

    monkeypatch.setattr(fileio, "_write_all", fail)
    with pytest.raises(OSError):
        write_camera_yaml(path, _random_calibration(np.random.default_rng(4), "plumb_bob"))
    assert read_camera_yaml(path) == old


# ----------------------------------------------------------------------------- malformed files

GOOD = format_camera_yaml(
    CameraCalibration.from_intrinsics(
        Intrinsics(600.0, 600.0, 320.0, 240.0), Distortion("plumb_bob", (-0.1, 0.01, 0.0, 0.0, 0.0)), SIZE, "cam"
    )
)


def _edit(mutate) -> str:
    doc = yaml.safe_load(GOOD)
    mutate(doc)
    return yaml.safe_dump(doc)


@pytest.mark.parametrize(
    "text, key",
    [
        (_edit(lambda d: d.pop("image_width")), "image_width"),
        (_edit(lambda d: d.update(image_height=-480)), "image_height"),
        (_edit(lambda d: d.update(image_width=True)), "image_width"),
        (_edit(lambda d: d.pop("camera_matrix")), "camera_matrix"),
        (_edit(lambda d: d["camera_matrix"].update(rows=2)), "camera_matrix"),
        (_edit(lambda d: d["camera_matrix"].pop("data")), "camera_matrix"),
        (_edit(lambda d: d["camera_matrix"].update(data=[1.0] * 8)), "camera_matrix.data"),
        (_edit(lambda d: d["camera_matrix"]["data"].__setitem__(0, "six hundred")), "camera_matrix.data[0]"),
        (_edit(lambda d: d["camera_matrix"]["data"].__setitem__(2, float("nan"))), "camera_matrix.data[2]"),
        (_edit(lambda d: d["camera_matrix"]["data"].__setitem__(8, 0.0)), "camera_matrix"),
        (_edit(lambda d: d["camera_matrix"]["data"].__setitem__(0, 0.0)), "camera_matrix"),
        (
            _edit(lambda d: d.pop("distortion_model") and d["distortion_coefficients"].update(cols=8, data=[0.1] * 8)),
            "do not fit plumb_bob",
        ),
        (_edit(lambda d: d.update(distortion_model="fisheye")), "distortion_model"),
        (
            _edit(lambda d: d["distortion_coefficients"].update(rows=1, cols=7, data=[0.1] * 7)),
            "distortion_coefficients",
        ),
        (_edit(lambda d: d["distortion_coefficients"]["data"].__setitem__(1, True)), "distortion_coefficients.data[1]"),
        (_edit(lambda d: d["rectification_matrix"].update(data=[2.0, 0, 0, 0, 1, 0, 0, 0, 1])), "rectification_matrix"),
        (_edit(lambda d: d.pop("projection_matrix")), "projection_matrix"),
        (_edit(lambda d: d["projection_matrix"]["data"].__setitem__(11, 1.0)), "projection_matrix"),
        (_edit(lambda d: d.update(camera_name=["a", "b"])), "camera_name"),
        ("- just\n- a list\n", "mapping"),
        ("image_width: [unclosed\n", "not valid YAML"),
        ("", "mapping"),
    ],
)
def test_malformed_files_name_the_key(text, key):
    with pytest.raises(FileFormatError) as info:
        parse_camera_yaml(text, source="bad.yaml")
    message = str(info.value)
    assert key in message
    assert message.startswith("bad.yaml")


def test_no_distortion_is_written_as_plumb_bob_with_zeros():
    """image_geometry and camera_calibration_parsers know no 'none': an undistorted camera is plumb_bob, D = 0."""
    calib = CameraCalibration.from_intrinsics(Intrinsics(500, 501, 320, 240), Distortion("none"), SIZE, "cam")
    doc = yaml.safe_load(format_camera_yaml(calib))
    assert doc["distortion_model"] == "plumb_bob"
    assert doc["distortion_coefficients"] == {"rows": 1, "cols": 5, "data": [0.0] * 5}
    np.testing.assert_array_equal(calib.P[:, :3], calib.K)  # nothing to undistort: K' = K
    back = parse_camera_yaml(format_camera_yaml(calib))
    assert back.distortion == Distortion("plumb_bob", (0.0,) * 5)
    np.testing.assert_array_equal(back.K, calib.K)
    np.testing.assert_array_equal(back.P, calib.P)


def test_missing_distortion_model_is_plumb_bob_with_a_warning():
    """Files of old tools lack distortion_model; camera_calibration_parsers assumes plumb_bob."""
    text = _edit(lambda d: d.pop("distortion_model"))
    calib, warnings = parse_camera_yaml_with_warnings(text, source="old.yaml")
    assert calib.distortion == Distortion("plumb_bob", (-0.1, 0.01, 0.0, 0.0, 0.0))
    assert len(warnings) == 1 and warnings[0].startswith("old.yaml: no 'distortion_model'; read as plumb_bob")
    assert parse_camera_yaml(text) == calib  # the plain reader accepts it too


def test_binning_and_roi_are_ignored_with_a_warning():
    full = {"x_offset": 0, "y_offset": 0, "width": 0, "height": 0, "do_rectify": False}
    harmless = _edit(lambda d: d.update(binning_x=0, binning_y=1, roi=full))
    assert parse_camera_yaml_with_warnings(harmless)[1] == []  # full resolution, as camera_info_manager loads
    binned = _edit(lambda d: d.update(binning_x=2, binning_y=2))
    calib, warnings = parse_camera_yaml_with_warnings(binned, source="b.yaml")
    assert [w.split("'")[1] for w in warnings] == ["binning_x", "binning_y"]
    assert "is ignored" in warnings[0] and calib == parse_camera_yaml(GOOD)
    cropped = _edit(lambda d: d.update(roi={**full, "x_offset": 10, "width": 320, "height": 240}))
    (warning,) = parse_camera_yaml_with_warnings(cropped, source="r.yaml")[1]
    assert warning.startswith("r.yaml: 'roi'") and "full image" in warning


def test_read_reports_path(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("image_width: 640\n")
    with pytest.raises(FileFormatError, match="broken.yaml.*image_height"):
        read_camera_yaml(path)


def test_yaml_tags_cannot_run_code():
    with pytest.raises(FileFormatError):
        parse_camera_yaml("!!python/object/apply:os.system ['true']\n")
