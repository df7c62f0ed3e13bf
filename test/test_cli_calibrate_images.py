"""``camcal calibrate-images`` on real images: the result, the YAML and the JSON report.

Reference values: ../shared/data/opencv_left_right/README.md (OpenCV 5.1 calibrateCamera,
plumb_bob with k3 fixed, and Bouguet's toolbox). The tolerances are the issue's: 0.5 px of
OpenCV's values and 1.0 px of Bouguet's.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from camcal_ros.cli import main
from camcal_ros.core.camera_yaml import CameraCalibration, read_camera_yaml

OPENCV_FIX_K3 = {  # README table: plumb_bob, k3 fixed 0
    "left": {"rms": 0.1985, "fx": 532.993, "fy": 533.150, "cx": 341.762, "cy": 234.096},
    "right": {"rms": 0.211, "fx": 536.938, "fy": 536.528, "cx": 326.872, "cy": 249.247},
}
BOUGUET = {
    "left": {"fx": 533.004, "fy": 533.153, "cx": 341.586, "cy": 234.259},
    "right": {"fx": 536.983, "fy": 536.569, "cx": 326.472, "cy": 249.333},
}


@pytest.mark.parametrize("camera", ["left", "right"])
def test_calibrate_images_matches_opencv_and_bouguet_and_writes_loadable_files(shared_data, tmp_path, camera, capsys):
    out_yaml, out_json = tmp_path / "camera.yaml", tmp_path / "report.json"
    code = main([
        "calibrate-images", str(shared_data / "opencv_left_right" / camera),
        "--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-size", "0.03",
        "--model", "plumb_bob", "--fix", "k3", "--camera-name", f"{camera}_camera",
        "--output", str(out_yaml), "--report", str(out_json),
    ])
    assert code == 0
    printed = capsys.readouterr().out
    assert "RMS reprojection error" in printed and "views used 14" in printed

    report = json.loads(out_json.read_text())
    ref = OPENCV_FIX_K3[camera]
    assert abs(report["rms_px"] - ref["rms"]) < 0.5
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(report[name] - ref[name]) < 0.5, (name, report[name], ref[name])
        assert abs(report[name] - BOUGUET[camera][name]) < 1.0, (name, report[name], BOUGUET[camera][name])
        assert report["std"][name] > 0
    assert report["skew"] == 0.0
    assert report["distortion"]["model"] == "plumb_bob"
    assert report["distortion"]["coefficients"][4] == 0.0  # k3 held fixed
    assert len(report["per_view_rms_px"]) == 14
    assert len(report["views"]["used"]) == 14 and report["views"]["rejected"] == []

    # The YAML loads back into exactly the calibration the result describes.
    loaded = read_camera_yaml(out_yaml)
    assert loaded.camera_name == f"{camera}_camera"
    assert loaded.image_size == (640, 480)
    np.testing.assert_allclose(loaded.K[0, 0], report["fx"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(loaded.distortion.coefficients, report["distortion"]["coefficients"], atol=1e-12)
    assert loaded == read_camera_yaml(out_yaml)  # reading is deterministic
    assert isinstance(loaded, CameraCalibration)


def test_calibrate_images_on_a_folder_without_images_is_a_clear_error(tmp_path, capsys):
    code = main(["calibrate-images", str(tmp_path), "--pattern", "chessboard", "--cols", "9", "--rows", "6",
                 "--square-size", "0.03", "--output", str(tmp_path / "c.yaml")])
    assert code == 1
    assert "no images" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()
