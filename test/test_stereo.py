"""Stereo pairs: rectification, and the shared left/right set calibrated as a rig.

Real images: ``../shared/data/opencv_left_right`` (Bouguet's stereo example,
README there: his joint stereo result T = (-99.80, 1.12, 0.05) mm, in OpenCV's
convention ``p_right = R p_left + T``, i.e. the translation of ``T_right_left``).
Model plumb_bob with k3 fixed, as Bouguet and the per-camera tests.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from camcal_ros.cli import main
from camcal_ros.core import detect, target_from_config
from camcal_ros.core.camera_yaml import read_camera_yaml
from camcal_ros.core.errors import ConfigurationError, InvalidInputError
from camcal_ros.core.intrinsics import Distortion
from camcal_ros.core.rig import calibrate_rig_planar
from camcal_ros.core.stereo import rectified_row_errors, rectify_points, stereo_rectify
from camcal_ros.core.transforms import invert_transform, make_transform, rodrigues_to_matrix
from camcal_ros.sim import rig as simrig

BOUGUET_T_MM = np.array([-99.80, 1.12, 0.05])
TARGET = {"pattern": "chessboard", "cols": 9, "rows": 6, "square_size": 0.03}
TARGET_ARGS = ["--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-size", "0.03"]


@pytest.fixture(scope="module")
def real_corners(shared_data):
    """``[camera][view]`` corners of the 14 left/right pairs (the CLI's detector)."""
    target = target_from_config(TARGET)
    obj: list[list] = [[], []]
    img: list[list] = [[], []]
    for i in range(1, 15):
        for k, side in enumerate(("left", "right")):
            det = detect(cv2.imread(str(shared_data / "opencv_left_right" / side / f"{side}{i:02d}.jpg")), target)
            obj[k].append(det.object_points if det is not None else None)
            img[k].append(det.image_points if det is not None else None)
    return obj, img


@pytest.fixture(scope="module")
def real_rig(real_corners):
    obj, img = real_corners
    return calibrate_rig_planar(obj, img, (640, 480), camera_names=("left", "right"), fix="k3")


def _opencv_stereo(obj, img):
    """cv2.stereoCalibrate on the same corners: per-camera calibrateCamera, then
    the joint refinement of everything (CALIB_USE_INTRINSIC_GUESS), k3 fixed."""
    both = [i for i in range(len(obj[0])) if obj[0][i] is not None and obj[1][i] is not None]
    pts = [obj[0][i].astype(np.float32) for i in both]
    I0 = [img[0][i].astype(np.float32) for i in both]
    I1 = [img[1][i].astype(np.float32) for i in both]
    _, K0, D0, _, _ = cv2.calibrateCamera(pts, I0, (640, 480), None, None, flags=cv2.CALIB_FIX_K3)
    _, K1, D1, _, _ = cv2.calibrateCamera(pts, I1, (640, 480), None, None, flags=cv2.CALIB_FIX_K3)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    out = cv2.stereoCalibrate(
        pts,
        I0,
        I1,
        K0,
        D0,
        K1,
        D1,
        (640, 480),
        flags=cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3,
        criteria=criteria,
    )
    return out[0], out[5], out[6].ravel()  # rms, R, T (metres: square size in metres)


def test_real_pair_baseline_agrees_with_opencv_stereo_calibrate_and_bouguet(real_corners, real_rig):
    obj, img = real_corners
    rms_cv, R_cv, T_cv = _opencv_stereo(obj, img)
    T_right_left = invert_transform(real_rig.T_cam0_camk[1])
    # the bound: 0.3 mm on the baseline; per component too
    assert abs(real_rig.baseline_m() - np.linalg.norm(T_cv)) < 0.3e-3
    assert np.all(np.abs(T_right_left[:3, 3] - T_cv) < 0.3e-3)
    angle = np.degrees(np.arccos(np.clip((np.trace(T_right_left[:3, :3] @ R_cv.T) - 1) / 2, -1, 1)))
    assert angle < 0.05
    assert real_rig.rms_px == pytest.approx(rms_cv, abs=0.005)  # same corners, same model: same optimum
    # Bouguet's toolbox on its own corners: within 3 sigma (the larger of formal and jackknife)
    std = real_rig.relative_std[1]
    cv = real_rig.cross_validated_std[1]
    sigma_mm = np.maximum(std.translation_mm, cv.translation_mm)
    assert np.all(np.abs(1e3 * T_right_left[:3, 3] - BOUGUET_T_MM) < 3 * sigma_mm + 0.005)
    assert 0 < std.baseline_mm < 0.2 and 0 < cv.baseline_mm < 0.5


def test_real_pair_rectified_rows_agree(real_corners, real_rig):
    obj, img = real_corners
    left, right = real_rig.cameras
    rect = stereo_rectify(
        left.intrinsics, left.distortion, right.intrinsics, right.distortion, (640, 480), real_rig.T_cam0_camk[1]
    )
    rows = rectified_row_errors(rect, left.intrinsics, left.distortion, right.intrinsics, right.distortion, obj, img)
    assert len(rows) == 14 * 54
    assert np.sqrt(np.mean(rows**2)) <= 0.3
    assert rect.P1[0, 3] == pytest.approx(-rect.P1[0, 0] * rect.baseline_m, rel=1e-9)
    assert rect.baseline_m == pytest.approx(real_rig.baseline_m(), rel=1e-12)


def test_rectification_of_an_exact_synthetic_pair_puts_every_point_on_its_row():
    """Noise-free corners through the true cameras: rows agree to 1e-6 px, the
    rectified cameras share K', and the disparity gives the depth back via Q."""
    rng = np.random.default_rng(7)
    scene = simrig.stereo_rig(toe_in_deg=3.0)
    views = simrig.planar_observations(scene, 4, rng, noise_px=0.0)
    c0, c1 = scene.cameras
    for alpha in (0.0, 1.0):
        rect = stereo_rectify(
            c0.intrinsics, c0.distortion, c1.intrinsics, c1.distortion, (640, 480), scene.T_cam0_camk(1), alpha
        )
        rows = rectified_row_errors(
            rect, c0.intrinsics, c0.distortion, c1.intrinsics, c1.distortion, views.object_points, views.image_points
        )
        assert np.abs(rows).max() < 1e-6
        np.testing.assert_allclose(rect.P0[:, :3], rect.P1[:, :3], atol=1e-9)
        for R in (rect.R0, rect.R1):
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    # depth from disparity (alpha 1 leaves the last rect): Z = f' B / d
    p_cam0 = views.T_cam0_target[0] @ np.append(scene.target.object_points[0], 1.0)
    u0 = rectify_points(views.image_points[0][0][:1], c0.intrinsics, c0.distortion, rect.R0, rect.P0)[0]
    u1 = rectify_points(views.image_points[1][0][:1], c1.intrinsics, c1.distortion, rect.R1, rect.P1)[0]
    X = rect.Q @ np.array([u0[0], u0[1], u0[0] - u1[0], 1.0])
    depth_rectified = (rect.R0 @ p_cam0[:3])[2]
    assert X[2] / X[3] == pytest.approx(depth_rectified, rel=1e-6)


def test_rectification_refuses_what_it_cannot_rectify():
    scene = simrig.stereo_rig()
    c0, c1 = scene.cameras
    with pytest.raises(InvalidInputError, match="zero baseline"):
        stereo_rectify(c0.intrinsics, c0.distortion, c1.intrinsics, c1.distortion, (640, 480), np.eye(4))
    with pytest.raises(InvalidInputError, match="alpha"):
        stereo_rectify(
            c0.intrinsics, c0.distortion, c1.intrinsics, c1.distortion, (640, 480), scene.T_cam0_camk(1), 1.5
        )
    fisheye = Distortion("equidistant", (0.01, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigurationError, match="fisheye"):
        stereo_rectify(c0.intrinsics, fisheye, c1.intrinsics, c1.distortion, (640, 480), scene.T_cam0_camk(1))


def test_fisheye_pair_rectifies_too():
    scene = simrig.stereo_rig()
    c0, c1 = scene.cameras
    fisheye = Distortion("equidistant", (0.02, -0.005, 0.0, 0.0))
    T = make_transform(rodrigues_to_matrix([0.0, 0.02, 0.0]), [0.12, 0.0, 0.0])
    rect = stereo_rectify(c0.intrinsics, fisheye, c1.intrinsics, fisheye, (640, 480), T, alpha=0.0)
    assert rect.P1[0, 3] == pytest.approx(-rect.P1[0, 0] * 0.12, rel=1e-6)


@pytest.mark.parametrize("command", ["calibrate-images", "calibrate-rig"])
def test_calibrate_rig_cli_writes_a_stereo_pair_stereo_image_proc_can_use(
    shared_data, real_corners, tmp_path, capsys, command
):
    """The done-when check through the command line (``calibrate-images DIR DIR``, issue 14's
    name, and its alias ``calibrate-rig``): baseline within 0.3 mm of cv2.stereoCalibrate on
    the same images, rectified rows <= 0.3 px RMS, and YAMLs whose P_right[0, 3] = -f' B."""
    root = shared_data / "opencv_left_right"
    out, report_path = tmp_path / "out", tmp_path / "rig.json"
    code = main(
        [command, str(root / "left"), str(root / "right"), *TARGET_ARGS, "--fix", "k3"]
        + ["--camera-names", "stereo_left,stereo_right", "--output-dir", str(out), "--report", str(report_path)]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "paired by number" in printed and "rectified rows agree" in printed
    report = json.loads(report_path.read_text())
    assert report["pairing"]["rule"] == "number"
    assert report["pairing"]["views"][0] == ["left01.jpg", "right01.jpg"]
    (transform,) = report["transforms"]
    assert transform["name"] == "T_stereo_left_stereo_right"
    assert transform["std"]["baseline_mm"] > 0 and transform["cross_validated_std"]["baseline_mm"] > 0
    _, _, T_cv = _opencv_stereo(*real_corners)
    assert abs(transform["baseline_mm"] - 1e3 * np.linalg.norm(T_cv)) < 0.3
    assert report["stereo"]["rectified_row_rms_px"] <= 0.3
    left, right = read_camera_yaml(out / "stereo_left.yaml"), read_camera_yaml(out / "stereo_right.yaml")
    B = report["stereo"]["baseline_m"]
    assert right.P[0, 3] == pytest.approx(-right.P[0, 0] * B, rel=1e-12)
    assert left.P[0, 3] == 0.0
    np.testing.assert_allclose(right.R, np.array(report["stereo"]["R"]["stereo_right"]), atol=0)
    np.testing.assert_allclose(left.K[0, 0], report["cameras"]["stereo_left"]["intrinsics"]["fx"], atol=1e-9)


def test_calibrate_rig_cli_gate_refuses_an_uncertain_baseline_and_writes_no_yaml(shared_data, tmp_path, capsys):
    root = shared_data / "opencv_left_right"
    out, report_path = tmp_path / "out", tmp_path / "rig.json"
    code = main(
        ["calibrate-rig", str(root / "left"), str(root / "right"), *TARGET_ARGS]
        + ["--output-dir", str(out), "--report", str(report_path), "--max-baseline-std-mm", "0.001"]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert "gates.max_baseline_std_mm" in err and "Nothing written" in err
    # as a single camera's gates: nothing written, neither the YAMLs nor the report
    assert not report_path.exists() and not out.exists()


@pytest.fixture(scope="module")
def opencv_corners(shared_data):
    """``[camera][view]`` corners by OpenCV's own detector: ``findChessboardCorners`` refined
    by ``cornerSubPix`` with a 5 px half-window (the set's README: the default 11 px pulls
    corners off on these small boards), in OpenCV's row-major order."""
    square = TARGET["square_size"]
    grid = np.zeros((54, 3))
    grid[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * square
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    obj: list[list] = [[], []]
    img: list[list] = [[], []]
    for i in range(1, 15):
        for k, side in enumerate(("left", "right")):
            gray = cv2.imread(
                str(shared_data / "opencv_left_right" / side / f"{side}{i:02d}.jpg"), cv2.IMREAD_GRAYSCALE
            )
            found, corners = cv2.findChessboardCorners(gray, (9, 6))
            if found:
                corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
            obj[k].append(grid.copy() if found else None)
            img[k].append(corners.reshape(-1, 2).astype(float) if found else None)
    return obj, img


def test_on_opencvs_own_corners_the_baseline_agrees_with_stereo_calibrate(opencv_corners):
    """The same check as above on corners neither side of the comparison chose: OpenCV's
    detector, OpenCV's and our joint solve on them agree within the issue's 0.3 mm
    (and the rotation within 0.05 deg), and our baseline matches Bouguet's within 3 sigma."""
    obj, img = opencv_corners
    both = sum(o0 is not None and o1 is not None for o0, o1 in zip(*obj))
    assert both >= 12  # OpenCV finds the board in (nearly) every pair
    ours = calibrate_rig_planar(obj, img, (640, 480), camera_names=("left", "right"), fix="k3")
    _, R_cv, T_cv = _opencv_stereo(obj, img)
    T_right_left = invert_transform(ours.T_cam0_camk[1])
    assert abs(ours.baseline_m() - np.linalg.norm(T_cv)) < 0.3e-3
    assert np.all(np.abs(T_right_left[:3, 3] - T_cv) < 0.3e-3)
    angle = np.degrees(np.arccos(np.clip((np.trace(T_right_left[:3, :3] @ R_cv.T) - 1) / 2, -1, 1)))
    assert angle < 0.05
    sigma_mm = np.maximum(ours.relative_std[1].translation_mm, ours.cross_validated_std[1].translation_mm)
    assert np.all(np.abs(1e3 * T_right_left[:3, 3] - BOUGUET_T_MM) < 3 * sigma_mm + 0.005)


def test_opencv_undistort_rectify_with_our_R_and_P_puts_corners_on_one_row(real_corners, real_rig, tmp_path):
    """What stereo_image_proc does with the YAMLs: ``cv2.undistortPoints(corners, K, D, R=R_i,
    P=P_i)`` with our K, D and stereo rectification R_i, P_i (read back from the written
    camera_calibration_parsers files). Every corner seen by both cameras lands on the same
    rectified row, to <= 0.3 px RMS, as our own rectify_points says."""
    from camcal_ros.core.camera_yaml import CameraCalibration, write_camera_yaml

    obj, img = real_corners
    left, right = real_rig.cameras
    rect = stereo_rectify(
        left.intrinsics, left.distortion, right.intrinsics, right.distortion, (640, 480), real_rig.T_cam0_camk[1]
    )
    files = []
    for name, cam, R, P in (("left", left, rect.R0, rect.P0), ("right", right, rect.R1, rect.P1)):
        path = tmp_path / f"{name}.yaml"
        write_camera_yaml(path, CameraCalibration((640, 480), name, cam.intrinsics.K, cam.distortion, R, P))
        files.append(read_camera_yaml(path))
    rows = []
    for o0, i0, o1, i1 in zip(obj[0], img[0], obj[1], img[1]):
        if o0 is None or o1 is None:
            continue
        np.testing.assert_allclose(o0, o1)  # the detector orders both views alike (checked, not assumed)
        v = [
            cv2.undistortPoints(
                np.asarray(uv, np.float64).reshape(-1, 1, 2), f.K, f.distortion.as_array(), R=f.R, P=f.P
            ).reshape(-1, 2)
            for uv, f in zip((i0, i1), files)
        ]
        rows.append(v[0][:, 1] - v[1][:, 1])
    rows = np.concatenate(rows)
    assert len(rows) == 14 * 54
    assert np.sqrt(np.mean(rows**2)) <= 0.3
    ours = rectified_row_errors(rect, left.intrinsics, left.distortion, right.intrinsics, right.distortion, obj, img)
    assert np.sqrt(np.mean(ours**2)) == pytest.approx(np.sqrt(np.mean(rows**2)), abs=0.01)
