"""Dense non-linear systems and least squares: Newton, Gauss-Newton, Levenberg-Marquardt.

All linearise ``f(x + dx) ~ f(x) + J dx`` (seed eq. 1.84) for the residual vector
``f`` (m,) of the parameters ``x`` (n,).

* Newton for square systems (seed eq. 1.85), :func:`newton_system`: ``m = n``,
  solve ``J dx = -f`` for ``f(x) = 0``. Quadratic convergence near a root with a
  nonsingular ``J``; a singular ``J`` gives no step.
* Newton on the gradient (seed eqs. 1.86-1.95), :func:`newton_least_squares`:
  ``m >= n`` is allowed; a minimum of ``1/2 |f|^2`` is a zero of its gradient
  ``J^T f``, whose Jacobian is the full Hessian ``J^T J + sum_i f_i H_i`` (1.94)
  with ``H_i`` the Hessian of ``f_i``. Quadratic convergence even for large
  residuals, where Gauss-Newton is only linear; it finds any stationary point,
  so the result says whether it is a minimum.

The least-squares solvers below minimise ``F(x) = 1/2 |f(x)|^2``:

* Gauss-Newton (seed eq. 1.97) takes the full step ``J^T J dx = -J^T f``. It is
  Newton's method on the gradient (1.95) with the second-order term dropped, so
  it converges fast near small-residual minima and fails when ``J`` is rank
  deficient (``J^T J`` singular) or far from the solution.
* Levenberg-Marquardt (seed eq. 1.98) solves ``(J^T J + mu D) dx = -J^T f`` and
  adapts the damping ``mu`` every iteration; with ``mu > 0`` the system is always
  positive definite, so it also works with a rank-deficient ``J``.

The cost reported is ``1/2 |f|^2`` (scipy's convention); the seed's ``E = |f|^2``
is twice that. The API is deliberately plain: callables of a numpy vector that
return numpy arrays, as ``scipy.optimize.least_squares`` takes them.

Damping schedule of :func:`levenberg_marquardt` (Nielsen 1999; Madsen, Nielsen &
Tingleff, *Methods for non-linear least squares problems*, 2004, alg. 3.16):
``mu_0 = tau * max(diag(J^T J))`` for ``D = I`` (``mu_0 = tau`` for Marquardt's
``D = diag(J^T J)``), ``tau = initial_damping``. The gain ratio
``rho = (F(x) - F(x + dx)) / (L(0) - L(dx))`` compares the actual decrease with
the one the linear model ``L`` predicts. A step with ``rho > 0`` is accepted and
``mu *= max(1/3, 1 - (2 rho - 1)^3)``, ``nu = 2`` (a good model shrinks the
damping up to 3x); a rejected step sets ``mu *= nu``, ``nu *= 2`` (the damping
grows ever faster until a step succeeds).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ._arrays import frozen_copy
from .errors import DegenerateGeometryError, InvalidInputError
from .linalg import solve_linear_least_squares

__all__ = [
    "OptimizeResult",
    "newton_system",
    "newton_least_squares",
    "gauss_newton",
    "levenberg_marquardt",
    "finite_difference_jacobian",
]

_log = logging.getLogger(__name__)

#: Status codes (positive = converged, as scipy.optimize.least_squares).
STATUS_MESSAGES = {
    -3: "the linear system for the step could not be solved",
    -2: "the residuals or Jacobian became non-finite",
    -1: "J^T J is singular (the Jacobian is rank deficient); Gauss-Newton cannot take a step",
    0: "the maximum number of iterations was reached",
    1: "gradient tolerance gtol satisfied",
    2: "cost-change tolerance ftol satisfied",
    3: "step tolerance xtol satisfied",
    4: "residual tolerance ftol satisfied (max |f| <= ftol)",
    -4: "the Jacobian is singular; Newton's method for a square system cannot take a step",
    -5: "the Hessian J^T J + sum f_i H_i is singular; Newton's method cannot take a step",
    -6: "converged to a stationary point that is not a minimum (the Hessian is not positive definite)",
}


@dataclass(frozen=True)
class OptimizeResult:
    """Outcome of :func:`newton_system`, :func:`newton_least_squares`, :func:`gauss_newton`
    or :func:`levenberg_marquardt`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Solution (the last accepted iterate).
    cost : float
        ``1/2 |f(x)|^2``.
    fun : ndarray, shape (m,)
        Residuals at ``x``.
    jac : ndarray, shape (m, n)
        Jacobian at ``x`` (as returned by ``jacobian_fn``).
    grad : ndarray, shape (n,)
        ``J^T f`` at ``x``.
    optimality : float
        ``max |grad|``.
    iterations : int
        Jacobian evaluations after the first (outer iterations).
    nfev, njev : int
        Residual and Jacobian evaluations.
    success : bool
        ``status > 0``.
    status : int
        See :data:`STATUS_MESSAGES`.
    message : str
    method : str
        ``"newton_system"``, ``"newton_least_squares"``, ``"gauss_newton"`` or
        ``"levenberg_marquardt"``.
    damping : float or None
        Final ``mu`` (Levenberg-Marquardt only).
    """

    x: np.ndarray
    cost: float
    fun: np.ndarray
    jac: np.ndarray
    grad: np.ndarray
    optimality: float
    iterations: int
    nfev: int
    njev: int
    success: bool
    status: int
    message: str
    method: str
    damping: float | None = None

    @property
    def rms(self) -> float:
        """Root mean square of the residual entries, ``sqrt(2 cost / m)``."""
        return float(np.sqrt(2.0 * self.cost / max(self.fun.size, 1)))


def finite_difference_jacobian(residual_fn: Callable, x: np.ndarray, f0: np.ndarray, args=()) -> np.ndarray:
    """Forward-difference Jacobian ``(m, n)`` of ``residual_fn`` at ``x``.

    ``f0`` is ``residual_fn(x, *args)`` (m,); the step for column ``j`` is
    ``sqrt(eps) * max(1, |x_j|)``, which balances truncation and rounding error
    to about ``sqrt(eps)`` relative accuracy.
    """
    x = np.asarray(x, dtype=float)
    J = np.empty((f0.size, x.size))
    for j in range(x.size):
        h = math.sqrt(np.finfo(float).eps) * max(1.0, abs(x[j]))
        xp = x.copy()
        xp[j] += h
        h = xp[j] - x[j]  # the step actually representable
        J[:, j] = (np.asarray(residual_fn(xp, *args), dtype=float).ravel() - f0) / h
    return J


class _Problem:
    """Validated callables with evaluation counters."""

    def __init__(self, residual_fn, jacobian_fn, x0, args):
        if not callable(residual_fn):
            raise InvalidInputError("residual_fn must be callable: residual_fn(x, *args) -> (m,) array")
        if jacobian_fn is not None and not callable(jacobian_fn):
            raise InvalidInputError("jacobian_fn must be callable (jacobian_fn(x, *args) -> (m, n)) or None")
        x0 = np.array(x0, dtype=float)
        if x0.ndim != 1 or x0.size == 0:
            raise InvalidInputError(f"x0 must be a non-empty 1-D array, got shape {x0.shape}")
        if not np.all(np.isfinite(x0)):
            raise InvalidInputError("x0 contains NaN or infinite values")
        self.residual_fn = residual_fn
        self.jacobian_fn = jacobian_fn
        self.args = tuple(args)
        self.x0 = x0
        self.nfev = 0
        self.njev = 0
        self.m: int | None = None

    def start(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x0`` (a copy), ``f(x0)`` and ``J(x0)``: where both solvers begin."""
        x = self.x0.copy()
        f = self.residuals(x)
        return x, f, self.jacobian(x, f)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        self.nfev += 1
        f = np.asarray(self.residual_fn(x, *self.args), dtype=float)
        if f.ndim != 1:
            raise InvalidInputError(f"residual_fn must return a 1-D array, got shape {f.shape}")
        if self.m is None:
            if f.size == 0:
                raise InvalidInputError("residual_fn returned no residuals")
            self.m = f.size
        elif f.size != self.m:
            raise InvalidInputError(f"residual_fn returned {f.size} residuals, earlier {self.m}")
        return f

    def jacobian(self, x: np.ndarray, f: np.ndarray) -> np.ndarray:
        self.njev += 1
        if self.jacobian_fn is None:
            J = finite_difference_jacobian(self.residual_fn, x, f, self.args)
            self.nfev += x.size
        else:
            J = np.asarray(self.jacobian_fn(x, *self.args), dtype=float)
        if J.shape != (f.size, x.size):
            raise InvalidInputError(f"jacobian_fn must return shape (m, n) = ({f.size}, {x.size}), got {J.shape}")
        return J


