"""Linear least squares as the seed's section 1.3.1 states it.

Three problems, each the building block of a calibration method:

* over-determined ``U x = y``: minimise ``|U x - y|^2`` (seed eqs. 1.53-1.60);
* homogeneous ``U x = 0`` with ``|x| = 1``: the eigenvector of ``U^T U`` for its
  smallest eigenvalue, i.e. the last right singular vector of ``U`` (1.61-1.71);
* the worked example, a total-least-squares line ``a x + b y = d`` (1.72-1.77).

Rank deficiency is not an accident to paper over: in calibration it means the
geometry does not determine the unknowns, so it raises
:class:`~camcal_ros.core.errors.DegenerateGeometryError` with the cause.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .errors import DegenerateGeometryError, InsufficientDataError, InvalidInputError

__all__ = [
    "UnderdeterminedError",
    "solve_linear_least_squares",
    "solve_homogeneous_least_squares",
    "fit_line_tls",
]

_EPS = np.finfo(float).eps

#: ``auto`` solves the normal equations when the column-scaled ``U`` has a
#: condition number below this (they square it, so at most ~8 of 16 digits are
#: lost); otherwise it falls back to pivoted QR, which loses only ``log10(cond)``.
_NORMAL_EQUATIONS_MAX_COND = 1e4


class UnderdeterminedError(InsufficientDataError, DegenerateGeometryError):
    """Fewer independent constraints than unknowns (e.g. fewer than 6 points for DLT).

    It is both *insufficient data* and a *geometry that cannot determine the
    unknowns*, so callers catching either family member see it.
    """


# --------------------------------------------------------------------------- validation


def _as_finite_matrix(value, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim != 2:
        raise InvalidInputError(f"{name} must be a 2-D array (m, n), got shape {array.shape}")
    if array.size == 0:
        raise InvalidInputError(f"{name} is empty (shape {array.shape})")
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{name} contains NaN or infinite values; remove those rows first")
    return array


# --------------------------------------------------------------------------- U x = y


def solve_linear_least_squares(U, y, *, method: str = "auto", rcond: float | None = None) -> np.ndarray:
    """Minimise ``|U x - y|^2`` for an over-determined full-rank ``U``.

    Parameters
    ----------
    U : array_like, shape (m, n)
        Design matrix, ``m >= n``.
    y : array_like, shape (m,) or (m, k)
        Right-hand side(s).
    method : {"auto", "normal", "qr"}
        ``"normal"``: the seed's normal equations ``U^T U x = U^T y`` (eq. 1.59),
        ``x = U^+ y`` with ``U^+ = (U^T U)^-1 U^T`` (1.60), solved by Cholesky on
        column-scaled ``U``. Cheapest, but squares the condition number.
        ``"qr"``: Householder QR with column pivoting on ``U`` itself; the same
        minimiser, losing only ``log10(cond(U))`` digits.
        ``"auto"`` (default): normal equations when the column-scaled ``U`` has
        ``cond < 1e4`` (estimated from the Gram matrix it forms anyway), QR
        otherwise.
    rcond : float, optional
        Relative threshold for numerical rank: a pivot ``|R_kk| <= rcond |R_00|``
        (QR) or ``sqrt(lambda_min / lambda_max) <= rcond`` (normal equations)
        counts as zero. Default ``max(m, n) * eps``.

    Returns
    -------
    x : ndarray, shape (n,) or (n, k)

    Raises
    ------
    InvalidInputError
        Wrong shapes or non-finite values.
    UnderdeterminedError
        ``m < n``: fewer equations than unknowns.
    DegenerateGeometryError
        ``U`` is (numerically) rank deficient, so the minimiser is not unique.
    """
    U = _as_finite_matrix(U, "U")
    m, n = U.shape
    y_in = np.asarray(y, dtype=float)
    if y_in.ndim not in (1, 2) or y_in.shape[0] != m:
        raise InvalidInputError(f"y must have shape ({m},) or ({m}, k) to match U {U.shape}, got {y_in.shape}")
    if not np.all(np.isfinite(y_in)):
        raise InvalidInputError("y contains NaN or infinite values")
    if method not in ("auto", "normal", "qr"):
        raise InvalidInputError(f"method must be 'auto', 'normal' or 'qr', got {method!r}")
    if m < n:
        raise UnderdeterminedError(
            f"{m} equations cannot determine {n} unknowns; add constraints (points, views) until m >= n"
        )
    if rcond is None:
        rcond = max(m, n) * _EPS
    Y = y_in.reshape(m, -1)

    # Column scaling makes the rank test and the Cholesky factor independent of
    # the units of each unknown (a column in metres next to one in pixels).
    column_norm = np.linalg.norm(U, axis=0)
    if np.any(column_norm == 0.0):
        zero = np.flatnonzero(column_norm == 0.0).tolist()
        raise DegenerateGeometryError(f"U has all-zero column(s) {zero}: those unknowns do not appear in any equation")
    Us = U / column_norm

    if method in ("auto", "normal"):
        G = Us.T @ Us  # seed eq. 1.59, left-hand side (scaled)
        eigenvalues = np.linalg.eigvalsh(G)
        lam_min, lam_max = eigenvalues[0], eigenvalues[-1]
        ratio = np.sqrt(max(lam_min, 0.0) / lam_max)  # = 1 / cond(Us)
        use_normal = method == "normal" or ratio > 1.0 / _NORMAL_EQUATIONS_MAX_COND
        if use_normal:
            # The Gram matrix squares cond(U); its eigenvalues resolve only down to
            # ~eps * lam_max, so the rank test is on sqrt(lam) against sqrt(eps).
            if ratio <= max(rcond, np.sqrt(n * _EPS)):
                raise DegenerateGeometryError(
                    f"U is rank deficient (1/cond = {ratio:.2e}): the unknowns are not all "
                    "determined by these equations"
                )
            factor = scipy.linalg.cho_factor(G)
            xs = scipy.linalg.cho_solve(factor, Us.T @ Y)  # seed eq. 1.60
            x = xs / column_norm[:, None]
            return x.reshape((n,) + y_in.shape[1:])

    Q, R, perm = scipy.linalg.qr(Us, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > rcond * diag[0]))
    if rank < n:
        raise DegenerateGeometryError(
            f"U has numerical rank {rank} < {n} unknowns (pivot ratio {diag[-1] / diag[0]:.2e}): "
            "the unknowns are not all determined by these equations"
        )
    z = scipy.linalg.solve_triangular(R, Q.T @ Y)
    xs = np.empty_like(z)
    xs[perm] = z
    x = xs / column_norm[:, None]
    return x.reshape((n,) + y_in.shape[1:])


# --------------------------------------------------------------------------- U x = 0


def _homogeneous_svd(U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit null-vector estimate and all ``n`` singular values (zeros padded if m < n)."""
    m, n = U.shape
    # Only Vt is needed; full U (m x m) would cost O(m^2) memory and time for the
    # hundreds of rows a DLT has. Full matrices are needed only when m < n, so that
    # Vt still has all n rows (the null space).
    _, s, Vt = np.linalg.svd(U, full_matrices=m < n)
    singular = np.zeros(n)
    singular[: s.size] = s
    x = Vt[-1].copy()
    # Deterministic sign: the component of largest magnitude is positive.
    if x[np.argmax(np.abs(x))] < 0:
        x = -x
    return x, singular


