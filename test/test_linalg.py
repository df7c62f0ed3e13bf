"""Linear least squares of seed section 1.3.1: U x = y, U x = 0, the TLS line."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import ortho_group

from camcal_ros.core import (
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidInputError,
    fit_line_tls,
    solve_homogeneous_least_squares,
    solve_linear_least_squares,
)
from camcal_ros.core.linalg import UnderdeterminedError


def _matrix_with_singular_values(rng, m, singular_values):
    n = len(singular_values)
    Q1 = ortho_group.rvs(m, random_state=rng)[:, :n]
    Q2 = ortho_group.rvs(n, random_state=rng)
    return Q1 @ np.diag(singular_values) @ Q2.T


# --------------------------------------------------------------------------- U x = y


@pytest.mark.parametrize("method", ["auto", "normal", "qr"])
def test_linear_least_squares_matches_lstsq_on_noisy_overdetermined_system(method):
    rng = np.random.default_rng(0)
    U = rng.normal(size=(50, 4)) * [1.0, 10.0, 0.1, 1000.0]  # mixed column units
    y = U @ np.array([1.0, -2.0, 3.0, 0.5]) + rng.normal(scale=0.1, size=50)
    x = solve_linear_least_squares(U, y, method=method)
    x_ref = np.linalg.lstsq(U, y, rcond=None)[0]
    np.testing.assert_allclose(x, x_ref, rtol=1e-10)
    # The minimiser satisfies the normal equations U^T (U x - y) = 0 (seed eq. 1.58).
    residual_gradient = U.T @ (U @ x - y)
    assert np.max(np.abs(residual_gradient)) <= 1e-9 * np.linalg.norm(U) ** 2 * np.linalg.norm(x)


def test_square_nonsingular_system_gives_the_inverse():
    # Seed after 1.60: for square non-singular U, U^+ = U^-1.
    rng = np.random.default_rng(1)
    U = rng.normal(size=(5, 5))
    y = rng.normal(size=5)
    np.testing.assert_allclose(solve_linear_least_squares(U, y), np.linalg.solve(U, y), rtol=1e-10)


def test_multiple_right_hand_sides():
    rng = np.random.default_rng(2)
    U = rng.normal(size=(20, 3))
    Y = rng.normal(size=(20, 4))
    X = solve_linear_least_squares(U, Y)
    assert X.shape == (3, 4)
    for j in range(4):
        np.testing.assert_allclose(X[:, j], solve_linear_least_squares(U, Y[:, j]), rtol=1e-12)


def test_auto_falls_back_to_qr_when_normal_equations_lose_accuracy():
    # cond(U) = 1e6 (not curable by column scaling): the normal equations square it
    # to 1e12 and keep ~4 digits; QR keeps ~10. With y = U x_true exactly, the
    # error of x is pure rounding, so it shows the difference.
    rng = np.random.default_rng(3)
    U = _matrix_with_singular_values(rng, 40, np.logspace(0, -6, 5))
    x_true = rng.normal(size=5)
    y = U @ x_true
    error_auto = np.linalg.norm(solve_linear_least_squares(U, y) - x_true) / np.linalg.norm(x_true)
    error_qr = np.linalg.norm(solve_linear_least_squares(U, y, method="qr") - x_true) / np.linalg.norm(x_true)
    error_normal = np.linalg.norm(solve_linear_least_squares(U, y, method="normal") - x_true) / np.linalg.norm(x_true)
    assert error_auto == error_qr
    assert error_qr < 1e-8  # ~cond * eps = 2e-10
    assert error_normal > 100 * error_qr  # ~cond^2 * eps = 2e-4


@pytest.mark.parametrize("method", ["auto", "normal", "qr"])
def test_rank_deficient_design_raises_degenerate(method):
    rng = np.random.default_rng(4)
    U = rng.normal(size=(10, 3))
    U[:, 2] = 2.0 * U[:, 0] - U[:, 1]  # column 2 carries no new information
    with pytest.raises(DegenerateGeometryError, match="rank"):
        solve_linear_least_squares(U, rng.normal(size=10), method=method)


def test_zero_column_names_the_unknown():
    U = np.ones((4, 2))
    U[:, 1] = 0.0
    with pytest.raises(DegenerateGeometryError, match=r"\[1\]"):
        solve_linear_least_squares(U, np.ones(4))


def test_fewer_equations_than_unknowns_is_insufficient_and_degenerate():
    with pytest.raises(UnderdeterminedError) as info:
        solve_linear_least_squares(np.ones((2, 3)), np.ones(2))
    assert isinstance(info.value, InsufficientDataError)
    assert isinstance(info.value, DegenerateGeometryError)


@pytest.mark.parametrize(
    "U, y",
    [
        (np.ones(3), np.ones(3)),  # U not 2-D
        (np.ones((3, 2)), np.ones(4)),  # y length mismatch
        (np.array([[1.0, np.nan], [0.0, 1.0], [1.0, 1.0]]), np.ones(3)),
        (np.eye(3), np.array([1.0, np.inf, 0.0])),
    ],
)
def test_invalid_inputs_are_rejected(U, y):
    with pytest.raises(InvalidInputError):
        solve_linear_least_squares(U, y)


def test_unknown_method_is_rejected():
    with pytest.raises(InvalidInputError, match="method"):
        solve_linear_least_squares(np.eye(2), np.ones(2), method="cholesky")


# --------------------------------------------------------------------------- U x = 0


def test_homogeneous_solution_is_the_smallest_eigenvector_of_UtU():
    # Seed eqs. 1.63-1.71: x = e_1 of U^T U, min |U x|^2 = lambda_1.
    rng = np.random.default_rng(5)
    U = rng.normal(size=(30, 6))
    x, min_value = solve_homogeneous_least_squares(U)
    eigenvalues, eigenvectors = np.linalg.eigh(U.T @ U)
    assert np.linalg.norm(x) == pytest.approx(1.0, abs=1e-14)
    assert min_value == pytest.approx(eigenvalues[0], rel=1e-10)
    assert abs(x @ eigenvectors[:, 0]) == pytest.approx(1.0, abs=1e-12)
    assert np.sum((U @ x) ** 2) == pytest.approx(min_value, rel=1e-10)
    # Seed eq. 1.71: no other unit vector does better.
    trials = rng.normal(size=(1000, 6))
    trials /= np.linalg.norm(trials, axis=1, keepdims=True)
    assert np.all(np.sum((trials @ U.T) ** 2, axis=1) >= min_value)
    # Deterministic sign: the largest component is positive.
    assert x[np.argmax(np.abs(x))] > 0


def test_homogeneous_recovers_an_exact_null_vector():
    rng = np.random.default_rng(6)
    x_true = rng.normal(size=5)
    x_true /= np.linalg.norm(x_true)
    U = rng.normal(size=(12, 5))
    U -= np.outer(U @ x_true, x_true)  # every row orthogonal to x_true
    x, min_value = solve_homogeneous_least_squares(U)
    assert abs(x @ x_true) == pytest.approx(1.0, abs=1e-12)
    assert min_value < 1e-24


def test_homogeneous_underdetermined_returns_a_null_vector():
    rng = np.random.default_rng(7)
    U = rng.normal(size=(2, 4))
    x, min_value = solve_homogeneous_least_squares(U)
    np.testing.assert_allclose(U @ x, 0.0, atol=1e-12)
    assert min_value == 0.0


def test_homogeneous_rejects_single_column():
    with pytest.raises(InvalidInputError):
        solve_homogeneous_least_squares(np.ones((3, 1)))


# --------------------------------------------------------------------------- TLS line


def _line_points(rng, a, b, d, n, noise):
    tangent = np.array([-b, a])
    s = rng.uniform(-5, 5, size=n)
    offsets = rng.normal(scale=noise, size=n) if noise else np.zeros(n)
    return d * np.array([a, b]) + s[:, None] * tangent + offsets[:, None] * np.array([a, b])


def test_tls_line_exact_points():
    rng = np.random.default_rng(8)
    angle = 0.7
    a, b, d = np.cos(angle), np.sin(angle), 2.5
    a_hat, b_hat, d_hat = fit_line_tls(_line_points(rng, a, b, d, 20, 0.0))
    assert a_hat**2 + b_hat**2 == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose([a_hat, b_hat, d_hat], [a, b, d], atol=1e-12)


def test_tls_fits_a_vertical_line_where_y_on_x_regression_cannot():
    # x = 3: ordinary y = m x + c least squares has no finite slope; TLS is fine.
    rng = np.random.default_rng(9)
    y = rng.uniform(-1, 1, size=15)
    points = np.column_stack([3.0 + rng.normal(scale=1e-3, size=15), y])
    a, b, d = fit_line_tls(points)
    assert abs(a) == pytest.approx(1.0, abs=1e-5)
    assert d == pytest.approx(3.0, abs=2e-3)


def test_tls_noisy_line_minimises_perpendicular_error():
    rng = np.random.default_rng(10)
    angle = -1.2
    a0, b0, d0 = np.cos(angle), np.sin(angle), 1.0
    points = _line_points(rng, a0, b0, d0, 200, 0.05)
    a, b, d = fit_line_tls(points)
    # 200 points over 10 units with 0.05 noise: direction std ~ 0.05/(10/sqrt(12)*sqrt(200)) ~ 1.2e-3 rad.
    assert abs(np.arctan2(b, a) - angle) < 6e-3
    assert d == pytest.approx(d0, abs=0.02)

    def error(a_, b_, d_):
        return np.sum((points @ np.array([a_, b_]) - d_) ** 2)  # seed eq. 1.73

    best = error(a, b, d)
    for da in (-1e-3, 1e-3):
        for dd in (-1e-3, 1e-3):
            ang = np.arctan2(b, a) + da
            assert error(np.cos(ang), np.sin(ang), d + dd) > best


def test_tls_sign_convention_d_non_negative():
    points = np.array([[0.0, -1.0], [1.0, -1.0], [2.0, -1.0]])  # y = -1
    a, b, d = fit_line_tls(points)
    assert d == pytest.approx(1.0)
    assert (a, b) == pytest.approx((0.0, -1.0))


@pytest.mark.parametrize(
    "points, match",
    [
        (np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]), "coincide"),
        (np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]), "isotropic"),
    ],
)
def test_tls_degenerate_point_sets(points, match):
    with pytest.raises(DegenerateGeometryError, match=match):
        fit_line_tls(points)


def test_tls_needs_two_points():
    with pytest.raises(UnderdeterminedError):
        fit_line_tls(np.array([[1.0, 2.0]]))