def _check_tolerances(ftol, xtol, gtol, max_iterations):
    for name, value in (("ftol", ftol), ("xtol", xtol), ("gtol", gtol)):
        if not (isinstance(value, (int, float)) and value >= 0 and math.isfinite(value)):
            raise InvalidInputError(f"{name} must be a finite number >= 0, got {value!r}")
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 0):
        raise InvalidInputError(f"max_iterations must be an integer >= 0, got {max_iterations!r}")


def _result(problem, x, f, J, iterations, status, method, damping=None, detail=""):
    g = J.T @ f
    message = STATUS_MESSAGES[status] + (f" ({detail})" if detail else "")
    return OptimizeResult(
        x=frozen_copy(x),
        cost=float(0.5 * f @ f),
        fun=frozen_copy(f),
        jac=frozen_copy(J),
        grad=frozen_copy(g),
        optimality=float(np.max(np.abs(g))),
        iterations=int(iterations),
        nfev=problem.nfev,
        njev=problem.njev,
        success=status > 0,
        status=int(status),
        message=message,
        method=method,
        damping=None if damping is None else float(damping),
    )


def _final_result(problem, x, f, J, iterations, gtol, method, damping=None):
    """Result when ``max_iterations`` ran out: converged (1) only if the gradient test holds there."""
    status = 1 if np.max(np.abs(J.T @ f)) <= gtol else 0
    return _result(problem, x, f, J, iterations, status, method, damping)


