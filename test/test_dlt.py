"""DLT projection matrix (seed 1.99-1.100) and its decomposition (seed 1.101-1.115)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core import (
    DegenerateGeometryError,
    InsufficientDataError,
    Intrinsics,
    InvalidInputError,
    decompose_projection_matrix,
    estimate_projection_matrix,
    rq_decomposition,
)
from camcal_ros.core.dlt import planarity_ratio, project_with_matrix

# A camera with skewed axes: theta = 85 deg, i.e. K[0, 1] = -alpha cot(theta) = -70 px.
ALPHA, BETA, THETA, U0, V0 = 800.0, 760.0, np.deg2rad(85.0), 330.0, 235.0


def _camera(rotvec=(0.25, -0.35, 0.1), t=(0.15, -0.1, 3.0)):
    K = Intrinsics.from_seed(ALPHA, BETA, THETA, U0, V0).K
    R = Rotation.from_rotvec(rotvec).as_matrix()
    return K, R, np.array(t, dtype=float)


def _scene(rng, n=40, K=None, R=None, t=None):
    if K is None:
        K, R, t = _camera()
    world = rng.uniform(-1.0, 1.0, size=(n, 3))  # a 2 m cube around the world origin
    camera = world @ R.T + t
    uv = camera @ K.T
    return K, R, t, world, uv[:, :2] / uv[:, 2:3]


def _rotation_angle_deg(Ra, Rb):
    return np.degrees(np.linalg.norm(Rotation.from_matrix(Ra @ Rb.T).as_rotvec()))


# --------------------------------------------------------------------------- noise-free


def test_noise_free_dlt_recovers_skewed_camera_exactly():
    rng = np.random.default_rng(0)
    K, R, t, world, uv = _scene(rng)
    M = estimate_projection_matrix(world, uv)
    # Conventions: |m3[:3]| = 1, points in front.
    assert np.linalg.norm(M[2, :3]) == pytest.approx(1.0, abs=1e-14)
    assert np.all(np.column_stack([world, np.ones(len(world))]) @ M[2] > 0)
    M_true = K @ np.column_stack([R, t])
    M_true /= np.linalg.norm(M_true[2, :3])
    np.testing.assert_allclose(M, M_true, rtol=1e-9, atol=1e-9 * np.abs(M_true).max())

    K_hat, R_hat, t_hat = decompose_projection_matrix(M)
    np.testing.assert_allclose(K_hat, K, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(R_hat, R, atol=1e-12)
    np.testing.assert_allclose(t_hat, t, atol=1e-11)
    alpha, beta, theta, u0, v0 = decompose_projection_matrix(M).seed_parameters
    np.testing.assert_allclose([alpha, beta, theta, u0, v0], [ALPHA, BETA, THETA, U0, V0], rtol=1e-11)
    assert K_hat[0, 1] == pytest.approx(-ALPHA / np.tan(THETA), rel=1e-9)  # the skew term


def test_decomposition_round_trip_reproduces_M_up_to_scale():
    rng = np.random.default_rng(1)
    _, _, _, world, uv = _scene(rng)
    M = estimate_projection_matrix(world, uv)
    K, R, t = decompose_projection_matrix(M)
    M_back = K @ np.column_stack([R, t])
    scale = M_back[2, :3] @ M[2, :3] / (M[2, :3] @ M[2, :3])
    np.testing.assert_allclose(M_back, scale * M, rtol=1e-12, atol=1e-12 * np.abs(M_back).max())
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    assert np.all(np.diag(K) > 0)


@pytest.mark.parametrize("scale", [1.0, -1.0, 1e-6, -3.7e4])
def test_decomposition_is_independent_of_the_scale_and_sign_of_M(scale):
    K, R, t = _camera()
    M = K @ np.column_stack([R, t])
    K_hat, R_hat, t_hat = decompose_projection_matrix(scale * M)
    np.testing.assert_allclose(K_hat, K, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(R_hat, R, atol=1e-13)
    np.testing.assert_allclose(t_hat, t, atol=1e-12)


def test_world_origin_behind_the_camera_still_decomposes_correctly():
    # t_z < 0: the world origin is behind the camera, the points are in front.
    # A "choose epsilon so that t_z > 0" shortcut gets this case wrong.
    K, R, _ = _camera()
    t = np.array([0.2, 0.1, -2.0])
    rng = np.random.default_rng(2)
    world = (rng.uniform(-0.5, 0.5, size=(30, 3)) + [0.0, 0.0, 5.0]) @ R  # camera-frame z in 2.5..3.5
    camera = world @ R.T + t
    assert np.all(camera[:, 2] > 0) and t[2] < 0
    uv = camera @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    M = estimate_projection_matrix(world, uv)
    for sign in (1.0, -1.0):
        K_hat, R_hat, t_hat = decompose_projection_matrix(sign * M, world_points=world)
        np.testing.assert_allclose(K_hat, K, rtol=1e-8, atol=1e-7)
        np.testing.assert_allclose(R_hat, R, atol=1e-10)
        np.testing.assert_allclose(t_hat, t, atol=1e-9)


def test_decomposition_agrees_with_rq():
    rng = np.random.default_rng(3)
    _, _, _, world, uv = _scene(rng)
    M = estimate_projection_matrix(world, uv)
    K, R, t = decompose_projection_matrix(M)
    K_rq, R_rq = rq_decomposition(M[:, :3])
    np.testing.assert_allclose(K, K_rq / K_rq[2, 2], rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(R, R_rq, atol=1e-12)


def test_rq_decomposition_properties():
    rng = np.random.default_rng(4)
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        K, R = rq_decomposition(A)
        np.testing.assert_allclose(K @ R, A, atol=1e-12)
        np.testing.assert_allclose(np.tril(K, -1), 0.0, atol=0)
        assert np.all(np.diag(K) > 0)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
        assert np.linalg.det(R) == pytest.approx(np.sign(np.linalg.det(A)), abs=1e-12)


# --------------------------------------------------------------------------- with noise


def test_noisy_dlt_accuracy():
    # 0.5 px noise, 100 points filling ~600x500 px of the image. Spread measured
    # over 200 random scenes of this camera: alpha, beta std 0.14 %, theta 0.03 deg,
    # principal point 0.65 px (max 3.3), rotation 0.05 deg (max 0.23), |t| 0.09 %,
    # RMS ratio below 0.83..1.15. Tolerances are ~4-5 std, above those maxima.
    rng = np.random.default_rng(5)
    K, R, t, world, uv = _scene(rng, n=100)
    sigma = 0.5
    noisy = uv + rng.normal(scale=sigma, size=uv.shape)
    M = estimate_projection_matrix(world, noisy)
    K_hat, R_hat, t_hat = decompose_projection_matrix(M, world_points=world)
    alpha, beta, theta, u0, v0 = decompose_projection_matrix(M).seed_parameters
    assert alpha == pytest.approx(ALPHA, rel=0.006)
    assert beta == pytest.approx(BETA, rel=0.006)
    assert np.degrees(theta) == pytest.approx(np.degrees(THETA), abs=0.15)
    assert np.hypot(u0 - U0, v0 - V0) < 4.0
    assert _rotation_angle_deg(R_hat, R) < 0.3
    assert np.linalg.norm(t_hat - t) < 0.005 * np.linalg.norm(t)
    # The linear solution is nearly the maximum-likelihood one: its reprojection
    # RMS (per point) is close to sigma * sqrt(2 (2N - 11) / (2N)).
    rms = np.sqrt(np.mean(np.sum((project_with_matrix(M, world) - noisy) ** 2, axis=1)))
    expected = sigma * np.sqrt(2 * (2 * 100 - 11) / (2 * 100))
    assert 0.75 * expected < rms < 1.25 * expected


# --------------------------------------------------------------------------- degenerate / invalid


def test_fewer_than_six_points_is_rejected_with_the_count():
    rng = np.random.default_rng(6)
    _, _, _, world, uv = _scene(rng, n=5)
    with pytest.raises(DegenerateGeometryError, match="at least 6") as info:
        estimate_projection_matrix(world, uv)
    assert isinstance(info.value, InsufficientDataError)


@pytest.mark.parametrize("thickness", [0.0, 1e-5])
def test_coplanar_world_points_are_rejected(thickness):
    rng = np.random.default_rng(7)
    K, R, t = _camera()
    world = np.column_stack([rng.uniform(-1, 1, size=(30, 2)), thickness * rng.normal(size=30)])
    camera = world @ R.T + t
    uv = camera @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    assert planarity_ratio(world) < 1e-3
    with pytest.raises(DegenerateGeometryError, match="coplanar"):
        estimate_projection_matrix(world, uv)


def test_critical_configuration_is_rejected():
    # 8 points, well spread in 3-D (planarity ~0.19), but on 3 lines through the
    # camera centre: only 3 distinct pixels, so M is far from unique.
    rng = np.random.default_rng(8)
    K, R, t = _camera()
    centre = -R.T @ t
    targets = rng.uniform(-1, 1, size=(3, 3))
    world = np.vstack([centre + s * (targets[i % 3] - centre) for i, s in enumerate(np.linspace(0.3, 0.9, 8))])
    assert planarity_ratio(world) > 0.1
    uv = (world @ R.T + t) @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    with pytest.raises(DegenerateGeometryError, match="not unique"):
        estimate_projection_matrix(world, uv)


@pytest.mark.parametrize(
    "world, image",
    [
        (np.zeros((8, 2)), np.zeros((8, 2))),  # world not (N, 3)
        (np.zeros((8, 3)), np.zeros((7, 2))),  # counts differ
        (np.full((8, 3), np.nan), np.zeros((8, 2))),
    ],
)
def test_invalid_inputs_are_rejected(world, image):
    with pytest.raises(InvalidInputError):
        estimate_projection_matrix(world, image)


def test_decompose_rejects_bad_matrices():
    with pytest.raises(InvalidInputError):
        decompose_projection_matrix(np.eye(3))
    M = np.zeros((3, 4))
    M[0, 0] = M[1, 1] = 1.0  # a3 = 0
    with pytest.raises(DegenerateGeometryError, match="singular"):
        decompose_projection_matrix(M)


def test_mirrored_world_frame_is_detected_when_points_are_given():
    # A world frame with z flipped (left-handed) seen by the same camera: no
    # decomposition with positive focal lengths and a proper rotation has the
    # points in front.
    rng = np.random.default_rng(9)
    _, _, _, world, uv = _scene(rng)
    mirrored = world * [1.0, 1.0, -1.0]
    M = estimate_projection_matrix(mirrored, uv)
    with pytest.raises(DegenerateGeometryError, match="mirrored"):
        decompose_projection_matrix(M, world_points=mirrored)
