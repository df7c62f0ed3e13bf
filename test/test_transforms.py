"""Rigid transforms against cv2.Rodrigues, scipy's Rotation and their identities.

Tolerances: rotation entries are O(1), so double-precision formulas agree to a
few ulp (~1e-15); 1e-12 allows for different operation orders. Finite-difference
jacobians (central, h = 1e-6) are accurate to ~1e-10, checked to 1e-8.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from camcal_ros.core import (
    InvalidInputError,
    compose,
    interpolate_transform,
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    matrix_to_rodrigues,
    quaternion_to_matrix,
    rodrigues_to_matrix,
    rodrigues_to_matrix_with_jacobian,
    rotate_points_with_jacobian,
    slerp,
    transform_points,
)


def random_rvecs(rng, n, max_angle=np.pi):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, n)[:, None]


def random_transform(rng):
    return make_transform(rodrigues_to_matrix(random_rvecs(rng, 1)[0]), rng.normal(size=3))


def unit(v):
    return np.asarray(v, dtype=float) / np.linalg.norm(v)


# ---------------------------------------------------------------------------
# Rodrigues vectors


def test_rodrigues_matches_cv2_and_scipy():
    rng = np.random.default_rng(20)
    rvecs = random_rvecs(rng, 200)
    R = rodrigues_to_matrix(rvecs)  # batched
    assert R.shape == (200, 3, 3)
    for rvec, R_i in zip(rvecs, R):
        np.testing.assert_allclose(R_i, cv2.Rodrigues(rvec)[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rodrigues_to_matrix(rvec), R_i, rtol=0, atol=0)
    np.testing.assert_allclose(R, Rotation.from_rotvec(rvecs).as_matrix(), rtol=0, atol=1e-12)


def test_matrix_to_rodrigues_matches_cv2():
    rng = np.random.default_rng(21)
    rvecs = random_rvecs(rng, 200, max_angle=np.pi - 1e-3)
    for rvec in rvecs:
        R = rodrigues_to_matrix(rvec)
        np.testing.assert_allclose(matrix_to_rodrigues(R), cv2.Rodrigues(R)[0].ravel(), rtol=0, atol=1e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-15, 1e-12, 1e-8, 1e-5, 1e-3, 0.05, 0.099, 0.1, 0.101])
def test_small_angles_round_trip_with_relative_accuracy(angle):
    # near 0 the vector must be recovered to relative precision, not just
    # absolute (a trace/arccos formula loses everything below ~1e-8)
    rng = np.random.default_rng(22)
    for axis in rng.normal(size=(20, 3)):
        rvec = unit(axis) * angle
        R = rodrigues_to_matrix(rvec)
        np.testing.assert_allclose(R, Rotation.from_rotvec(rvec).as_matrix(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(matrix_to_rodrigues(R), rvec, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("epsilon", [1e-3, 1e-6, 1e-9, 1e-12])
def test_near_pi_round_trip(epsilon):
    rng = np.random.default_rng(23)
    for axis in rng.normal(size=(20, 3)):
        rvec = unit(axis) * (np.pi - epsilon)
        R = rodrigues_to_matrix(rvec)
        back = matrix_to_rodrigues(R)
        np.testing.assert_allclose(rodrigues_to_matrix(back), R, rtol=0, atol=1e-14)
        # below pi the vector is unique; its accuracy degrades only like eps/epsilon
        # in direction-sensitive terms, which stays below 1e-9 here
        np.testing.assert_allclose(back, rvec, rtol=0, atol=1e-9 + 1e-15 / epsilon)


def test_exactly_pi_returns_either_sign():
    for axis in [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -2, 3)]:
        rvec = unit(axis) * np.pi
        back = matrix_to_rodrigues(rodrigues_to_matrix(rvec))
        assert np.isclose(np.linalg.norm(back), np.pi, rtol=0, atol=1e-12)
        assert min(np.abs(back - rvec).max(), np.abs(back + rvec).max()) < 1e-12


def test_batched_matrix_to_rodrigues_matches_single():
    rng = np.random.default_rng(24)
    R = rodrigues_to_matrix(random_rvecs(rng, 30))
    np.testing.assert_array_equal(matrix_to_rodrigues(R), np.stack([matrix_to_rodrigues(r) for r in R]))


# ---------------------------------------------------------------------------
# quaternions


def test_quaternions_match_scipy_and_round_trip():
    rng = np.random.default_rng(25)
    rvecs = random_rvecs(rng, 200)
    R = rodrigues_to_matrix(rvecs)
    q = matrix_to_quaternion(R)
    assert (q[:, 3] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-15)
    expected = Rotation.from_matrix(R).as_quat()  # scipy's order is (x, y, z, w) too
    expected[expected[:, 3] < 0] *= -1
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(q), R, rtol=0, atol=1e-14)
    # q and -q, and any positive multiple, are the same rotation
    np.testing.assert_allclose(quaternion_to_matrix(-3.0 * q), R, rtol=0, atol=1e-14)


def test_matrix_to_quaternion_robust_at_every_pivot():
    # rotations by pi about each axis make each of x, y, z the largest component
    for rvec in [(np.pi, 0, 0), (0, np.pi, 0), (0, 0, np.pi), (0, 0, 0), (0.3, -2.9, 0.2)]:
        R = rodrigues_to_matrix(np.array(rvec, dtype=float))
        q = matrix_to_quaternion(R)
        assert q[3] >= 0
        np.testing.assert_allclose(quaternion_to_matrix(q), R, rtol=0, atol=1e-14)


@pytest.mark.parametrize("q", [(0, 0, 0, 0), (np.nan, 0, 0, 1), (0, 0, np.inf, 1)])
def test_quaternion_to_matrix_rejects_zero_and_non_finite(q):
    with pytest.raises(InvalidInputError, match="q"):
        quaternion_to_matrix(q)


def test_quaternion_order_is_geometry_msgs():
    # 90 deg about z: (x, y, z, w) = (0, 0, sin 45, cos 45) maps x onto y
    R = quaternion_to_matrix([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "R", [np.diag([1.0, 1.0, -1.0]), 2.0 * np.eye(3), np.eye(3) + 1e-3], ids=["reflection", "scaled", "skewed"]
)
def test_non_rotations_are_rejected(R):
    with pytest.raises(InvalidInputError, match="not a rotation"):
        matrix_to_quaternion(R)
    with pytest.raises(InvalidInputError, match="not a rotation"):
        make_transform(R, np.zeros(3))


def test_shape_errors_name_the_argument():
    with pytest.raises(InvalidInputError, match="rvec"):
        rodrigues_to_matrix(np.zeros(4))
    with pytest.raises(InvalidInputError, match="rvec"):
        rodrigues_to_matrix([np.nan, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match="points"):
        transform_points(np.eye(4), np.zeros((5, 2)))
    with pytest.raises(InvalidInputError, match="bottom row"):
        invert_transform(np.ones((4, 4)))


# ---------------------------------------------------------------------------
# 4x4 transforms


def test_transform_points_is_seed_rigid_transform():
    # seed eq. 1.23: P_B = R P_A + O_A^B, the same as the homogeneous product (1.26)
    rng = np.random.default_rng(26)
    T = random_transform(rng)
    points = rng.normal(size=(50, 3))
    expected = (T @ np.column_stack([points, np.ones(50)]).T).T[:, :3]
    np.testing.assert_allclose(transform_points(T, points), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(transform_points(T, points[0]), expected[0], rtol=0, atol=1e-14)
    # rigid: distances are preserved
    moved = transform_points(T, points)
    np.testing.assert_allclose(
        np.linalg.norm(moved[1:] - moved[:-1], axis=1), np.linalg.norm(points[1:] - points[:-1], axis=1), rtol=1e-13
    )


def test_compose_and_invert_identities():
    rng = np.random.default_rng(27)
    T_a_b, T_b_c, T_c_d = (random_transform(rng) for _ in range(3))
    points_d = rng.normal(size=(20, 3))
    # T_a_c = T_a_b T_b_c maps like applying T_b_c, then T_a_b
    np.testing.assert_allclose(
        transform_points(compose(T_a_b, T_b_c), points_d),
        transform_points(T_a_b, transform_points(T_b_c, points_d)),
        rtol=0,
        atol=1e-13,
    )
    np.testing.assert_allclose(
        compose(compose(T_a_b, T_b_c), T_c_d), compose(T_a_b, compose(T_b_c, T_c_d)), rtol=0, atol=1e-13
    )
    np.testing.assert_allclose(compose(T_a_b, invert_transform(T_a_b)), np.eye(4), rtol=0, atol=1e-14)
    np.testing.assert_allclose(compose(invert_transform(T_a_b), T_a_b), np.eye(4), rtol=0, atol=1e-14)
    # (T_a_b T_b_c)^-1 = T_b_c^-1 T_a_b^-1, and inverting twice is the identity map
    np.testing.assert_allclose(
        invert_transform(compose(T_a_b, T_b_c)),
        compose(invert_transform(T_b_c), invert_transform(T_a_b)),
        rtol=0,
        atol=1e-13,
    )
    np.testing.assert_allclose(invert_transform(invert_transform(T_a_b)), T_a_b, rtol=0, atol=1e-14)
    # the rotation block of the inverse is exactly the transpose (seed eq. 1.21)
    np.testing.assert_array_equal(invert_transform(T_a_b)[:3, :3], T_a_b[:3, :3].T)
    # rotations do not commute (seed 1.2.2)
    assert not np.allclose(compose(T_a_b, T_b_c), compose(T_b_c, T_a_b))


def test_batched_transforms_match_single():
    rng = np.random.default_rng(28)
    rvecs = random_rvecs(rng, 10)
    t = rng.normal(size=(10, 3))
    T = make_transform(rodrigues_to_matrix(rvecs), t)
    assert T.shape == (10, 4, 4)
    single = [make_transform(rodrigues_to_matrix(r), ti) for r, ti in zip(rvecs, t)]
    np.testing.assert_array_equal(T, np.stack(single))
    np.testing.assert_allclose(invert_transform(T), np.stack([invert_transform(Ti) for Ti in single]), atol=0)
    T0 = single[0]
    np.testing.assert_allclose(compose(T0, T), np.stack([T0 @ Ti for Ti in single]), rtol=0, atol=1e-14)


# ---------------------------------------------------------------------------
# interpolation


def test_slerp_endpoints_midpoint_and_constant_rate():
    rng = np.random.default_rng(29)
    for _ in range(20):
        q0, q1 = matrix_to_quaternion(rodrigues_to_matrix(random_rvecs(rng, 2)))
        np.testing.assert_allclose(slerp(q0, q1, 0.0), q0, rtol=0, atol=1e-15)
        np.testing.assert_allclose(quaternion_to_matrix(slerp(q0, q1, 1.0)), quaternion_to_matrix(q1), atol=1e-14)
        s = np.linspace(0.0, 1.0, 11)
        qs = slerp(q0, q1, s)
        # rotation angle from q0 grows linearly in s
        relative = Rotation.from_quat(qs) * Rotation.from_quat(q0).inv()
        total = (Rotation.from_quat(q1) * Rotation.from_quat(q0).inv()).magnitude()
        np.testing.assert_allclose(relative.magnitude(), s * total, rtol=0, atol=1e-12)
        # agrees with scipy's Slerp
        expected = Slerp([0.0, 1.0], Rotation.from_quat([q0, q1]))(s).as_matrix()
        np.testing.assert_allclose(quaternion_to_matrix(qs), expected, rtol=0, atol=1e-12)


def test_slerp_midpoint_about_one_axis_and_short_arc():
    axis = unit([1.0, 2.0, -0.5])
    q0 = matrix_to_quaternion(rodrigues_to_matrix(0.2 * axis))
    q1 = matrix_to_quaternion(rodrigues_to_matrix(1.0 * axis))
    np.testing.assert_allclose(
        quaternion_to_matrix(slerp(q0, q1, 0.5)), rodrigues_to_matrix(0.6 * axis), rtol=0, atol=1e-14
    )
    # -q1 is the same rotation: slerp must take the short arc either way
    np.testing.assert_allclose(
        quaternion_to_matrix(slerp(q0, -q1, 0.5)), rodrigues_to_matrix(0.6 * axis), rtol=0, atol=1e-14
    )
    # identical rotations: no division by sin(0)
    np.testing.assert_allclose(slerp(q0, q0, 0.3), q0, rtol=0, atol=1e-15)


def test_interpolate_transform():
    rng = np.random.default_rng(30)
    T0, T1 = random_transform(rng), random_transform(rng)
    np.testing.assert_allclose(interpolate_transform(T0, T1, 0.0), T0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(interpolate_transform(T0, T1, 1.0), T1, rtol=0, atol=1e-14)
    mid = interpolate_transform(T0, T1, 0.5)
    np.testing.assert_allclose(mid[:3, 3], (T0[:3, 3] + T1[:3, 3]) / 2, rtol=0, atol=1e-15)
    q_mid = slerp(matrix_to_quaternion(T0[:3, :3]), matrix_to_quaternion(T1[:3, :3]), 0.5)
    np.testing.assert_allclose(mid[:3, :3], quaternion_to_matrix(q_mid), rtol=0, atol=1e-15)
    stack = interpolate_transform(T0, T1, [0.0, 0.5, 1.0])
    assert stack.shape == (3, 4, 4)
    np.testing.assert_allclose(stack[1], mid, rtol=0, atol=0)


# ---------------------------------------------------------------------------
# jacobians


def finite_difference_dR(rvec, h=1e-6):
    return np.stack(
        [
            (rodrigues_to_matrix(rvec + h * np.eye(3)[k]) - rodrigues_to_matrix(rvec - h * np.eye(3)[k])) / (2 * h)
            for k in range(3)
        ],
        axis=-1,
    )


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.0999, 0.1001, 1.0, 3.0, np.pi - 1e-4])
def test_rodrigues_jacobian_matches_finite_differences(angle):
    rng = np.random.default_rng(31)
    for axis in rng.normal(size=(10, 3)):
        rvec = unit(axis) * angle
        R, dR = rodrigues_to_matrix_with_jacobian(rvec)
        np.testing.assert_allclose(R, rodrigues_to_matrix(rvec), rtol=0, atol=0)
        np.testing.assert_allclose(dR, finite_difference_dR(rvec), rtol=0, atol=1e-8)


def test_rodrigues_jacobian_at_zero_is_the_generators():
    _, dR = rodrigues_to_matrix_with_jacobian(np.zeros(3))
    for k in range(3):
        e = np.eye(3)[k]
        np.testing.assert_array_equal(dR[:, :, k] @ np.eye(3), np.cross(e, np.eye(3), axisb=0, axisc=0))


def test_rotate_points_with_jacobian():
    rng = np.random.default_rng(32)
    rvecs = random_rvecs(rng, 4)
    points = rng.normal(size=(4, 25, 3))
    rotated, d_rvec = rotate_points_with_jacobian(rvecs, points)  # batched over views
    assert rotated.shape == (4, 25, 3) and d_rvec.shape == (4, 25, 3, 3)
    for v in range(4):
        single_rotated, single_d = rotate_points_with_jacobian(rvecs[v], points[v])
        np.testing.assert_allclose(single_rotated, points[v] @ rodrigues_to_matrix(rvecs[v]).T, rtol=0, atol=1e-14)
        np.testing.assert_allclose(rotated[v], single_rotated, rtol=0, atol=1e-15)
        np.testing.assert_allclose(d_rvec[v], single_d, rtol=0, atol=1e-15)
        h = 1e-6
        fd = np.stack(
            [
                (
                    points[v] @ rodrigues_to_matrix(rvecs[v] + h * np.eye(3)[k]).T
                    - points[v] @ rodrigues_to_matrix(rvecs[v] - h * np.eye(3)[k]).T
                )
                / (2 * h)
                for k in range(3)
            ],
            axis=-1,
        )
        np.testing.assert_allclose(single_d, fd, rtol=0, atol=1e-8)
    with pytest.raises(InvalidInputError, match="points"):
        rotate_points_with_jacobian(rvecs, points[:3])