def _finite(*arrays) -> bool:
    return all(np.all(np.isfinite(a)) for a in arrays)


# --------------------------------------------------------------------------- full steps


class _StepFailed(Exception):
    """A step could not be computed; ``status`` and ``detail`` go into the result."""

    def __init__(self, status: int, detail: str = ""):
        super().__init__(detail)
        self.status, self.detail = status, detail


def _full_steps(problem, x, f, J, step, finish, method, ftol, xtol, gtol, max_iterations) -> OptimizeResult:
    """The undamped iteration of Gauss-Newton (seed eq. 1.97) and Newton (eq. 1.95): ``x <- x + dx``.

    ``step(x, f, J, g) -> dx`` computes the step (raising :class:`_StepFailed`
    when it cannot); there is no line search, as the seed states both methods.
    Stops with status 1 (``max |J^T f| <= gtol``), 2 (cost fell by at most
    ``ftol * cost``), 3 (``|dx| <= xtol * (|x| + xtol)``) or, after
    ``max_iterations``, 1 or 0 by the gradient test, each through
    ``finish(x, f, J, iterations, status)``; a non-finite residual or Jacobian
    is status -2 directly.
    """
    cost = 0.5 * f @ f
    for iteration in range(1, max_iterations + 1):
        g = J.T @ f  # seed eq. 1.90: F(x) = J^T f
        if np.max(np.abs(g)) <= gtol:
            return finish(x, f, J, iteration - 1, 1)
        try:
            dx = step(x, f, J, g)
        except _StepFailed as failed:
            return _result(problem, x, f, J, iteration - 1, failed.status, method, detail=failed.detail)
        x_new = x + dx
        f_new = problem.residuals(x_new)
        if not _finite(f_new):
            return _result(problem, x, f, J, iteration - 1, -2, method)
        cost_new = 0.5 * f_new @ f_new
        step_small = np.linalg.norm(dx) <= xtol * (np.linalg.norm(x) + xtol)
        cost_flat = abs(cost - cost_new) <= ftol * cost
        x, f, cost = x_new, f_new, cost_new
        J = problem.jacobian(x, f)
        if not _finite(J):
            return _result(problem, x, f, J, iteration, -2, method)
        if step_small:
            return finish(x, f, J, iteration, 3)
        if cost_flat:
            return finish(x, f, J, iteration, 2)
    status = 1 if np.max(np.abs(J.T @ f)) <= gtol else 0
    return finish(x, f, J, max_iterations, status)


# --------------------------------------------------------------------------- Newton


