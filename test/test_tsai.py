"""Tsai's planar calibration (seed 1.3.4), the worked example of Table 1.1 first."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core import (
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidInputError,
    TsaiResult,
    tsai_calibrate,
)
from camcal_ros.core.radial import seed_distort
from camcal_ros.core.tsai import metric_to_pixel, pixel_to_metric

# Seed Table 1.1 (Shapiro & Stockman), as printed: u, v rounded to 2 decimals.
TABLE_WORLD = np.array(
    [[0.0, 5.0, 0.0], [10.0, 7.5, 0.0], [10.0, 5.0, 0.0], [5.0, 10.0, 0.0], [5.0, 0.0, 0.0]]
)
TABLE_IMAGE = np.array([[-0.58, 0.0], [1.73, 1.0], [1.73, 0.0], [0.0, 1.0], [0.0, -1.0]])
# The same data unrounded: -0.58 is -1/sqrt(3), 1.73 is sqrt(3).
S3 = np.sqrt(3.0)
TABLE_IMAGE_EXACT = np.array([[-1.0 / S3, 0.0], [S3, 1.0], [S3, 0.0], [0.0, 1.0], [0.0, -1.0]])


# --------------------------------------------------------------------------- the worked example


def test_worked_example_table_1_1_reproduces_every_printed_intermediate():
    # The table's u are rounded to 0.01 (-0.58 for -0.5774: 0.46 %), and the seed
    # prints results to 2 decimals (+-0.005). Hence abs 0.01 on the printed
    # dimensionless values and 0.5 % on t_z (which inherits the 0.46 %).
    r = tsai_calibrate(TABLE_WORLD, TABLE_IMAGE)
    tol = 0.01
    # Step 1 (1.163)
    np.testing.assert_allclose(r.mu, [-0.17, 0.0, 0.0, -0.2, 0.87], atol=tol)
    # Step 2 (1.164)
    assert r.U == pytest.approx(0.07, abs=tol)
    assert r.ty_squared == pytest.approx(25.0, rel=0.005)
    # Step 3, t_y = +5 (1.165-1.169): r11, r12, r21, r22, t_x
    np.testing.assert_allclose(r.step3, [-0.87, 0.0, 0.0, -1.0, 4.33], atol=tol)
    # Step 4: point 2 is the farthest from the centre; xi = (-4.33, -2.5) has the
    # opposite signs of (u2, v2) = (1.73, 1.0), so t_y = -5 (after 1.169).
    assert r.reference_point == 1
    np.testing.assert_allclose(r.xi, [-4.33, -2.5], atol=tol)
    assert r.ty_flipped
    assert r.t[1] == pytest.approx(-5.0, rel=0.005)
    # Recomputed (1.170-1.174)
    np.testing.assert_allclose([r.R[0, 0], r.R[0, 1], r.R[1, 0], r.R[1, 1]], [0.87, 0.0, 0.0, 1.0], atol=tol)
    assert r.t[0] == pytest.approx(-4.33, abs=tol)
    # Step 5 (1.175-1.179): r13, r23, r31, r32, r33
    np.testing.assert_allclose(r.step5, [0.5, 0.0, 0.5, 0.0, 0.87], atol=tol)
    # Step 6 (1.182): f = -1, t_z = -7.5, so everything flips.
    assert r.step6[0] == pytest.approx(-1.0, abs=tol)
    assert r.step6[1] == pytest.approx(-7.5, rel=0.005)
    assert r.f_flipped
    assert r.f == pytest.approx(1.0, abs=tol)
    assert r.t[2] == pytest.approx(7.5, rel=0.005)
    assert r.R[2, 0] == pytest.approx(-0.5, abs=tol)  # r31 after the flip
    assert r.R[2, 1] == pytest.approx(0.0, abs=tol)
    assert r.R[2, 2] == pytest.approx(0.87, abs=tol)
    assert r.R[1, 2] == pytest.approx(0.0, abs=tol)  # r23
    # R is a rotation. The seed prints r13 = -0.5 after the flip, but with its own
    # r11 = 0.87, r31 = -0.5, r33 = 0.87 that matrix has det 0.5 (rows 1 and 3 not
    # orthogonal); the rotation has r13 = +0.5, and it reproduces the data.
    np.testing.assert_allclose(r.R @ r.R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r.R) == pytest.approx(1.0, abs=1e-12)
    assert r.R[0, 2] == pytest.approx(0.5, abs=tol)
    seed_final = np.array([[0.87, 0.0, -0.5], [0.0, 1.0, 0.0], [-0.5, 0.0, 0.87]])
    assert np.linalg.det(seed_final) == pytest.approx(0.5, abs=0.01)
    np.testing.assert_allclose(r.project(TABLE_WORLD), TABLE_IMAGE, atol=0.005)  # data rounding
    assert r.k1 == 0.0 and r.optimize is None


def test_worked_example_unrounded_gives_the_exact_values():
    r = tsai_calibrate(TABLE_WORLD, TABLE_IMAGE_EXACT)
    np.testing.assert_allclose(r.mu, [-S3 / 10, 0.0, 0.0, -0.2, S3 / 2], atol=1e-14)
    assert r.U == pytest.approx(0.07, abs=1e-14)
    assert r.ty_squared == pytest.approx(25.0, rel=1e-13)
    np.testing.assert_allclose(r.step3, [-S3 / 2, 0.0, 0.0, -1.0, 5 * S3 / 2], atol=1e-13)
    np.testing.assert_allclose(r.xi, [-5 * S3 / 2, -2.5], atol=1e-13)
    np.testing.assert_allclose(r.step5, [0.5, 0.0, 0.5, 0.0, S3 / 2], atol=1e-13)
    np.testing.assert_allclose(r.step6, [-1.0, -7.5], rtol=1e-13)
    R_true = Rotation.from_euler("y", 30.0, degrees=True).as_matrix()  # [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    np.testing.assert_allclose(r.R, R_true, atol=1e-13)
    np.testing.assert_allclose(r.t, [-5 * S3 / 2, -5.0, 7.5], atol=1e-12)
    assert r.f == pytest.approx(1.0, abs=1e-13)
    assert r.rms < 1e-13


def test_the_seeds_third_row_formula_only_holds_for_special_rotations():
    # Why step 5 does not use r31 = (1 - r11^2 - r12 r21) / r13 (seed 1.153): it is
    # (R^2)_11 = 1 in disguise. It holds for the example's rotation about y, not in general.
    def seed_r31(R):
        return (1.0 - R[0, 0] ** 2 - R[0, 1] * R[1, 0]) / np.sqrt(1.0 - R[0, 0] ** 2 - R[0, 1] ** 2)

    about_y = Rotation.from_euler("y", 30.0, degrees=True).as_matrix()
    assert abs(seed_r31(about_y)) == pytest.approx(abs(about_y[2, 0]), abs=1e-14)
    general = Rotation.from_rotvec([0.3, -0.2, 0.4]).as_matrix()
    assert abs(seed_r31(general)) > 1.0  # not even a rotation entry


# --------------------------------------------------------------------------- synthetic camera

F_MM = 8.0
PIXEL_MM = (0.0052, 0.0050)  # dx, dy
TAU = 1.02
CENTRE_PX = (640.3, 479.6)


def _board():
    # 9 x 7 grid, 30 mm pitch, origin at a corner (t_y must not be ~0 for Tsai).
    xs, ys = np.meshgrid(np.arange(9) * 30.0, np.arange(7) * 30.0)
    return np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])


def _optical_pose(rotvec, distance_mm=700.0):
    R = Rotation.from_rotvec(rotvec).as_matrix()
    t = np.array([15.0, -10.0, distance_mm]) - R @ np.array([120.0, 90.0, 0.0])  # board centre near the axis
    return R, t


def _pixels(world, R_optical, t_optical, k1=0.0):
    """OpenCV-style pixels of a right-handed board seen by an optical-frame camera."""
    camera = world @ R_optical.T + t_optical
    # Metric image plane, u right, v up: u = f x/z, v = -f y/z (y down in the optical frame).
    ideal = F_MM * np.column_stack([camera[:, 0], -camera[:, 1]]) / camera[:, 2:3]
    observed = seed_distort(ideal, [k1]) if k1 else ideal
    return metric_to_pixel(observed, CENTRE_PX, PIXEL_MM, TAU)


@pytest.mark.parametrize("rotvec", [(0.4, -0.3, 0.2), (-0.5, 0.2, -1.0), (0.2, 0.6, 2.5), (0.7, 0.0, 0.0)])
def test_synthetic_pose_and_focal_length_in_the_optical_frame(rotvec):
    world = _board()
    R_true, t_true = _optical_pose(rotvec)
    pixels = _pixels(world, R_true, t_true)
    result = tsai_calibrate(world, pixel_to_metric(pixels, CENTRE_PX, PIXEL_MM, TAU))
    assert isinstance(result, TsaiResult)
    T = result.T_optical_world
    np.testing.assert_allclose(T[:3, :3], R_true, atol=1e-10)
    np.testing.assert_allclose(T[:3, 3], t_true, atol=1e-7)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, abs=1e-12)
    assert result.f == pytest.approx(F_MM, rel=1e-10)
    intrinsics = result.to_intrinsics(CENTRE_PX, PIXEL_MM, TAU)
    assert intrinsics.fx == pytest.approx(F_MM / (TAU * PIXEL_MM[0]), rel=1e-10)
    assert intrinsics.fy == pytest.approx(F_MM / PIXEL_MM[1], rel=1e-10)


def test_step_7_recovers_radial_distortion():
    world = _board()
    R_true, t_true = _optical_pose((0.45, -0.35, 0.3))
    k1 = 4e-3  # 1/mm^2: ~5 % at the 3.5 mm image corner
    metric = pixel_to_metric(_pixels(world, R_true, t_true, k1), CENTRE_PX, PIXEL_MM, TAU)

    without = tsai_calibrate(world, metric)
    assert without.rms > 1e-3  # mm: ~0.2 px and more, distortion unmodelled

    result = tsai_calibrate(world, metric, estimate_k1=True)
    assert result.optimize is not None and result.optimize.success, result.optimize.message
    assert result.k1 == pytest.approx(k1, rel=1e-8)
    assert result.f == pytest.approx(F_MM, rel=1e-9)
    T = result.T_optical_world
    np.testing.assert_allclose(T[:3, :3], R_true, atol=1e-10)
    np.testing.assert_allclose(T[:3, 3], t_true, atol=1e-6)
    assert result.rms < 1e-10
    # Steps 1-5 use only directions from the centre, so distortion does not bias them.
    np.testing.assert_allclose(without.R[:2], result.R[:2], atol=1e-10)


def test_noisy_pixels():
    # 0.1 px noise on 63 corners. Spread measured over 200 noise draws: f std
    # 0.19 % (max 0.47 %), k1 std 1.5e-4 / mm^2 (max 4.4e-4), rotation error mean
    # 0.024 deg (max 0.063). Tolerances are ~5 std, above those maxima.
    rng = np.random.default_rng(0)
    world = _board()
    R_true, t_true = _optical_pose((0.45, -0.35, 0.3))
    k1 = 4e-3
    pixels = _pixels(world, R_true, t_true, k1) + rng.normal(scale=0.1, size=(len(world), 2))
    result = tsai_calibrate(world, pixel_to_metric(pixels, CENTRE_PX, PIXEL_MM, TAU), estimate_k1=True)
    assert result.f == pytest.approx(F_MM, rel=0.01)
    assert result.k1 == pytest.approx(k1, abs=8e-4)
    R_hat = result.T_optical_world[:3, :3]
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(R_hat @ R_true.T).as_rotvec())) < 0.1


# --------------------------------------------------------------------------- pixel <-> metric


def test_pixel_to_metric_convention_and_round_trip():
    # Seed 1.139-1.140: u = tau dx (c - u0), v = -dy (r - v0): v points up.
    metric = pixel_to_metric([[650.3, 470.6]], CENTRE_PX, PIXEL_MM, TAU)
    np.testing.assert_allclose(metric, [[TAU * PIXEL_MM[0] * 10.0, PIXEL_MM[1] * 9.0]], rtol=1e-12)
    rng = np.random.default_rng(1)
    pixels = rng.uniform(0, 1280, size=(20, 2))
    back = metric_to_pixel(pixel_to_metric(pixels, CENTRE_PX, PIXEL_MM, TAU), CENTRE_PX, PIXEL_MM, TAU)
    np.testing.assert_allclose(back, pixels, rtol=1e-13)


def test_pixel_to_metric_rejects_bad_pixel_size():
    with pytest.raises(InvalidInputError, match="pixel_size"):
        pixel_to_metric([[1.0, 2.0]], CENTRE_PX, (0.0, 0.005))


# --------------------------------------------------------------------------- degenerate / invalid


def test_fronto_parallel_target_cannot_separate_f_and_tz():
    world = _board()
    R_true, t_true = _optical_pose((0.0, 0.0, 0.3))  # board plane parallel to the image
    metric = pixel_to_metric(_pixels(world, R_true, t_true), CENTRE_PX, PIXEL_MM, TAU)
    with pytest.raises(DegenerateGeometryError, match="parallel"):
        tsai_calibrate(world, metric)


def test_world_origin_on_the_camera_y_plane_is_degenerate():
    world = _board()
    R_true, _ = _optical_pose((0.4, -0.3, 0.2))
    t_true = np.array([10.0, 0.0, 700.0])  # t_y = 0: mu = r / t_y is undefined
    metric = pixel_to_metric(_pixels(world, R_true, t_true), CENTRE_PX, PIXEL_MM, TAU)
    with pytest.raises(DegenerateGeometryError, match="t_y"):
        tsai_calibrate(world, metric)


def test_too_few_points():
    with pytest.raises(InsufficientDataError, match="at least 5"):
        tsai_calibrate(TABLE_WORLD[:4], TABLE_IMAGE[:4])


def test_points_off_the_plane_are_rejected():
    world = TABLE_WORLD.copy()
    world[0, 2] = 1.0
    with pytest.raises(InvalidInputError, match="z = 0"):
        tsai_calibrate(world, TABLE_IMAGE)


def test_collinear_points_are_rejected():
    world = np.column_stack([np.arange(6.0), 2.0 * np.arange(6.0), np.zeros(6)])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        tsai_calibrate(world, np.random.default_rng(2).normal(size=(6, 2)))


def test_mismatched_counts_are_rejected():
    with pytest.raises(InvalidInputError, match="pair up"):
        tsai_calibrate(TABLE_WORLD, TABLE_IMAGE[:4])