def solve_homogeneous_least_squares(U) -> tuple[np.ndarray, float]:
    """Minimise ``|U x|^2`` subject to ``|x| = 1``.

    The minimiser is the eigenvector of ``U^T U`` for its smallest eigenvalue,
    and the minimum is that eigenvalue (seed eqs. 1.63-1.71). It is computed from
    the SVD of ``U`` (last right singular vector, eigenvalue = sigma_min^2), which
    avoids forming ``U^T U`` and squaring its condition number.

    Parameters
    ----------
    U : array_like, shape (m, n)
        ``n >= 2``. For ``m < n`` the null space is at least ``n - m``
        dimensional and one unit vector in it is returned with minimum 0.

    Returns
    -------
    x : ndarray, shape (n,)
        Unit vector; sign fixed so that its largest-magnitude component is
        positive (the problem itself does not fix the sign).
    min_value : float
        ``|U x|^2``, the smallest eigenvalue of ``U^T U``.
    """
    U = _as_finite_matrix(U, "U")
    if U.shape[1] < 2:
        raise InvalidInputError(f"U needs at least 2 columns for |x| = 1 to be a constraint, got {U.shape}")
    x, singular = _homogeneous_svd(U)
    return x, float(singular[-1] ** 2)


# --------------------------------------------------------------------------- TLS line


def fit_line_tls(points) -> tuple[float, float, float]:
    """Total-least-squares line ``a x + b y = d`` with ``a^2 + b^2 = 1``.

    Minimises the sum of squared perpendicular distances
    ``E = sum (a x_i + b y_i - d)^2`` (seed eq. 1.73). Setting ``dE/dd = 0`` gives
    ``d = a x_mean + b y_mean`` (1.75), which leaves ``|U n|^2`` over the centred
    points (1.76); ``n = (a, b)`` is the eigenvector of the centred scatter matrix
    ``U^T U`` (1.77) for its smallest eigenvalue.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        ``n >= 2`` points ``(x, y)``.

    Returns
    -------
    a, b, d : float
        Unit normal ``(a, b)`` and signed distance ``d`` of the line from the
        origin, with the sign chosen so that ``d >= 0`` (the normal points from
        the origin towards the line); for a line through the origin ``a > 0``, or
        ``b > 0`` if ``a == 0``.

    Raises
    ------
    UnderdeterminedError
        Fewer than 2 points.
    DegenerateGeometryError
        All points coincide, or the scatter is isotropic so no direction is
        preferred (e.g. the corners of a square).
    """
    P = _as_finite_matrix(points, "points")
    if P.shape[1] != 2:
        raise InvalidInputError(f"points must have shape (n, 2), got {P.shape}")
    if P.shape[0] < 2:
        raise UnderdeterminedError(f"a line needs at least 2 points, got {P.shape[0]}")
    mean = P.mean(axis=0)  # seed eq. 1.75: (x_mean, y_mean)
    centred = P - mean  # the matrix U of eq. 1.76
    scatter = centred.T @ centred  # seed eq. 1.77
    eigenvalues, eigenvectors = np.linalg.eigh(scatter)
    lam_small, lam_large = eigenvalues
    if lam_large <= _EPS * max(1.0, float(np.max(np.abs(P)))) ** 2:
        raise DegenerateGeometryError("all points coincide: a line through them is not determined")
    if lam_large - lam_small <= 1e-10 * lam_large:
        raise DegenerateGeometryError(
            "the points spread equally in every direction (isotropic scatter): no best-fit line direction exists"
        )
    a, b = eigenvectors[:, 0]
    d = a * mean[0] + b * mean[1]  # seed eq. 1.75
    if d < 0 or (d == 0 and (a < 0 or (a == 0 and b < 0))):
        a, b, d = -a, -b, -d
    return float(a), float(b), float(d)