def _solve_nonsingular(A: np.ndarray, b: np.ndarray, what: str) -> np.ndarray:
    """``A^-1 b`` for a square ``A``; DegenerateGeometryError when ``A`` is singular to working precision.

    Singular means ``sigma_min <= n * eps * sigma_max``: below that the solve
    returns rounding noise (LAPACK raises only for an exact zero pivot).
    """
    singular_values = np.linalg.svd(A, compute_uv=False)
    if singular_values[0] == 0.0 or singular_values[-1] <= A.shape[0] * np.finfo(float).eps * singular_values[0]:
        condition = math.inf if singular_values[-1] == 0.0 else singular_values[0] / singular_values[-1]
        raise DegenerateGeometryError(f"{what} has condition number {condition:.3g}")
    return scipy.linalg.solve(A, b)


def newton_system(
    residual_fn: Callable,
    x0,
    jacobian_fn: Callable | None = None,
    *,
    args=(),
    ftol: float = 1e-12,
    xtol: float = 1e-12,
    max_iterations: int = 50,
) -> OptimizeResult:
    """Solve the square system ``f(x) = 0`` by Newton's method (seed eq. 1.85).

    Each iteration solves ``J dx = -f`` and sets ``x <- x + dx`` (no line
    search, as the seed states it). Near a root with a nonsingular Jacobian the
    error is squared at every step (quadratic convergence); far from it the
    method may wander, which the seed warns of. It stops when

    * ``max |f| <= ftol`` (status 4),
    * ``|dx| <= xtol * (|x| + xtol)`` (status 3),
    * ``max_iterations`` steps were taken (status 0, failure), or
    * ``J`` is singular (status -4, failure: no unique step) or ``f`` became
      non-finite (-2).

    Parameters
    ----------
    residual_fn : callable
        ``residual_fn(x, *args) -> (n,)``: as many equations as unknowns.
    x0 : array_like, shape (n,)
        Starting point.
    jacobian_fn : callable, optional
        ``jacobian_fn(x, *args) -> (n, n)``; forward differences if ``None``.
    args : tuple
        Extra arguments for both callables.
    ftol : float
        Residual tolerance (units of ``f``).
    xtol : float
        Relative step tolerance.
    max_iterations : int

    Returns
    -------
    OptimizeResult
        ``method = "newton_system"``; ``cost`` is ``1/2 |f|^2``.

    Raises
    ------
    InvalidInputError
        If the system is not square (use :func:`newton_least_squares` for ``m > n``).
    """
    _check_tolerances(ftol, xtol, 0.0, max_iterations)
    method = "newton_system"
    problem = _Problem(residual_fn, jacobian_fn, x0, args)
    x, f, J = problem.start()
    if f.size != x.size:
        raise InvalidInputError(
            f"newton_system solves square systems, but residual_fn returned {f.size} values for {x.size} unknowns; "
            "use newton_least_squares, gauss_newton or levenberg_marquardt for more equations than unknowns"
        )
    if not _finite(f, J):
        return _result(problem, x, f, J, 0, -2, method, detail="at x0")
    for iteration in range(1, max_iterations + 1):
        if np.max(np.abs(f)) <= ftol:
            return _result(problem, x, f, J, iteration - 1, 4, method)
        try:
            dx = _solve_nonsingular(J, -f, "J")  # seed eq. 1.85: J dx = -f
        except DegenerateGeometryError as error:
            return _result(problem, x, f, J, iteration - 1, -4, method, detail=str(error))
        x = x + dx
        f = problem.residuals(x)
        if not _finite(f):
            return _result(problem, x, f, J, iteration, -2, method)
        J = problem.jacobian(x, f)
        if not _finite(J):
            return _result(problem, x, f, J, iteration, -2, method)
        if np.linalg.norm(dx) <= xtol * (np.linalg.norm(x) + xtol):
            return _result(problem, x, f, J, iteration, 3 if np.max(np.abs(f)) > ftol else 4, method)
    status = 4 if np.max(np.abs(f)) <= ftol else 0
    return _result(problem, x, f, J, max_iterations, status, method)


