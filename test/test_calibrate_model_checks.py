"""Model-error diagnostics with advice, and the projection uncertainty over the image.

Scenes from calibration_scenes (a 9x6 board of 30 mm squares at 0.4-1.2 m, the
640x480 webcam, Gaussian pixel noise), projected with OpenCV.
"""

from __future__ import annotations

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, K_TRUE, chessboard, observe, project, random_poses

from camcal_ros.core import calibrate_planar
from camcal_ros.core.projection import project_points
from camcal_ros.core.residual_diagnostics import binned_mean_residuals


@pytest.fixture(scope="module")
def views():
    rng = np.random.default_rng(70)
    obj = chessboard()
    return rng, obj, random_poses(rng, 25, obj)


def bent(obj, sag_m):
    centre, half = obj[:, :2].mean(axis=0), np.ptp(obj[:, :2], axis=0) / 2
    u = (obj[:, :2] - centre) / half
    out = obj.copy()
    out[:, 2] = sag_m * ((1 - u[:, 0] ** 2) + (1 - u[:, 1] ** 2))
    return out


def test_clean_data_gets_no_advice(views):
    rng, obj, poses = views
    obj_pts, img_pts = observe(rng, obj, poses, noise_px=0.3)
    result = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE)
    checks = result.model_diagnostics
    assert checks["advice"] == [] and "Model check" not in result.message
    assert not checks["tests"]["warp"]["significant"] and not checks["tests"]["model"]["significant"]
    # noise has no mean structure: the chi-square tests do not reject at 1e-3
    assert checks["image"]["p_value"] > 1e-3 and checks["board"]["p_value"] > 1e-3


def test_a_bent_board_is_named(views):
    rng, obj, poses = views
    obj_pts, img_pts = observe(rng, obj, poses, noise_px=0.3, obj_true=bent(obj, 1e-3))
    result = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE)
    assert any(a.startswith("the board is not flat: enable board warp") for a in result.model_diagnostics["advice"])
    assert "the board is not flat" in result.message
    # and with the warp estimated the advice goes away
    warped = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE, estimate_board_warp=True)
    assert "warp" not in warped.model_diagnostics["tests"] and warped.model_diagnostics["advice"] == []


def test_a_lens_the_model_cannot_follow_is_named():
    """A wide-angle equidistant lens (f = 300 px on 640x480, boards out to 60 deg off
    axis) fitted with plumb_bob: the RMS exceeds the noise, the residuals grow
    toward the corners, and rational_polynomial is advised; fitted with
    rational_polynomial the advice goes away."""
    rng = np.random.default_rng(71)
    obj = chessboard()
    K = K_TRUE.copy()
    K[0, 0] = K[1, 1] = 300.0
    D = np.zeros(4)
    poses = random_poses(rng, 25, obj, K=K, D=D, fisheye=True, max_tilt_deg=45.0, distance_m=(0.15, 0.5))
    image_points = [project(obj, T, K, D, fisheye=True) + rng.normal(0, 0.2, (len(obj), 2)) for T in poses]
    result = calibrate_planar([obj] * len(poses), image_points, IMAGE_SIZE)
    advice = result.model_diagnostics["advice"]
    assert result.model_diagnostics["radial"]["grows_outward"]
    assert len(advice) == 1 and advice[0].startswith("residuals grow toward the corners: try rational_polynomial")
    richer = calibrate_planar([obj] * len(poses), image_points, IMAGE_SIZE, model="rational_polynomial")
    assert richer.model_diagnostics["advice"] == []


def test_binned_means_flag_a_shift_in_one_corner():
    rng = np.random.default_rng(72)
    positions = rng.uniform([0, 0], [640, 480], (4000, 2))
    residuals = rng.normal(0, 0.3, (4000, 2))
    calm = binned_mean_residuals(positions, residuals, ((0, 640), (0, 480)), (4, 3), 0.3)
    assert calm["p_value"] > 1e-3 and calm["dof"] == 24
    corner = (positions[:, 0] > 480) & (positions[:, 1] > 320)
    residuals[corner] += [0.2, 0.0]
    shifted = binned_mean_residuals(positions, residuals, ((0, 640), (0, 480)), (4, 3), 0.3)
    assert shifted["p_value"] < 1e-6
    assert shifted["mean_px"][2, 3, 0] == pytest.approx(0.2, abs=0.03)


def test_projection_uncertainty_matches_the_scatter_of_repeated_calibrations(views):
    """The grid's std at the centre and at a corner cell against 80 calibrations on
    fresh noise: the point is defined in the mean board frame (true poses), mapped
    back through each trial's estimated poses and projected with its intrinsics;
    the worst-direction std of that pixel agrees within 30 % (80 trials: ~8 %
    sampling error on a std), and the corner is less certain than the centre."""
    rng, obj, poses = views
    _, clean = observe(rng, obj, poses, noise_px=0.0)
    first = calibrate_planar([obj] * len(poses), [c + rng.normal(0, 0.3, c.shape) for c in clean], IMAGE_SIZE)
    grid = first.projection_uncertainty
    rows, columns = grid["std_px"].shape
    assert (rows, columns) == (12, 16) and grid["frame"] == "mean of the board frames"
    cells = {"centre": (rows // 2, columns // 2), "corner": (0, 0)}
    assert grid["std_px"][cells["corner"]] > 1.5 * grid["std_px"][cells["centre"]]
    from camcal_ros.core import Distortion, Intrinsics
    from camcal_ros.core.projection import undistort_points

    truth_intr = Intrinsics(800.0, 795.0, 330.0, 245.0)
    truth_dist = Distortion("plumb_bob", (-0.25, 0.09, 0.001, -0.0005, 0.0))
    points = {}
    for name, (r, c) in cells.items():
        q = np.array([[grid["u"][c], grid["v"][r]]])
        xy = undistort_points(q, truth_intr, truth_dist)[0]
        p = grid["distance_m"] * np.array([xy[0], xy[1], 1.0])
        in_boards = [np.linalg.solve(T, np.append(p, 1.0)) for T in poses]
        points[name] = (q[0], in_boards)
    scatter = {name: [] for name in cells}
    for _ in range(80):
        noisy = [c + rng.normal(0, 0.3, c.shape) for c in clean]
        result = calibrate_planar([obj] * len(poses), noisy, IMAGE_SIZE, cross_validate=False)
        for name, (q, in_boards) in points.items():
            p = np.mean([(T @ pb)[:3] for T, pb in zip(result.T_camera_target, in_boards)], axis=0)
            scatter[name].append(project_points(p[None], result.intrinsics, result.distortion)[0] - q)
    for name, (r, c) in cells.items():
        d = np.array(scatter[name])
        worst = np.sqrt(np.linalg.eigvalsh(np.cov(d.T)).max())
        assert worst == pytest.approx(grid["std_px"][r, c], rel=0.3), (name, worst, grid["std_px"][r, c])
