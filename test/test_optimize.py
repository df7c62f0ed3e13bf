"""Gauss-Newton (seed eq. 1.97) and Levenberg-Marquardt (seed eq. 1.98)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import least_squares

from camcal_ros.core import InvalidInputError, OptimizeResult, gauss_newton, levenberg_marquardt
from camcal_ros.core.optimize import newton_least_squares, newton_system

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


# --------------------------------------------------------------------------- Newton (seed eqs. 1.85, 1.95)


class Recorder:
    """Wraps a residual function and keeps every point it was evaluated at (the iterates)."""

    def __init__(self, fn):
        self.fn = fn
        self.points = []

    def __call__(self, x, *args):
        self.points.append(np.array(x, dtype=float))
        return self.fn(x, *args)


def test_newton_system_square_root_of_two_error_is_squared_each_step():
    """f(x) = x^2 - 2: Newton's error obeys e_{k+1} = e_k^2 / (2 x_k) exactly (quadratic convergence)."""
    f = Recorder(lambda x: np.array([x[0] ** 2 - 2.0]))
    result = newton_system(f, [1.0], lambda x: np.array([[2.0 * x[0]]]), ftol=0.0, xtol=1e-15)
    assert result.success and result.method == "newton_system", result.message
    assert result.x[0] == pytest.approx(np.sqrt(2.0), abs=1e-15)
    iterates = [p[0] for p in f.points]
    errors = [x - np.sqrt(2.0) for x in iterates]
    checked = 0
    for k in range(len(errors) - 1):
        if abs(errors[k + 1]) > 1e-9:  # rounding (~3e-16 in x) stays below 1e-6 of the error
            assert errors[k + 1] / errors[k] ** 2 == pytest.approx(1.0 / (2.0 * iterates[k]), rel=1e-6), k
            checked += 1
    assert checked >= 3
    assert result.iterations <= 6  # 1 -> 1.5 -> 1.4167 -> 1.414216 -> 1.41421356237469 -> sqrt(2)


def test_newton_system_three_equations_known_root_with_digits_doubling():
    # x + y + z = 6, xyz = 6, x^2 + y^2 + z^2 = 14: the root near the start is (1, 2, 3).
    def f(x):
        return np.array([x.sum() - 6.0, np.prod(x) - 6.0, x @ x - 14.0])

    def J(x):
        return np.array([[1.0, 1.0, 1.0], [x[1] * x[2], x[0] * x[2], x[0] * x[1]], 2.0 * x])

    recorder = Recorder(f)
    result = newton_system(recorder, [0.8, 2.3, 2.9], J, ftol=1e-14)
    assert result.success and result.status == 4, result.message
    np.testing.assert_allclose(result.x, [1.0, 2.0, 3.0], atol=1e-13)
    errors = [np.max(np.abs(p - [1.0, 2.0, 3.0])) for p in recorder.points]
    late = [(a, b) for a, b in zip(errors, errors[1:]) if 1e-12 < b and a < 0.05]
    assert late, errors
    for a, b in late:  # correct digits (nearly) double: -log10 e_{k+1} >= 1.7 (-log10 e_k)
        assert np.log10(b) <= 1.7 * np.log10(a), errors
    # forward-difference Jacobian: same root
    numeric = newton_system(f, [0.8, 2.3, 2.9], ftol=1e-12)
    np.testing.assert_allclose(numeric.x, result.x, atol=1e-10)


def test_newton_system_singular_jacobian_is_a_clear_failure():
    # Two copies of one equation: J = [[1, 1], [2, 2]] everywhere; no unique step exists.
    result = newton_system(lambda x: np.array([x[0] + x[1] - 2.0, 2.0 * x[0] + 2.0 * x[1] - 4.5]), [0.0, 0.0],
                           lambda x: np.array([[1.0, 1.0], [2.0, 2.0]]))  # fmt: skip
    assert not result.success and result.status == -4
    assert "Jacobian is singular" in result.message and "condition number" in result.message
    np.testing.assert_array_equal(result.x, [0.0, 0.0])  # no step taken


def test_newton_system_refuses_non_square_systems():
    with pytest.raises(InvalidInputError, match="square systems.*3 values for 2 unknowns.*newton_least_squares"):
        newton_system(lambda x: np.array([x[0], x[1], x[0] + x[1]]), [1.0, 1.0])


def _large_residual_problem():
    """y = exp(a t) fitted to data it cannot follow: the residuals stay large at the minimum."""
    t = np.array([1.0, 2.0, 3.0])
    y = np.array([2.0, 4.0, -1.0])  # the -1 no exponential reaches: cost ~7 at the minimum

    def f(p):
        return np.exp(p[0] * t) - y

    def J(p):
        return (t * np.exp(p[0] * t))[:, None]

    def Hs(p):
        return (t**2 * np.exp(p[0] * t))[:, None, None]

    return f, J, Hs