def _finite_difference_hessians(problem: _Problem, x: np.ndarray, m: int) -> np.ndarray:
    """Hessians ``H_i`` (m, n, n) of every residual, central differences of the Jacobian.

    The step ``eps^(1/3) * max(1, |x_j|)`` balances truncation and rounding for
    central differences (error ~ eps^(2/3) relative); the result is symmetrised.
    """
    n = x.size
    H = np.empty((m, n, n))
    for j in range(n):
        h = np.finfo(float).eps ** (1.0 / 3.0) * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        Jp = problem.jacobian(xp, problem.residuals(xp))
        Jm = problem.jacobian(xm, problem.residuals(xm))
        H[:, :, j] = (Jp - Jm) / (xp[j] - xm[j])  # d J[i, k] / d x_j = H_i[k, j]
    return 0.5 * (H + H.transpose(0, 2, 1))


def newton_least_squares(
    residual_fn: Callable,
    x0,
    jacobian_fn: Callable | None = None,
    residual_hessians_fn: Callable | None = None,
    *,
    args=(),
    ftol: float = 1e-12,
    xtol: float = 1e-12,
    gtol: float = 1e-12,
    max_iterations: int = 50,
) -> OptimizeResult:
    """Minimise ``1/2 |f(x)|^2`` by Newton's method on its gradient, full Hessian (seed eq. 1.95).

    A minimum is a zero of the gradient ``g = J^T f`` (seed eqs. 1.86-1.90);
    Newton's method on ``g = 0`` needs its Jacobian, the Hessian of the cost
    (seed eq. 1.94)::

        H = J^T J + sum_i f_i H_i,      H dx = -J^T f      (1.95)

    with ``H_i`` (n, n) the Hessian of residual ``f_i``. Gauss-Newton drops the
    second term (exact only when the residuals vanish at the minimum); keeping
    it restores quadratic convergence for problems with large residuals. Newton
    converges to any stationary point: when the Hessian there is not positive
    definite the result is a failure (status -6) saying so. Stops as
    :func:`gauss_newton` (statuses 1, 2, 3, 0, -2) and with status -5 when
    ``H`` is singular.

    Parameters
    ----------
    residual_fn : callable
        ``residual_fn(x, *args) -> (m,)`` array.
    x0 : array_like, shape (n,)
    jacobian_fn : callable, optional
        ``jacobian_fn(x, *args) -> (m, n)``; forward differences if ``None``.
    residual_hessians_fn : callable, optional
        ``residual_hessians_fn(x, *args) -> (m, n, n)``, the Hessian of every
        residual; central differences of ``jacobian_fn`` if ``None`` (2 n extra
        Jacobians per iteration; give ``jacobian_fn`` analytically then, or the
        second derivatives are only good to ~1e-5).
    args : tuple
    ftol, xtol, gtol : float
        As :func:`gauss_newton`.
    max_iterations : int

    Returns
    -------
    OptimizeResult
        ``method = "newton_least_squares"``.
    """
    _check_tolerances(ftol, xtol, gtol, max_iterations)
    if residual_hessians_fn is not None and not callable(residual_hessians_fn):
        raise InvalidInputError("residual_hessians_fn must be callable (x, *args) -> (m, n, n) or None")
    method = "newton_least_squares"
    problem = _Problem(residual_fn, jacobian_fn, x0, args)
    x, f, J = problem.start()
    if not _finite(f, J):
        return _result(problem, x, f, J, 0, -2, method, detail="at x0")

    def hessian(x: np.ndarray, f: np.ndarray, J: np.ndarray) -> np.ndarray:
        if residual_hessians_fn is None:
            Hs = _finite_difference_hessians(problem, x, f.size)
        else:
            Hs = np.asarray(residual_hessians_fn(x, *problem.args), dtype=float)
            if Hs.shape != (f.size, x.size, x.size):
                raise InvalidInputError(
                    f"residual_hessians_fn must return shape (m, n, n) = ({f.size}, {x.size}, {x.size}), got {Hs.shape}"
                )
        H = J.T @ J + np.einsum("i,ijk->jk", f, Hs)  # seed eq. 1.94
        return 0.5 * (H + H.T)

    def stationary(x: np.ndarray, f: np.ndarray, J: np.ndarray, iterations: int, status: int) -> OptimizeResult:
        # Newton's step zeroes the gradient whatever its curvature: say whether this is a minimum.
        if status > 0:
            H = hessian(x, f, J)
            if not (_finite(H) and np.min(np.linalg.eigvalsh(H)) > 0.0):
                smallest = float(np.min(np.linalg.eigvalsh(H))) if _finite(H) else math.nan
                return _result(problem, x, f, J, iterations, -6, method, detail=f"smallest eigenvalue {smallest:.3g}")
        return _result(problem, x, f, J, iterations, status, method)

    def newton_step(x: np.ndarray, f: np.ndarray, J: np.ndarray, g: np.ndarray) -> np.ndarray:
        H = hessian(x, f, J)
        if not _finite(H):
            raise _StepFailed(-2, "in the Hessian")
        try:
            return _solve_nonsingular(H, -g, "the Hessian")  # seed eq. 1.95
        except DegenerateGeometryError as error:
            raise _StepFailed(-5, str(error)) from None

    return _full_steps(problem, x, f, J, newton_step, stationary, method, ftol, xtol, gtol, max_iterations)


