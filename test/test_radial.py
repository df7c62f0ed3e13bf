"""Calibration with radial distortion via the radial alignment constraint (seed 1.3.3)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core import (
    ConfigurationError,
    DegenerateGeometryError,
    InsufficientDataError,
    Intrinsics,
    calibrate_radial_alignment,
)
from camcal_ros.core.radial import seed_distort, seed_project, seed_radial_factor, seed_undistort

ALPHA, BETA, THETA, U0, V0 = 820.0, 790.0, np.deg2rad(87.0), 322.0, 241.0


def _truth():
    K = Intrinsics.from_seed(ALPHA, BETA, THETA, U0, V0).K
    R = Rotation.from_rotvec([-0.3, 0.25, 0.15]).as_matrix()
    t = np.array([0.1, 0.05, 2.6])
    return K, R, t


def _rig(rng, n=60):
    return rng.uniform(-1.0, 1.0, size=(n, 3))  # non-coplanar 3-D rig, metres


# --------------------------------------------------------------------------- the model


def test_seed_distortion_model_round_trip_and_direction():
    rng = np.random.default_rng(0)
    ideal = rng.uniform(-0.5, 0.5, size=(50, 2))
    k = [0.1, -0.02, 0.005]
    observed = seed_distort(ideal, k)
    np.testing.assert_allclose(seed_undistort(observed, k), ideal, atol=1e-14)
    # Same direction from the centre (the basis of the radial alignment constraint).
    cross = ideal[:, 0] * observed[:, 1] - ideal[:, 1] * observed[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-15)
    # lambda > 1 (positive k, barrel): observed points are nearer the centre.
    lam = seed_radial_factor(np.sum(observed**2, axis=1), k)
    np.testing.assert_allclose(np.linalg.norm(ideal, axis=1), lam * np.linalg.norm(observed, axis=1), rtol=1e-14)
    assert np.all(np.linalg.norm(observed, axis=1) < np.linalg.norm(ideal, axis=1))


def test_seed_k1_is_minus_opencv_k1_to_first_order():
    # OpenCV: x_d = x (1 + k1_cv r^2) with r of the ideal point. Seed: x = x_d (1 + k1 d^2).
    # For small k1 r^2 the two agree with k1_cv = -k1 up to O(k1^2 r^4).
    ideal = np.array([[0.3, -0.2], [0.05, 0.4]])
    k1 = 1e-3
    r2 = np.sum(ideal**2, axis=1, keepdims=True)
    opencv = ideal * (1.0 - k1 * r2)
    np.testing.assert_allclose(seed_distort(ideal, [k1]), opencv, atol=3 * k1**2 * 0.25**2)


# --------------------------------------------------------------------------- calibration


@pytest.mark.parametrize("k_true", [[0.12], [0.08, -0.03], [0.1, -0.04, 0.01]])
def test_noise_free_recovery_of_all_parameters(k_true):
    rng = np.random.default_rng(1)
    K, R, t = _truth()
    world = _rig(rng)
    image = seed_project(world, K, R, t, k_true)
    result = calibrate_radial_alignment(world, image, (U0, V0), num_radial=len(k_true))
    assert result.optimize.success, result.optimize.message
    np.testing.assert_allclose(result.K, K, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(result.R, R, atol=1e-11)
    np.testing.assert_allclose(result.t, t, atol=1e-10)
    np.testing.assert_allclose(result.k, k_true, atol=1e-8)
    assert result.theta == pytest.approx(THETA, abs=1e-11)
    assert result.alpha == pytest.approx(ALPHA, rel=1e-11)
    assert result.beta == pytest.approx(BETA, rel=1e-11)
    assert result.rms_px < 1e-8
    np.testing.assert_allclose(result.R @ result.R.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(result.R) == pytest.approx(1.0, abs=1e-14)


def test_linear_step_is_unaffected_by_distortion():
    # The radial alignment constraint (seed 1.123) holds for distorted points, so
    # [m1; m2] is the true one up to scale however strong the distortion.
    rng = np.random.default_rng(2)
    K, R, t = _truth()
    world = _rig(rng)
    image = seed_project(world, K, R, t, [0.25])
    result = calibrate_radial_alignment(world, image, (U0, V0), num_radial=1)
    K_centred = K.copy()
    K_centred[:2, 2] = 0.0
    m12_true = (K_centred @ np.column_stack([R, t]))[:2]
    m12_true /= np.linalg.norm(m12_true)
    sign = np.sign(np.sum(result.m12 * m12_true))
    np.testing.assert_allclose(sign * result.m12, m12_true, atol=1e-12)


def test_ignoring_distortion_leaves_a_large_residual():
    rng = np.random.default_rng(3)
    K, R, t = _truth()
    world = _rig(rng)
    image = seed_project(world, K, R, t, [0.12])
    assert calibrate_radial_alignment(world, image, (U0, V0), num_radial=0).rms_px > 1.0
    assert calibrate_radial_alignment(world, image, (U0, V0), num_radial=1).rms_px < 1e-8


def test_noisy_recovery():
    # 0.2 px noise, 80 points, q = 1. Spread measured over 200 random rigs: alpha,
    # beta std 0.045 % (max 0.12 %), theta 0.018 deg, k1 0.0013 (max 0.0038),
    # rotation max 0.04 deg, RMS / (sigma sqrt 2) within 0.87..1.15 (std 0.06).
    # Tolerances are ~5 std, above those maxima.
    rng = np.random.default_rng(4)
    K, R, t = _truth()
    world = _rig(rng, n=80)
    sigma = 0.2
    image = seed_project(world, K, R, t, [0.12]) + rng.normal(scale=sigma, size=(80, 2))
    result = calibrate_radial_alignment(world, image, (U0, V0), num_radial=1)
    assert result.alpha == pytest.approx(ALPHA, rel=0.0025)
    assert result.beta == pytest.approx(BETA, rel=0.0025)
    assert np.degrees(result.theta) == pytest.approx(np.degrees(THETA), abs=0.1)
    assert result.k[0] == pytest.approx(0.12, abs=0.006)
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(result.R @ R.T).as_rotvec()))
    assert angle < 0.06
    expected = sigma * np.sqrt(2.0)
    assert 0.75 * expected < result.rms_px < 1.25 * expected


# --------------------------------------------------------------------------- degenerate / invalid


def test_fewer_than_eight_points():
    rng = np.random.default_rng(5)
    K, R, t = _truth()
    world = _rig(rng, n=7)
    with pytest.raises(InsufficientDataError, match="at least 8"):
        calibrate_radial_alignment(world, seed_project(world, K, R, t, [0.1]), (U0, V0))


def test_coplanar_points_are_rejected():
    rng = np.random.default_rng(6)
    K, R, t = _truth()
    world = np.column_stack([rng.uniform(-1, 1, size=(30, 2)), np.zeros(30)])
    with pytest.raises(DegenerateGeometryError, match="coplanar"):
        calibrate_radial_alignment(world, seed_project(world, K, R, t, [0.1]), (U0, V0))


@pytest.mark.parametrize("q", [-1, 4, 1.5])
def test_num_radial_out_of_range(q):
    rng = np.random.default_rng(7)
    K, R, t = _truth()
    world = _rig(rng, n=20)
    with pytest.raises(ConfigurationError, match="num_radial"):
        calibrate_radial_alignment(world, seed_project(world, K, R, t, []), (U0, V0), num_radial=q)
