"""calibrate_planar: real images, synthetic truth, OpenCV and the seed's LM.

Tolerances
----------
* Real images: the OpenCV reference run used the same corner refinement
  (cornerSubPix half-window 5); its corners came from findChessboardCornersSB for
  12 of 14 views and from the classic detector here, which moves corners by a few
  hundredths of a pixel, so the intrinsics agree to well within the requested
  0.5 px and the RMS to 0.005 px. Bouguet's toolbox is a different optimiser on
  its own corners: 1 px (about 2 standard deviations of fx here).
* Agreement with cv2.calibrateCamera on identical input: both solve the same
  least-squares problem, run to convergence; the minimum is unique, so the
  parameters agree to 1e-6 relative (measured: 5e-9 or better).
* Synthetic truth: 4 reported standard deviations (a false failure has
  probability < 1e-4 per parameter) and the RMS within 5 % of its expectation.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from calibration_scenes import (
    D_TRUE,
    IMAGE_SIZE,
    chessboard,
    observe,
    planar_scene,
    random_poses,
)

from camcal_ros.core import (
    CalibrationResult,
    ConfigurationError,
    DegenerateGeometryError,
    Distortion,
    InsufficientDataError,
    Intrinsics,
    InvalidInputError,
    calibrate_planar,
    levenberg_marquardt,
    project_points,
    rodrigues_to_matrix,
)

# Bouguet's Camera Calibration Toolbox, each camera on its own, k3 not estimated
# (README of the opencv_left_right data set).
BOUGUET = {
    "left": dict(fx=533.004, fy=533.153, cx=341.586, cy=234.259),
    "right": dict(fx=536.983, fy=536.569, cx=326.472, cy=249.333),
}
PATTERN = (9, 6)
SQUARE_M = 0.030


def expected_rms(noise_px, n_points, n_params):
    """E[RMS per 2-D point] of a least-squares fit with Gaussian noise."""
    return noise_px * math.sqrt(2.0 * (1.0 - n_params / (2.0 * n_points)))


# --------------------------------------------------------------------------- real images


def opencv_corners(folder):
    """Corners as the reference run refined them (opencv_reference.json, corner_refinement)."""
    object_points, image_points = [], []
    obj = np.zeros((PATTERN[0] * PATTERN[1], 3))
    obj[:, :2] = np.mgrid[0 : PATTERN[0], 0 : PATTERN[1]].T.reshape(-1, 2) * SQUARE_M
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    for path in sorted(folder.glob("*.jpg")):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(
            gray, PATTERN, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        assert found, path.name
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
        object_points.append(obj)
        image_points.append(corners.reshape(-1, 2).astype(float))
    return object_points, image_points


@pytest.mark.parametrize("side", ["left", "right"])
def test_real_images_match_opencv_and_bouguet(shared_data, side):
    data = shared_data / "opencv_left_right"
    reference = json.loads((data / "opencv_reference.json").read_text())[side]["calibrations"]["plumb_bob_fix_k3"]
    object_points, image_points = opencv_corners(data / side)
    result = calibrate_planar(object_points, image_points, (640, 480), fix="k3")
    assert result.success, result.message
    assert len(result.views_used) == 14
    assert result.rms_px == pytest.approx(reference["rms"], abs=0.005)
    values = dict(zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()))
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(values[name] - reference[name]) < 0.5, name
        assert abs(values[name] - BOUGUET[side][name]) < 1.0, name
    np.testing.assert_allclose(result.distortion.coefficients[:2], [reference["k1"], reference["k2"]], atol=0.003)
    assert result.distortion.coefficients[4] == 0.0
    # the per-view RMS of the reference, view by view (same images, same order)
    np.testing.assert_allclose(result.per_view_rms_px, reference["per_view_rms"], atol=0.01)


def test_real_images_board_warp_matches_mrcal(shared_data):
    """mrcal 2.2 (LENSMODEL_OPENCV5 with its board-warp term) on the same corners,
    left camera (README): fx 533.303, fy 533.501, cx 341.885, cy 234.137 and an RMS
    of 0.134 px per coordinate. Same model, same warp definition, same minimum;
    the values are given to 3 decimals and mrcal adds a weak regularisation, so
    0.05 px."""
    object_points, image_points = opencv_corners(shared_data / "opencv_left_right" / "left")
    result = calibrate_planar(object_points, image_points, (640, 480), estimate_board_warp=True)
    mrcal = dict(fx=533.303, fy=533.501, cx=341.885, cy=234.137)
    for name, value in zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()):
        assert abs(value - mrcal[name]) < 0.05, name
    assert result.rms_px_per_coordinate == pytest.approx(0.134, abs=0.001)
    flat = calibrate_planar(object_points, image_points, (640, 480))
    assert result.rms_px < flat.rms_px


@pytest.mark.parametrize("side", ["left", "right"])
def test_real_images_through_the_detector(shared_data, side):
    detection = pytest.importorskip("camcal_ros.core.detection")
    from camcal_ros.core import Chessboard

    board = Chessboard(*PATTERN, SQUARE_M)
    object_points, image_points = [], []
    for path in sorted((shared_data / "opencv_left_right" / side).glob("*.jpg")):
        found = detection.detect(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), board)
        assert found is not None, path.name
        object_points.append(found.object_points)
        image_points.append(found.image_points)
    result = calibrate_planar(object_points, image_points, (640, 480), fix="k3")
    # the detector refines corners differently from the reference run, so compare
    # with OpenCV on the very same corners, and with Bouguet as an outside check
    rms, K, D, _, _ = cv2.calibrateCamera(
        [o.astype(np.float32) for o in object_points], [i.astype(np.float32) for i in image_points],
        (640, 480), None, None, flags=cv2.CALIB_FIX_K3,
    )
    assert result.rms_px == pytest.approx(rms, abs=1e-4)
    np.testing.assert_allclose(result.intrinsics.K, K, atol=1e-3)
    for name, value in zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()):
        assert abs(value - BOUGUET[side][name]) < 1.0, name


# --------------------------------------------------------------------------- synthetic truth


def test_recovers_the_true_camera():
    rng = np.random.default_rng(10)
    O, I, poses = planar_scene(rng, 20)
    result = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    assert result.success and result.mode == "planar"
    truth = dict(fx=800.0, fy=795.0, cx=330.0, cy=245.0, k1=-0.25, k2=0.09, p1=0.001, p2=-0.0005)
    values = dict(zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()))
    values.update(result.distortion.as_dict())
    for name, true in truth.items():
        assert abs(values[name] - true) < 4 * result.std[name], name
    assert result.parameter_names == ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
    n_points = 20 * 54
    assert result.rms_px == pytest.approx(expected_rms(0.3, n_points, 8 + 6 * 20), rel=0.05)
    assert result.sigma_px == pytest.approx(0.3, rel=0.05)
    # poses within 4 of their reported standard deviations (3-D error norm against
    # the root of the trace of the 3x3 block)
    for T_est, T_true, s_rot, s_t in zip(
        result.T_camera_target, poses, result.pose_std["rotation_rad"], result.pose_std["translation_m"]
    ):
        rot_error = np.arccos(np.clip((np.trace(T_est[:3, :3] @ T_true[:3, :3].T) - 1) / 2, -1, 1))
        assert rot_error < 4 * s_rot
        assert np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) < 4 * s_t


@pytest.mark.parametrize("fix,flags", [("k3", cv2.CALIB_FIX_K3), ((), 0)])
def test_same_minimum_as_opencv(fix, flags):
    rng = np.random.default_rng(11)
    O, I, _ = planar_scene(rng, 12)
    # float32 input (older OpenCV accepts nothing else); both solve the same rounded data
    O, I = [o.astype(np.float32) for o in O], [i.astype(np.float32) for i in I]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 500, 1e-16)
    rms, K, D, _, _ = cv2.calibrateCamera(O, I, IMAGE_SIZE, None, None, flags=flags, criteria=criteria)
    result = calibrate_planar(O, I, IMAGE_SIZE, fix=fix, ftol=1e-15)
    ours = np.r_[result.intrinsics.as_array()[:4], result.distortion.as_array()]
    theirs = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], D.ravel()[:5]]
    # relative to each value, or to a unit scale for coefficients near 0
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6)
    assert result.rms_px == pytest.approx(rms, rel=1e-9)


def test_same_minimum_as_the_seed_levenberg_marquardt():
    """The production sparse LM and the seed's dense LM (seed eq. 1.98) on a
    problem small enough for the dense one: 3 views of 20 points, plumb_bob
    without k3 (8 + 18 unknowns, 120 residuals)."""
    rng = np.random.default_rng(12)
    O, I, poses = planar_scene(rng, 3)
    O, I = [o[:20] for o in O], [i[:20] for i in I]
    result = calibrate_planar(O, I, IMAGE_SIZE, fix="k3", ftol=1e-15)

    def residuals(x):
        intr = Intrinsics(*x[:4])
        dist = Distortion("plumb_bob", tuple(x[4:8]) + (0.0,))
        out = []
        for v in range(3):
            R = rodrigues_to_matrix(x[8 + 6 * v : 11 + 6 * v])
            out.append((project_points(O[v] @ R.T + x[11 + 6 * v : 14 + 6 * v], intr, dist) - I[v]).ravel())
        return np.concatenate(out)

    def jacobian(x):  # central differences: ~1e-10 relative, independent of bundle.py
        columns = []
        for k in range(x.size):
            h = 1e-6 * max(1.0, abs(x[k]))
            step = np.zeros_like(x)
            step[k] = h
            columns.append((residuals(x + step) - residuals(x - step)) / (2 * h))
        return np.array(columns).T

    x0 = [800 * 1.02, 795 * 0.98, 320.0, 240.0, 0.0, 0.0, 0.0, 0.0]
    for T in poses:
        x0 += list(cv2.Rodrigues(T[:3, :3])[0].ravel() + 0.01) + list(T[:3, 3] * 1.01)
    seed = levenberg_marquardt(
        residuals, np.array(x0), jacobian, scaling="marquardt", ftol=1e-15, xtol=1e-15, gtol=1e-14,
        max_iterations=500,
    )
    assert seed.success
    ours = np.r_[result.intrinsics.as_array()[:4], result.distortion.as_array()[:4]]
    std = np.array([result.std[n] for n in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")])
    # same point: differences are a vanishing fraction of the uncertainty
    assert np.all(np.abs(seed.x[:8] - ours) < 1e-5 * std)
    np.testing.assert_allclose(seed.x[:8], ours, rtol=1e-6, atol=1e-9)
    assert 2 * seed.cost == pytest.approx(2 * result.problem.solution.cost, rel=1e-10)


def test_views_with_different_point_counts():
    # partial detections: views keep 20-54 of their corners
    rng = np.random.default_rng(13)
    O, I, _ = planar_scene(rng, 15)
    keep = [np.sort(rng.choice(54, size=rng.integers(20, 55), replace=False)) for _ in O]
    result = calibrate_planar([o[k] for o, k in zip(O, keep)], [i[k] for i, k in zip(I, keep)], IMAGE_SIZE, fix="k3")
    full = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    assert result.n_points == sum(len(k) for k in keep)
    assert result.residuals.shape == (result.n_points, 2)
    assert abs(result.intrinsics.fx - 800) < 4 * result.std["fx"]
    assert result.std["fx"] > full.std["fx"]  # fewer points, less information
    # residual rows point back to the input views and their points
    v, n = result.residual_view[5], result.residual_point[5]
    assert v == 0 and n == 5


# --------------------------------------------------------------------------- lens models


def test_rational_model_converges_on_rational_data():
    rng = np.random.default_rng(14)
    D = np.array([0.1, -0.05, 0.001, -0.0005, 0.01, 0.3, -0.02, 0.02])
    O, I, _ = planar_scene(rng, 20, D=D)
    result = calibrate_planar(O, I, IMAGE_SIZE, model="rational_polynomial")
    assert result.success and result.distortion.model == "rational_polynomial"
    assert result.rms_px == pytest.approx(expected_rms(0.3, 20 * 54, 12 + 120), rel=0.05)
    # the rational coefficients trade off against each other (std of k2 ~ 1e3);
    # the focal lengths and principal point do not
    values = dict(zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()))
    for name, true in zip(("fx", "fy", "cx", "cy"), (800.0, 795.0, 330.0, 245.0)):
        assert abs(values[name] - true) < 4 * result.std[name], name
    # as deep a minimum as OpenCV's rational model finds (the valley is flat: the
    # default ftol stops within 1e-4 of the cost)
    # (float32 points: older OpenCV accepts nothing else)
    rms, *_ = cv2.calibrateCamera([o.astype(np.float32) for o in O], [i.astype(np.float32) for i in I],
                                  IMAGE_SIZE, None, None, flags=cv2.CALIB_RATIONAL_MODEL)
    assert result.rms_px < rms * (1 + 3e-4)


def test_equidistant_model_matches_cv2_fisheye():
    rng = np.random.default_rng(15)
    K = np.array([[300.0, 0, 320], [0, 300, 240], [0, 0, 1]])
    D = np.array([0.05, -0.02, 0.01, -0.003])
    obj = chessboard()
    poses = random_poses(rng, 20, obj, K, D, fisheye=True, distance_m=(0.25, 0.6), max_tilt_deg=50)
    O, I = observe(rng, obj, poses, K, D, 0.3, fisheye=True)
    result = calibrate_planar(O, I, IMAGE_SIZE, model="equidistant", ftol=1e-14)
    assert result.success
    rms, K_cv, D_cv, _, _ = cv2.fisheye.calibrate(
        [o[:, None, :] for o in O], [i[:, None, :] for i in I], IMAGE_SIZE, None, None,
        flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-14),
    )
    np.testing.assert_allclose(result.intrinsics.K, K_cv, rtol=1e-5)
    np.testing.assert_allclose(result.distortion.as_array(), D_cv.ravel(), atol=1e-4)
    assert abs(result.intrinsics.fx - 300) < 4 * result.std["fx"]


def test_no_distortion_model():
    rng = np.random.default_rng(16)
    O, I, _ = planar_scene(rng, 10, D=np.zeros(5))
    result = calibrate_planar(O, I, IMAGE_SIZE, model="none")
    assert result.distortion.model == "none" and result.parameter_names == ("fx", "fy", "cx", "cy")
    assert abs(result.intrinsics.fx - 800) < 4 * result.std["fx"]


# --------------------------------------------------------------------------- fix semantics


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(17)
    O, I, _ = planar_scene(rng, 15)
    return O, I


def test_skew_is_fixed_unless_estimated(scene):
    O, I = scene
    default = calibrate_planar(O, I, IMAGE_SIZE)
    assert default.intrinsics.skew == 0.0 and "skew" not in default.parameter_names
    free = calibrate_planar(O, I, IMAGE_SIZE, estimate_skew=True)
    assert "skew" in free.parameter_names and free.intrinsics.skew != 0.0
    assert abs(free.intrinsics.skew) < 4 * free.std["skew"]  # truth is 0
    with pytest.raises(ConfigurationError, match="skew"):
        calibrate_planar(O, I, IMAGE_SIZE, fix="skew", estimate_skew=True)


def test_fixed_parameters_keep_their_values(scene):
    O, I = scene
    centre = ((IMAGE_SIZE[0] - 1) / 2, (IMAGE_SIZE[1] - 1) / 2)
    result = calibrate_planar(O, I, IMAGE_SIZE, fix=("principal_point", "k3", "tangential"))
    assert (result.intrinsics.cx, result.intrinsics.cy) == centre
    assert result.distortion.coefficients[2:] == (0.0, 0.0, 0.0)
    assert result.parameter_names == ("fx", "fy", "k1", "k2")
    guess = Intrinsics(805.0, 790.0, 331.0, 244.0)
    given = calibrate_planar(
        O, I, IMAGE_SIZE, fix="fx,cx", initial_intrinsics=guess,
        initial_distortion=Distortion("plumb_bob", (-0.2, 0.0, 0.0, 0.0, 0.01)), 
    )
    assert given.intrinsics.fx == 805.0 and given.intrinsics.cx == 331.0
    assert given.intrinsics.fy != 790.0 and given.distortion.coefficients[4] != 0.01
    all_fixed = calibrate_planar(O, I, IMAGE_SIZE, fix="distortion")
    assert all_fixed.distortion.coefficients == (0.0,) * 5


def test_aspect_ratio_tie(scene):
    O, I = scene
    result = calibrate_planar(O, I, IMAGE_SIZE, fix=("aspect", "k3"))
    assert result.intrinsics.fx == result.intrinsics.fy
    assert "fy" not in result.parameter_names
    ratio = calibrate_planar(O, I, IMAGE_SIZE, fix="aspect", initial_intrinsics=Intrinsics(800, 795, 330, 245))
    assert ratio.intrinsics.fy / ratio.intrinsics.fx == pytest.approx(795 / 800, rel=1e-12)


def test_invalid_fix_names_are_named(scene):
    O, I = scene
    with pytest.raises(ConfigurationError, match=r"\['k4', 'k6'\]"):
        calibrate_planar(O, I, IMAGE_SIZE, fix=("k4", "k3", "k6"))
    with pytest.raises(ConfigurationError, match="tangential"):
        calibrate_planar(O, I, IMAGE_SIZE, model="equidistant", fix="tangential")
    with pytest.raises(ConfigurationError, match="initial_intrinsics"):
        calibrate_planar(O, I, IMAGE_SIZE, fix="fx")
    with pytest.raises(ConfigurationError, match="model"):
        calibrate_planar(O, I, IMAGE_SIZE, model="kannala")


# --------------------------------------------------------------------------- robustness


def test_a_corrupted_corner_is_found_and_reported(scene):
    O, I = scene
    I = [i.copy() for i in I]
    I[4][17] += [12.0, -7.0]
    result = calibrate_planar(O, I, IMAGE_SIZE, fix="k3", outlier_threshold_px=2.0)
    assert [(v, n) for v, n, _ in result.outliers] == [(4, 17)]
    assert result.outliers[0][2] > 10.0
    assert result.n_points == 15 * 54 - 1 and result.views_rejected == ()
    clean = calibrate_planar(O, scene[1], IMAGE_SIZE, fix="k3")
    assert abs(result.intrinsics.fx - clean.intrinsics.fx) < 0.1 * clean.std["fx"]


def test_a_corrupted_view_is_rejected(scene):
    O, I = scene
    rng = np.random.default_rng(18)
    I = [i.copy() for i in I]
    I[9] = I[9] + rng.normal(0.0, 8.0, I[9].shape)  # e.g. a mismatched detection
    result = calibrate_planar(O, I, IMAGE_SIZE, fix="k3", outlier_k_sigma=4.0)
    assert [v for v, _ in result.views_rejected] == [9]
    assert 9 not in result.views_used and len(result.views_used) == 14
    assert "outliers" in result.views_rejected[0][1]
    assert result.rms_px < 0.5


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_losses_resist_a_bad_corner(scene, loss):
    O, I = scene
    I = [i.copy() for i in I]
    I[2][30] += [25.0, 25.0]
    robust = calibrate_planar(O, I, IMAGE_SIZE, fix="k3", robust_loss=loss, robust_scale_px=1.0)
    plain = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    clean = calibrate_planar(O, scene[1], IMAGE_SIZE, fix="k3")
    assert robust.robust_loss == loss
    err_robust = abs(robust.intrinsics.cx - clean.intrinsics.cx)
    err_plain = abs(plain.intrinsics.cx - clean.intrinsics.cx)
    assert err_robust < 0.5 * err_plain


def test_board_warp_is_recovered():
    rng = np.random.default_rng(19)
    obj = chessboard()
    x = 2 * (obj[:, 0] - obj[:, 0].min()) / np.ptp(obj[:, 0]) - 1
    y = 2 * (obj[:, 1] - obj[:, 1].min()) / np.ptp(obj[:, 1]) - 1
    warp = np.array([0.002, -0.001])  # metres at the board centre
    warped = obj.copy()
    warped[:, 2] = warp[0] * (1 - x**2) + warp[1] * (1 - y**2)
    poses = random_poses(rng, 20, obj)
    O, I = observe(rng, obj, poses, obj_true=warped)
    result = calibrate_planar(O, I, IMAGE_SIZE, fix="k3", estimate_board_warp=True)
    assert result.parameter_names[-2:] == ("warp_x", "warp_y")
    assert np.all(np.abs(result.board_warp - warp) < 4 * np.array([result.std["warp_x"], result.std["warp_y"]]))
    assert np.all(np.abs(result.board_warp - warp) < 1e-4)
    flat = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    assert flat.board_warp is None
    assert result.rms_px < flat.rms_px
    assert abs(result.intrinsics.fx - 800) < abs(flat.intrinsics.fx - 800)


# --------------------------------------------------------------------------- errors


def test_view_counts():
    rng = np.random.default_rng(20)
    O, I, _ = planar_scene(rng, 2)
    with pytest.raises(InsufficientDataError, match="at least 2"):
        calibrate_planar(O[:1], I[:1], IMAGE_SIZE)
    with pytest.raises(InsufficientDataError, match="at least 3"):
        calibrate_planar(O[:2], I[:2], IMAGE_SIZE, estimate_skew=True)
    # one tilted view determines fx, fy once the principal point and distortion are
    # fixed (here at the truth; the focal length starts 12 % off)
    one = calibrate_planar(
        O[:1], I[:1], IMAGE_SIZE, fix=("principal_point", "distortion"),
        initial_intrinsics=Intrinsics(700.0, 700.0, 330.0, 245.0),
        initial_distortion=Distortion("plumb_bob", tuple(D_TRUE)),
    )
    assert one.views_used == (0,) and one.parameter_names == ("fx", "fy")
    # this view is tilted by 18 degrees only: fx is known to ~6 %, and honestly so
    assert one.std["fx"] < 0.1 * 800
    assert abs(one.intrinsics.fx - 800) < 4 * one.std["fx"]
    two = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    assert two.success


def test_unusable_views_are_rejected_with_a_reason():
    rng = np.random.default_rng(21)
    O, I, _ = planar_scene(rng, 6)
    O[1], I[1] = O[1][:3], I[1][:3]
    O[3], I[3] = O[3][:9], I[3][:9]  # the first row of the board: collinear
    result = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    assert result.views_used == (0, 2, 4, 5)
    reasons = dict(result.views_rejected)
    assert "4 or more" in reasons[1] and "collinear" in reasons[3]


def test_parallel_and_fronto_parallel_views_are_degenerate():
    rng = np.random.default_rng(22)
    obj = chessboard()
    base = random_poses(rng, 1, obj)[0]
    shifted = []
    for dx, dy, dz in [(0, 0, 0), (0.05, 0.02, 0.1), (-0.04, 0.03, 0.2), (0.02, -0.03, -0.05)]:
        T = base.copy()
        T[:3, 3] += [dx, dy, dz]
        shifted.append(T)
    O, I = observe(rng, obj, shifted)
    with pytest.raises(DegenerateGeometryError, match="principal point"):
        calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    # with the principal point fixed, parallel views are fine
    assert calibrate_planar(O, I, IMAGE_SIZE, fix=("k3", "principal_point")).success
    fronto = []
    for roll, z in [(0.0, 0.5), (0.5, 0.7), (-0.3, 0.9)]:
        c, s = math.cos(roll), math.sin(roll)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = [-0.1, -0.05, z]
        fronto.append(T)
    O, I = observe(rng, obj, fronto)
    with pytest.raises(DegenerateGeometryError, match="(?i)tilt the board"):
        calibrate_planar(O, I, IMAGE_SIZE)


def test_input_errors_name_the_view(scene):
    O, I = scene
    bad = [i.copy() for i in I]
    bad[2][5, 1] = np.nan
    with pytest.raises(InvalidInputError, match=r"image_points\[2\]"):
        calibrate_planar(O, bad, IMAGE_SIZE)
    with pytest.raises(InvalidInputError, match=r"object_points\[3\] has 54 points but image_points\[3\] has 50"):
        calibrate_planar(O, I[:3] + [I[3][:50]] + I[4:], IMAGE_SIZE)
    with pytest.raises(InvalidInputError, match="15 views but image_points has 14"):
        calibrate_planar(O, I[:-1], IMAGE_SIZE)
    lifted = [o.copy() for o in O]
    lifted[1][:, 2] = 0.01
    with pytest.raises(InvalidInputError, match=r"object_points\[1\].*z = 0"):
        calibrate_planar(lifted, I, IMAGE_SIZE)
    with pytest.raises(InvalidInputError, match="image_size"):
        calibrate_planar(O, I, (640, -480))
    with pytest.raises(InsufficientDataError):
        calibrate_planar([], [], IMAGE_SIZE)


# --------------------------------------------------------------------------- the result


def test_result_serialises_every_value(scene):
    O, I = scene
    result = calibrate_planar(O, I, IMAGE_SIZE, fix="k3", outlier_threshold_px=5.0)
    assert isinstance(result, CalibrationResult)
    report = json.loads(json.dumps(result.to_dict()))
    assert report["intrinsics"]["fx"] == result.intrinsics.fx
    assert report["rms_px"] == result.rms_px
    assert report["rms_px_per_coordinate"] == pytest.approx(result.rms_px / math.sqrt(2))
    assert len(report["T_camera_target"]) == 15 and report["T_camera_world"] is None
    assert np.array(report["covariance"]).shape == (8, 8)
    assert set(report["std"]) == set(result.parameter_names)
    assert len(report["pose_std"]["rotation_rad"]) == 15
    assert "problem" not in report
    assert result.rejected == result.outliers
    with pytest.raises(ValueError):
        result.residuals[0, 0] = 1.0  # frozen arrays