# --------------------------------------------------------------------------- Gauss-Newton


def gauss_newton(
    residual_fn: Callable,
    x0,
    jacobian_fn: Callable | None = None,
    *,
    args=(),
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    max_iterations: int = 100,
    linear_solver: str = "normal",
) -> OptimizeResult:
    """Minimise ``1/2 |f(x)|^2`` by Gauss-Newton, full steps (seed eq. 1.97).

    Each iteration solves ``J^T J dx = -J^T f`` and sets ``x <- x + dx``, with no
    line search, as the seed states it. It stops when

    * ``max |J^T f| <= gtol`` (status 1),
    * the cost fell by at most ``ftol * cost`` in the last step (status 2),
    * ``|dx| <= xtol * (|x| + xtol)`` (status 3),
    * ``max_iterations`` steps were taken (status 0, failure), or
    * ``J^T J`` is singular (status -1, failure) or ``f`` became non-finite (-2).

    Parameters
    ----------
    residual_fn : callable
        ``residual_fn(x, *args) -> (m,)`` array.
    x0 : array_like, shape (n,)
        Starting point.
    jacobian_fn : callable, optional
        ``jacobian_fn(x, *args) -> (m, n)``; forward differences if ``None``.
    args : tuple
        Extra arguments for both callables.
    ftol, xtol, gtol : float
        Tolerances as above.
    max_iterations : int
        Upper bound on steps.
    linear_solver : {"normal", "qr", "auto"}
        How the step is solved (see :func:`~camcal_ros.core.linalg.solve_linear_least_squares`);
        ``"normal"`` is the seed's normal equations literally.

    Returns
    -------
    OptimizeResult
        ``success`` is False when the iteration failed; the last iterate is kept.
    """
    _check_tolerances(ftol, xtol, gtol, max_iterations)
    method = "gauss_newton"
    problem = _Problem(residual_fn, jacobian_fn, x0, args)
    x, f, J = problem.start()
    if not _finite(f, J):
        return _result(problem, x, f, J, 0, -2, method, detail="at x0")

    def gauss_newton_step(x: np.ndarray, f: np.ndarray, J: np.ndarray, g: np.ndarray) -> np.ndarray:
        try:
            # Seed eq. 1.97: the linear least-squares problem min |J dx + f|.
            return solve_linear_least_squares(J, -f, method=linear_solver)
        except DegenerateGeometryError as error:
            _log.debug("Gauss-Newton stopped: %s", error)
            raise _StepFailed(-1, str(error)) from None

    def finish(x: np.ndarray, f: np.ndarray, J: np.ndarray, iterations: int, status: int) -> OptimizeResult:
        return _result(problem, x, f, J, iterations, status, method)

    return _full_steps(problem, x, f, J, gauss_newton_step, finish, method, ftol, xtol, gtol, max_iterations)


# --------------------------------------------------------------------------- Levenberg-Marquardt


