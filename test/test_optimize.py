"""Gauss-Newton (seed eq. 1.97) and Levenberg-Marquardt (seed eq. 1.98)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import least_squares

from camcal_ros.core import InvalidInputError, OptimizeResult, gauss_newton, levenberg_marquardt

TIGHT = {"ftol": 1e-15, "xtol": 1e-15, "gtol": 1e-15}
SOLVERS = [gauss_newton, levenberg_marquardt]


# --------------------------------------------------------------------------- problems


def rosenbrock(x):
    # 1/2 |f|^2 = 1/2 (100 (x1 - x0^2)^2 + (1 - x0)^2): minimum 0 at (1, 1).
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosenbrock_jacobian(x):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


def _decay_data(seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 60)
    truth = np.array([2.5, 1.3, 0.5])  # amplitude, rate (1/s), offset
    y = truth[0] * np.exp(-truth[1] * t) + truth[2] + rng.normal(scale=0.02, size=t.size)
    return t, y, truth


def decay_residuals(p, t, y):
    return p[0] * np.exp(-p[1] * t) + p[2] - y


def decay_jacobian(p, t, y):
    e = np.exp(-p[1] * t)
    return np.column_stack([e, -p[0] * t * e, np.ones_like(t)])


# --------------------------------------------------------------------------- known minima


@pytest.mark.parametrize("solver", SOLVERS)
def test_rosenbrock_reaches_its_minimum(solver):
    result = solver(rosenbrock, [-1.2, 1.0], rosenbrock_jacobian, **TIGHT)
    assert result.success, result.message
    np.testing.assert_allclose(result.x, [1.0, 1.0], atol=1e-10)
    assert result.cost < 1e-20


@pytest.mark.parametrize("solver", SOLVERS)
def test_curve_fit_recovers_parameters_and_agrees_with_scipy_lm(solver):
    t, y, truth = _decay_data()
    x0 = np.array([1.0, 0.5, 0.0])
    result = solver(decay_residuals, x0, decay_jacobian, args=(t, y), **TIGHT)
    reference = least_squares(
        decay_residuals, x0, jac=decay_jacobian, args=(t, y), method="lm", ftol=1e-15, xtol=1e-15, gtol=1e-15
    )
    assert result.success, result.message
    # Same local minimum. MINPACK stops here with max|J^T f| ~ 4e-9, which moves x
    # by ~1e-9 relative (parameter std from the noise is ~1e-2): agreement to 1e-8,
    # and ours is at least as stationary.
    np.testing.assert_allclose(result.x, reference.x, rtol=1e-8)
    assert result.cost == pytest.approx(reference.cost, rel=1e-12)
    assert result.optimality <= np.max(np.abs(reference.jac.T @ reference.fun))
    # And it is the truth to within the noise (0.02 on 60 samples: ~1-3 % here).
    np.testing.assert_allclose(result.x, truth, rtol=0.05)
    # The returned Jacobian and gradient belong to the returned x.
    np.testing.assert_allclose(result.jac, decay_jacobian(result.x, t, y), rtol=1e-14)
    np.testing.assert_allclose(result.fun, decay_residuals(result.x, t, y), rtol=1e-14, atol=1e-16)
    assert result.optimality == pytest.approx(np.max(np.abs(result.jac.T @ result.fun)))


def test_finite_difference_jacobian_reaches_the_same_minimum():
    t, y, _ = _decay_data(1)
    analytic = levenberg_marquardt(decay_residuals, [1.0, 0.5, 0.0], decay_jacobian, args=(t, y), **TIGHT)
    numeric = levenberg_marquardt(decay_residuals, [1.0, 0.5, 0.0], None, args=(t, y), gtol=1e-9)
    assert numeric.success, numeric.message
    # Forward differences are accurate to ~sqrt(eps); the minimiser moves far less.
    np.testing.assert_allclose(numeric.x, analytic.x, rtol=1e-6)


def test_marquardt_scaling_handles_badly_scaled_parameters():
    # The rate is in 1/ms here (1000x smaller numbers): same problem, other units.
    t, y, _ = _decay_data(2)

    def residuals(p):
        return decay_residuals([p[0], 1e3 * p[1], p[2]], t, y)

    def jacobian(p):
        J = decay_jacobian([p[0], 1e3 * p[1], p[2]], t, y)
        J[:, 1] *= 1e3
        return J

    reference = least_squares(residuals, [1.0, 5e-4, 0.0], jac=jacobian, method="lm", **TIGHT)
    for scaling in ("identity", "marquardt"):
        result = levenberg_marquardt(residuals, [1.0, 5e-4, 0.0], jacobian, scaling=scaling, **TIGHT)
        assert result.success, (scaling, result.message)
        np.testing.assert_allclose(result.x, reference.x, rtol=1e-8)


# --------------------------------------------------------------------------- rank deficiency


def product_residuals(x):
    # Only x0 * x1 matters: J = [x1, x0] * (1, 3, 0.5)^T has rank 1 everywhere.
    r = x[0] * x[1] - 2.0
    return np.array([r, 3.0 * r, 0.5 * r])


def product_jacobian(x):
    return np.outer([1.0, 3.0, 0.5], [x[1], x[0]])


def test_rank_deficient_problem_gauss_newton_fails_levenberg_marquardt_succeeds():
    gn = gauss_newton(product_residuals, [1.0, 1.0], product_jacobian)
    assert not gn.success
    assert gn.status == -1
    assert "rank deficient" in gn.message
    np.testing.assert_array_equal(gn.x, [1.0, 1.0])  # no step was taken

    lm = levenberg_marquardt(product_residuals, [1.0, 1.0], product_jacobian, **TIGHT)
    assert lm.success, lm.message
    assert lm.x[0] * lm.x[1] == pytest.approx(2.0, abs=1e-10)
    # The damping keeps the step in the row space of J: x moves along (1, 1) only.
    assert lm.x[0] == pytest.approx(lm.x[1], abs=1e-12)


# --------------------------------------------------------------------------- stopping criteria, result


@pytest.mark.parametrize("solver", SOLVERS)
def test_start_at_the_minimum_stops_on_the_gradient(solver):
    result = solver(rosenbrock, [1.0, 1.0], rosenbrock_jacobian)
    assert result.status == 1
    assert result.iterations == 0
    assert result.success


@pytest.mark.parametrize("solver", SOLVERS)
def test_iteration_cap_reports_failure(solver):
    t, y, _ = _decay_data()
    result = solver(decay_residuals, [1.0, 0.5, 0.0], decay_jacobian, args=(t, y), max_iterations=1, **TIGHT)
    assert result.status == 0
    assert not result.success
    assert "maximum number of iterations" in result.message


def test_cost_tolerance_stops_before_the_step_tolerance():
    t, y, _ = _decay_data()
    loose = levenberg_marquardt(
        decay_residuals, [1.0, 0.5, 0.0], decay_jacobian, args=(t, y), ftol=1e-3, xtol=0.0, gtol=0.0
    )
    assert loose.status == 2
    tight = levenberg_marquardt(decay_residuals, [1.0, 0.5, 0.0], decay_jacobian, args=(t, y), **TIGHT)
    assert loose.iterations < tight.iterations
    assert loose.cost >= tight.cost


def test_result_is_frozen_and_its_arrays_read_only():
    result = levenberg_marquardt(rosenbrock, [-1.2, 1.0], rosenbrock_jacobian)
    assert isinstance(result, OptimizeResult)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.x = np.zeros(2)
    with pytest.raises(ValueError):
        result.x[0] = 5.0
    assert result.rms == pytest.approx(np.sqrt(np.mean(result.fun**2)))
    assert result.method == "levenberg_marquardt"
    assert result.damping is not None and result.damping > 0


def test_plain_callables_and_lists_are_accepted():
    result = gauss_newton(lambda x: [x[0] - 3.0, 2.0 * (x[1] + 1.0)], [0, 0], lambda x: [[1.0, 0.0], [0.0, 2.0]])
    np.testing.assert_allclose(result.x, [3.0, -1.0], atol=1e-14)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"residual_fn": None}, "residual_fn"),
        ({"x0": [[1.0, 2.0]]}, "x0"),
        ({"x0": [np.nan, 1.0]}, "x0"),
        ({"jacobian_fn": lambda x: np.zeros((3, 2))}, "jacobian_fn"),
        ({"ftol": -1.0}, "ftol"),
        ({"max_iterations": -1}, "max_iterations"),
    ],
)
@pytest.mark.parametrize("solver", SOLVERS)
def test_invalid_arguments_are_named(solver, kwargs, match):
    arguments = {"residual_fn": rosenbrock, "x0": [-1.2, 1.0], "jacobian_fn": rosenbrock_jacobian}
    arguments.update(kwargs)
    with pytest.raises(InvalidInputError, match=match):
        solver(**arguments)


def test_invalid_levenberg_marquardt_options():
    with pytest.raises(InvalidInputError, match="scaling"):
        levenberg_marquardt(rosenbrock, [0.0, 0.0], rosenbrock_jacobian, scaling="diag")
    with pytest.raises(InvalidInputError, match="initial_damping"):
        levenberg_marquardt(rosenbrock, [0.0, 0.0], rosenbrock_jacobian, initial_damping=0.0)