def test_full_hessian_newton_converges_quadratically_where_gauss_newton_is_linear():
    """Seed's point after eq. 1.97: Gauss-Newton neglects sum f_i H_i, exact only for small residuals."""
    f, J, Hs = _large_residual_problem()
    newton_points, gn_points = Recorder(f), Recorder(f)
    newton = newton_least_squares(newton_points, [0.5], J, Hs, gtol=1e-13, ftol=0.0, xtol=0.0)
    gn = gauss_newton(gn_points, [0.5], J, gtol=1e-13, ftol=0.0, xtol=0.0, max_iterations=200)
    assert newton.success and gn.success, (newton.message, gn.message)
    # The same minimum; Gauss-Newton's linear tail stalls once the cost stops changing in
    # floating point (gradient ~1e-7 there), Newton's ends at a gradient of ~1e-15.
    assert newton.x[0] == pytest.approx(gn.x[0], abs=1e-7)
    assert newton.optimality < 1e-12 and newton.optimality < 1e-3 * gn.optimality
    assert newton.cost > 5.0
    x_star = newton.x[0]
    e_newton = [abs(p[0] - x_star) for p in newton_points.points]
    e_gn = [abs(p[0] - x_star) for p in gn_points.points]
    # Newton: e_{k+1} / e_k^2 bounded; Gauss-Newton: e_{k+1} / e_k tends to a constant in (0, 1)
    newton_ratios = [b / a**2 for a, b in zip(e_newton, e_newton[1:]) if b > 1e-12]
    gn_ratios = [b / a for a, b in zip(e_gn, e_gn[1:]) if b > 1e-10]
    assert newton_ratios and max(newton_ratios) < 50.0, newton_ratios
    assert 0.05 < gn_ratios[-1] < 0.95 and gn_ratios[-1] == pytest.approx(gn_ratios[-2], rel=0.05), gn_ratios
    assert newton.iterations * 2 < gn.iterations  # 8 against 23 here


def test_newton_least_squares_matches_levenberg_marquardt_with_analytic_or_difference_hessians():
    t, y, truth = _decay_data(3)

    def hessians(p, t, y):
        e = np.exp(-p[1] * t)
        H = np.zeros((t.size, 3, 3))
        H[:, 0, 1] = H[:, 1, 0] = -t * e
        H[:, 1, 1] = p[0] * t**2 * e
        return H

    reference = levenberg_marquardt(decay_residuals, [2.0, 1.0, 0.4], decay_jacobian, args=(t, y), **TIGHT)
    analytic = newton_least_squares(decay_residuals, [2.0, 1.0, 0.4], decay_jacobian, hessians, args=(t, y))
    differences = newton_least_squares(decay_residuals, [2.0, 1.0, 0.4], decay_jacobian, args=(t, y), gtol=1e-10)
    for result in (analytic, differences):
        assert result.success and result.method == "newton_least_squares", result.message
        np.testing.assert_allclose(result.x, reference.x, rtol=1e-9)
    np.testing.assert_allclose(analytic.x, truth, rtol=0.05)


def test_newton_least_squares_singular_hessian_and_non_minimum_are_named():
    # x1 appears in no residual: the Hessian has a zero row and column.
    singular = newton_least_squares(lambda x: np.array([x[0] - 1.0, x[0] + 1.0]), [0.5, 0.0],
                                    lambda x: np.array([[1.0, 0.0], [1.0, 0.0]]),
                                    lambda x: np.zeros((2, 2, 2)))  # fmt: skip
    assert not singular.success and singular.status == -5 and "Hessian" in singular.message
    # f = x^2 - 1: 1/2 f^2 has a local maximum at x = 0; started beside it, Newton climbs there.
    climb = newton_least_squares(lambda x: np.array([x[0] ** 2 - 1.0]), [0.1], lambda x: np.array([[2.0 * x[0]]]),
                                 lambda x: np.array([[[2.0]]]))  # fmt: skip
    assert climb.x[0] == pytest.approx(0.0, abs=1e-12)
    assert not climb.success and climb.status == -6 and "not a minimum" in climb.message
    # started on the right side, the same problem gives its minimum x = 1
    good = newton_least_squares(lambda x: np.array([x[0] ** 2 - 1.0]), [0.8], lambda x: np.array([[2.0 * x[0]]]),
                                lambda x: np.array([[[2.0]]]))  # fmt: skip
    assert good.success and good.x[0] == pytest.approx(1.0, abs=1e-12)  # gtol 1e-12 on 2 x f
    with pytest.raises(InvalidInputError, match=r"residual_hessians_fn must return shape \(m, n, n\) = \(1, 1, 1\)"):
        newton_least_squares(lambda x: np.array([x[0] ** 2 - 1.0]), [0.8], None, lambda x: np.zeros((2, 2)))