def levenberg_marquardt(
    residual_fn: Callable,
    x0,
    jacobian_fn: Callable | None = None,
    *,
    args=(),
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    max_iterations: int = 200,
    initial_damping: float = 1e-3,
    scaling: str = "identity",
) -> OptimizeResult:
    """Minimise ``1/2 |f(x)|^2`` by Levenberg-Marquardt (seed eq. 1.98).

    Each iteration solves ``(J^T J + mu D) dx = -J^T f``; the damping ``mu`` is
    adapted from the gain ratio as described in the module docstring (decreased
    after a successful step, increased after a failed one). It stops when

    * ``max |J^T f| <= gtol`` (status 1),
    * an accepted step changed the cost by at most ``ftol * cost`` (status 2),
    * ``|dx| <= xtol * (|x| + xtol)`` (status 3), or
    * ``max_iterations`` iterations (accepted or rejected steps) ran (status 0).

    Parameters
    ----------
    residual_fn, x0, jacobian_fn, args, ftol, xtol, gtol, max_iterations
        As :func:`gauss_newton`.
    initial_damping : float
        ``tau`` of the schedule, ``> 0``; small (1e-6..1e-3) when ``x0`` is good.
    scaling : {"identity", "marquardt"}
        ``D = I`` as the seed writes it, or Marquardt's ``D = diag(J^T J)``
        (running maximum over iterations, as MINPACK keeps it), which makes the
        damping invariant to the units of each parameter.

    Returns
    -------
    OptimizeResult
    """
    _check_tolerances(ftol, xtol, gtol, max_iterations)
    if not (initial_damping > 0 and math.isfinite(initial_damping)):
        raise InvalidInputError(f"initial_damping must be a finite number > 0, got {initial_damping!r}")
    if scaling not in ("identity", "marquardt"):
        raise InvalidInputError(f"scaling must be 'identity' or 'marquardt', got {scaling!r}")
    method = "levenberg_marquardt"
    problem = _Problem(residual_fn, jacobian_fn, x0, args)
    x, f, J = problem.start()
    if not _finite(f, J):
        return _result(problem, x, f, J, 0, -2, method, detail="at x0")
    cost = 0.5 * f @ f
    A = J.T @ J
    g = J.T @ f
    diag_running = np.diag(A).copy()

    def damping_diagonal() -> np.ndarray:
        if scaling == "identity":
            return np.ones(x.size)
        # Parameters that do not (yet) influence f get unit scale, as MINPACK does.
        d = diag_running.copy()
        d[d <= 0.0] = 1.0
        return d

    max_diag = float(np.max(np.diag(A)))
    mu = initial_damping * (max_diag if scaling == "identity" and max_diag > 0 else 1.0)
    nu = 2.0
    accepted = 0
    for _iteration in range(1, max_iterations + 1):
        if np.max(np.abs(g)) <= gtol:
            return _result(problem, x, f, J, accepted, 1, method, mu)
        D = damping_diagonal()
        try:
            # Seed eq. 1.98; positive definite for mu > 0.
            factor = scipy.linalg.cho_factor(A + mu * np.diag(D))
            dx = scipy.linalg.cho_solve(factor, -g)
        except (np.linalg.LinAlgError, ValueError):
            mu *= nu
            nu *= 2.0
            if not math.isfinite(mu):
                return _result(problem, x, f, J, accepted, -3, method, mu)
            continue
        if np.linalg.norm(dx) <= xtol * (np.linalg.norm(x) + xtol):
            return _result(problem, x, f, J, accepted, 3, method, mu)
        x_new = x + dx
        f_new = problem.residuals(x_new)
        cost_new = 0.5 * f_new @ f_new if _finite(f_new) else math.inf
        predicted = 0.5 * dx @ (mu * D * dx - g)  # L(0) - L(dx), > 0
        gain = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if gain > 0:
            cost_flat = (cost - cost_new) <= ftol * cost
            x, f, cost = x_new, f_new, cost_new
            J = problem.jacobian(x, f)
            if not _finite(J):
                return _result(problem, x, f, J, accepted, -2, method, mu)
            A = J.T @ J
            g = J.T @ f
            diag_running = np.maximum(diag_running, np.diag(A))
            accepted += 1
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            nu = 2.0
            if cost_flat:
                return _result(problem, x, f, J, accepted, 2, method, mu)
        else:
            mu *= nu
            nu *= 2.0
            if not math.isfinite(mu):
                return _result(problem, x, f, J, accepted, -3, method, mu, detail="damping overflowed")
    return _final_result(problem, x, f, J, accepted, gtol, method, mu)
