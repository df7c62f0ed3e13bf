"""The camera model: camera-frame points to pixels, with analytic jacobians.

Glossary
--------
``P = (X, Y, Z)``
    A point in the camera *optical* frame (REP 103: z forward, x right, y down), metres.
``(x, y) = (X/Z, Y/Z)``
    Normalised (undistorted) coordinates; the perspective projection of seed
    eq. 1.2 with ``f = 1``.
``(xd, yd)``
    Distorted normalised coordinates, ``distort(x, y)``.
``(u, v)``
    Pixels, ``u = fx*xd + skew*yd + cx``, ``v = fy*yd + cy`` (``K`` of seed
    eqs. 1.40-1.42 in ``fx, fy, cx, cy, skew`` form, as OpenCV's ``K``).

Distortion models (``sensor_msgs/CameraInfo`` names, coefficients in ``D`` order)
-------------------------------------------------------------------------------
``none``
    ``xd = x``.
``plumb_bob`` (k1 k2 p1 p2 k3), ``rational_polynomial`` (k1 k2 p1 p2 k3 k4 k5 k6)
    OpenCV's 5- and 8-term models, ``r2 = x^2 + y^2``::

        radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
        xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
        yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

``equidistant`` (k1 k2 k3 k4)
    ``cv2.fisheye``: ``theta = atan(r)``, ``r = sqrt(x^2 + y^2)``,
    ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
    ``(xd, yd) = (theta_d / r) (x, y)``. ``cv2.fisheye``'s ``alpha`` skew is
    ``skew = alpha * fx`` here.

Points behind the camera
------------------------
:func:`project` and :func:`project_points` return NaN in the rows of points
with ``Z <= 0`` (in the pixels and in every jacobian block of that row), and
never raise for them: the
perspective model has no image for them, and a NaN residual is what a caller
must not mistake for a measurement. Select rows with ``np.isfinite(uv[:, 0])``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .errors import ConfigurationError, InvalidInputError
from .intrinsics import Distortion, Intrinsics

__all__ = [
    "ProjectionJacobians",
    "project",
    "project_points",
    "distort_normalized",
    "undistort_points",
    "project_weak_perspective",
    "project_orthographic",
    "project_affine",
]


@dataclass(frozen=True)
class ProjectionJacobians:
    """Analytic derivatives of the pixels ``(u, v)`` of :func:`project_points`.

    Attributes
    ----------
    d_intrinsics : ndarray, shape (N, 2, 5)
        ``d(u, v) / d(fx, fy, cx, cy, skew)``.
    d_distortion : ndarray, shape (N, 2, K)
        ``d(u, v) / d(coefficients)``, ``K = len(distortion.coefficients)``, in
        CameraInfo ``D`` order (``K = 0`` for ``none``).
    d_points : ndarray, shape (N, 2, 3)
        ``d(u, v) / d(X, Y, Z)`` of the camera-frame point, pixels per metre.
    """

    d_intrinsics: np.ndarray
    d_distortion: np.ndarray
    d_points: np.ndarray


# ---------------------------------------------------------------------------
# input checks


def _as_intrinsics(intrinsics) -> Intrinsics:
    if isinstance(intrinsics, Intrinsics):
        return intrinsics
    try:
        return Intrinsics.from_array(np.asarray(intrinsics, dtype=float).ravel())
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"intrinsics must be an Intrinsics or [fx, fy, cx, cy(, skew)], got {intrinsics!r}"
        ) from exc


def _as_distortion(distortion) -> Distortion:
    if isinstance(distortion, Distortion):
        return distortion
    if distortion is None:
        return Distortion("none")
    raise InvalidInputError(
        f"distortion must be a Distortion (e.g. Distortion('plumb_bob', D)), got {type(distortion).__name__}"
    )


def _as_n_by(array, columns: int, name: str) -> np.ndarray:
    out = np.asarray(array, dtype=float)
    if out.ndim != 2 or out.shape[1] != columns:
        raise InvalidInputError(f"{name} must have shape (N, {columns}), got {out.shape}")
    if not np.isfinite(out).all():
        raise InvalidInputError(f"{name} contains NaN or infinite values; drop those rows first")
    return out


# ---------------------------------------------------------------------------
# distortion and its derivatives, on normalised coordinates


def _distort(x, y, model, c, with_jacobians, with_coefficients=False):
    """Distort normalised ``(x, y)`` (each (N,)).

    Returns ``xd, yd, j, d_coeffs``: with ``with_jacobians``, ``j`` is
    ``(j11, j12, j21, j22) = d(xd, yd)/d(x, y)``; with ``with_coefficients``
    too, ``d_coeffs`` is a list over coefficients of ``(d xd/dk, d yd/dk)``
    column pairs (N,) each. Columns rather than one (N, 2, K) block because
    the caller scales them by ``fx, fy`` while writing them out once, and
    in-place ops on a strided (N, K) view are ~10x slower than on columns.
    """
    if model == "none":
        if not with_jacobians:
            return x, y, None, None
        one = np.ones_like(x)
        zero = np.zeros_like(x)
        return x, y, (one, zero, zero, one), []
    if model == "equidistant":
        return _distort_equidistant(x, y, c, with_jacobians, with_coefficients)
    return _distort_polynomial(x, y, model, c, with_jacobians, with_coefficients)


def _distort_polynomial(x, y, model, c, with_jacobians, with_coefficients):
    # OpenCV's plumb_bob / rational_polynomial (see the module docstring).
    k1, k2, p1, p2, k3 = c[:5]
    rational = model == "rational_polynomial"
    x2 = x * x
    y2 = y * y
    xy = x * y
    r2 = x2 + y2
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if rational:
        k4, k5, k6 = c[5:8]
        inv_den = 1.0 / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        radial = num * inv_den
    else:
        radial = num
    two_xy = 2.0 * xy
    r2_2x2 = r2 + 2.0 * x2
    r2_2y2 = r2 + 2.0 * y2
    xd = x * radial + p1 * two_xy + p2 * r2_2x2
    yd = y * radial + p1 * r2_2y2 + p2 * two_xy
    if not with_jacobians:
        return xd, yd, None, None

    # d radial / d r2, then the chain rule through r2 = x^2 + y^2.
    d_num = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    if rational:
        d_den = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
        d_radial = (d_num - radial * d_den) * inv_den
    else:
        d_radial = d_num
    two_d_radial = 2.0 * d_radial
    j11 = radial + two_d_radial * x2 + 2.0 * p1 * y + 6.0 * p2 * x
    j12 = two_d_radial * xy + 2.0 * (p1 * x + p2 * y)  # symmetric: j21 == j12
    j22 = radial + two_d_radial * y2 + 6.0 * p1 * y + 2.0 * p2 * x
    if not with_coefficients:
        return xd, yd, (j11, j12, j12, j22), None

    # k1, k2, k3: d radial / dk = r2^i / den
    xr1 = x * r2
    yr1 = y * r2
    if rational:
        xr1 *= inv_den
        yr1 *= inv_den
    xr2 = xr1 * r2
    yr2 = yr1 * r2
    cols = [
        (xr1, yr1),  # k1
        (xr2, yr2),  # k2
        (two_xy, r2_2y2),  # p1
        (r2_2x2, two_xy),  # p2
        (xr2 * r2, yr2 * r2),  # k3
    ]
    if rational:
        # k4, k5, k6: d radial / dk = -radial r2^i / den
        xq = -radial * xr1
        yq = -radial * yr1
        cols.append((xq, yq))
        xq2 = xq * r2
        yq2 = yq * r2
        cols.append((xq2, yq2))
        cols.append((xq2 * r2, yq2 * r2))
    return xd, yd, (j11, j12, j12, j22), cols


def _theta_over_r(r2):
    """``atan(r)/r`` and ``r``, equal to 1 and 0 at ``r = 0``."""
    r = np.sqrt(r2)
    ratio = np.ones_like(r)
    nonzero = r > 0.0
    np.divide(np.arctan(r), r, out=ratio, where=nonzero)
    return ratio, r, nonzero


def _distort_equidistant(x, y, c, with_jacobians, with_coefficients):
    # cv2.fisheye: theta = atan(r), theta_d = theta (1 + k1 t^2 + ... + k4 t^8)
    k1, k2, k3, k4 = c
    x2 = x * x
    y2 = y * y
    r2 = x2 + y2
    ratio, r, nonzero = _theta_over_r(r2)  # theta / r
    theta = ratio * r
    t2 = theta * theta
    poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    scale = ratio * poly  # theta_d / r
    xd = x * scale
    yd = y * scale
    if not with_jacobians:
        return xd, yd, None, None

    # scale(r) = theta_d / r;  g = (d scale / d r) / r
    #   = (theta_d'(theta) / (1 + r^2) - scale) / r^2.
    # The difference cancels for small r, but g only enters as x^2 g, x y g, so
    # the absolute error stays at rounding level; at r = 0 the term vanishes.
    d_theta_d = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    g = np.zeros_like(r2)
    np.divide(d_theta_d / (1.0 + r2) - scale, r2, out=g, where=nonzero)
    xy_g = x * y * g
    j11 = scale + x2 * g
    j22 = scale + y2 * g
    if not with_coefficients:
        return xd, yd, (j11, xy_g, xy_g, j22), None

    # d xd / d k_i = x (theta / r) theta^(2 i)
    cols = []
    xs = x * ratio
    ys = y * ratio
    for _ in range(4):
        xs = xs * t2
        ys = ys * t2
        cols.append((xs, ys))
    return xd, yd, (j11, xy_g, xy_g, j22), cols


# ---------------------------------------------------------------------------
# projection


def project_points(points_camera, intrinsics, distortion, return_jacobians=False):
    """Project camera-frame points to pixels, optionally with analytic jacobians.

    Parameters
    ----------
    points_camera : array_like, shape (N, 3)
        Points in the camera optical frame (z forward), metres. Must be finite.
    intrinsics : Intrinsics
        ``fx, fy, cx, cy, skew`` in pixels (an ``[fx, fy, cx, cy(, skew)]``
        sequence is accepted too).
    distortion : Distortion
        Lens model and coefficients (``None`` means ``none``).
    return_jacobians : bool
        Also return :class:`ProjectionJacobians`.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Pixels; NaN rows for points with ``Z <= 0`` (their jacobian rows too).
    jacobians : ProjectionJacobians
        Only with ``return_jacobians=True``.

    Notes
    -----
    Fully vectorised over points; it is the inner loop of the bundle adjuster.
    """
    P = _as_n_by(points_camera, 3, "points_camera")
    intr = _as_intrinsics(intrinsics)
    dist = _as_distortion(distortion)
    fx, fy, cx, cy, skew = intr.fx, intr.fy, intr.cx, intr.cy, intr.skew

    Z = P[:, 2]
    in_front = Z > 0.0
    all_in_front = bool(in_front.all())
    if all_in_front:
        inv_z = 1.0 / Z
    else:
        inv_z = np.full_like(Z, np.nan)  # NaN propagates to every output of these rows
        np.divide(1.0, Z, out=inv_z, where=in_front)
    x = P[:, 0] * inv_z
    y = P[:, 1] * inv_z

    xd, yd, j, coeff_cols = _distort(x, y, dist.model, dist.coefficients, return_jacobians, return_jacobians)

    n = P.shape[0]
    uv = np.empty((n, 2))
    u = uv[:, 0]
    np.multiply(xd, fx, out=u)
    u += cx
    if skew != 0.0:
        u += skew * yd
    v = uv[:, 1]
    np.multiply(yd, fy, out=v)
    v += cy
    if not return_jacobians:
        return uv

    # Outputs are written column by column (1-D strided writes, no temporaries
    # of the full blocks); see _distort for why.
    d_intrinsics = np.zeros((n, 2, 5))
    d_intrinsics[:, 0, 0] = xd
    d_intrinsics[:, 0, 2] = 1.0
    d_intrinsics[:, 0, 4] = yd
    d_intrinsics[:, 1, 1] = yd
    d_intrinsics[:, 1, 3] = 1.0
    if not all_in_front:
        d_intrinsics[~in_front] = np.nan

    # d(u, v)/d coeffs = [[fx, skew], [0, fy]] d(xd, yd)/d coeffs
    d_distortion = np.empty((n, 2, len(coeff_cols)))
    for k, (dx, dy) in enumerate(coeff_cols):
        out = d_distortion[:, 0, k]
        np.multiply(dx, fx, out=out)
        if skew != 0.0:
            out += skew * dy
        np.multiply(dy, fy, out=d_distortion[:, 1, k])

    # d(u, v)/d(X, Y, Z) = [[fx, skew], [0, fy]] d(xd, yd)/d(x, y) d(x, y)/d(X, Y, Z),
    # with d(x, y)/d(X, Y, Z) = [[1, 0, -x], [0, 1, -y]] / Z.
    j11, j12, j21, j22 = j
    fx_iz = fx * inv_z
    fy_iz = fy * inv_z
    m11 = j11 * fx_iz
    m12 = j12 * fx_iz
    if skew != 0.0:
        s_iz = skew * inv_z
        m11 += j21 * s_iz
        m12 += j22 * s_iz
    m21 = j21 * fy_iz
    m22 = j22 * fy_iz
    d_points = np.empty((n, 2, 3))
    d_points[:, 0, 0] = m11
    d_points[:, 0, 1] = m12
    d_points[:, 1, 0] = m21
    d_points[:, 1, 1] = m22
    m11 *= x
    m12 *= y
    m11 += m12
    np.negative(m11, out=d_points[:, 0, 2])
    m21 *= x
    m22 *= y
    m21 += m22
    np.negative(m21, out=d_points[:, 1, 2])
    return uv, ProjectionJacobians(d_intrinsics, d_distortion, d_points)


def project(points_camera, intrinsics, distortion) -> np.ndarray:
    """Project camera-frame points to pixels.

    Parameters
    ----------
    points_camera : array_like, shape (N, 3)
        Points in the camera optical frame, metres.
    intrinsics : Intrinsics
    distortion : Distortion

    Returns
    -------
    uv : ndarray, shape (N, 2)
        Pixels; rows of points with ``Z <= 0`` are NaN (no image exists).
    """
    return project_points(points_camera, intrinsics, distortion, return_jacobians=False)


def distort_normalized(xy, distortion) -> np.ndarray:
    """Apply lens distortion to normalised coordinates.

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Undistorted normalised coordinates ``(X/Z, Y/Z)``.
    distortion : Distortion

    Returns
    -------
    xy_distorted : ndarray, shape (N, 2)
        For ``equidistant``, the fisheye-distorted normalised coordinates as
        ``cv2.fisheye`` computes them (``theta_d / r * (x, y)``).
    """
    xy = _as_n_by(xy, 2, "xy")
    dist = _as_distortion(distortion)
    xd, yd, _, _ = _distort(xy[:, 0], xy[:, 1], dist.model, dist.coefficients, False)
    return np.stack([xd, yd], axis=1)


# ---------------------------------------------------------------------------
# undistortion


def undistort_points(
    uv,
    intrinsics,
    distortion,
    max_iterations: int = 20,
    tolerance: float = 1e-12,
    return_converged: bool = False,
):
    """Pixels to undistorted normalised coordinates by damped Newton iteration.

    Parameters
    ----------
    uv : array_like, shape (N, 2)
        Measured (distorted) pixels.
    intrinsics : Intrinsics
    distortion : Distortion
    max_iterations : int
        Newton steps allowed per point.
    tolerance : float
        Convergence threshold in normalised units (about ``tolerance * fx`` px).
    return_converged : bool
        Also return the boolean mask of converged points.

    Returns
    -------
    xy : ndarray, shape (N, 2)
        Undistorted normalised coordinates ``(X/Z, Y/Z)``; NaN for points that
        did not converge.
    converged : ndarray of bool, shape (N,)
        Only with ``return_converged=True``.

    Notes
    -----
    A point has converged when its re-distorted position is within
    ``tolerance`` (Euclidean, normalised units) of the measured distorted
    normalised point ``K^-1 (u, v, 1)`` *and* it lies in the model's valid
    region: inside the first fold of the radial profile (the smallest radius
    where ``r * radial(r^2)``, resp. ``theta_d(theta)``, stops increasing or
    the radial factor stops being positive), with a positive distortion
    jacobian determinant. Beyond the fold a polynomial model has mirrored
    pre-images that are not the lens's; the iteration never leaves the valid
    region, so it cannot land on them. Points that are not converged after
    ``max_iterations`` steps (e.g. no solution exists because the point lies
    beyond the largest radius a barrel polynomial can reach) are reported as
    NaN. A converged point also gets one final Newton step from the
    jacobian already computed there, so in the model's valid region the
    returned point is exact to rounding (about 1e-15), not just to ``tolerance``.

    ``plumb_bob`` / ``rational_polynomial`` use Newton on the 2x2 jacobian of
    the distortion, per point and vectorised, with step halving whenever a step
    would increase the residual. Unlike OpenCV's fixed-point iteration it
    converges quadratically and also under strong distortion. ``equidistant``
    is radially symmetric, so it solves the scalar equation
    ``theta_d(theta) = |(xd, yd)|`` by the same safeguarded Newton, keeping
    ``0 <= theta < pi/2``, then ``(x, y) = tan(theta) / theta_d * (xd, yd)``.
    """
    uv = _as_n_by(uv, 2, "uv")
    intr = _as_intrinsics(intrinsics)
    dist = _as_distortion(distortion)
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ConfigurationError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ConfigurationError(f"tolerance must be positive and finite, got {tolerance!r}")
    if intr.fx == 0.0 or intr.fy == 0.0:
        raise InvalidInputError(f"intrinsics fx and fy must be non-zero, got fx={intr.fx}, fy={intr.fy}")

    # invert the pixel model exactly: K^-1 (u, v, 1)
    yd = (uv[:, 1] - intr.cy) / intr.fy
    xd = (uv[:, 0] - intr.cx - intr.skew * yd) / intr.fx

    n = uv.shape[0]
    xy = np.empty((n, 2))
    converged = np.ones(n, dtype=bool)
    if dist.model == "none":
        xy[:, 0], xy[:, 1] = xd, yd
    else:
        solve = _undistort_equidistant if dist.model == "equidistant" else _undistort_polynomial
        # In blocks that stay in cache: a dense pixel grid (a renderer's
        # undistortion map) is ~1e6 points, and whole-array temporaries there
        # are memory-bound and several times slower.
        for start in range(0, n, _UNDISTORT_BLOCK):
            block = slice(start, start + _UNDISTORT_BLOCK)
            x, y, ok = solve(xd[block], yd[block], dist.model, dist.coefficients, int(max_iterations), tolerance)
            xy[block, 0], xy[block, 1], converged[block] = x, y, ok
    xy[~converged] = np.nan
    return (xy, converged) if return_converged else xy


_UNDISTORT_BLOCK = 1 << 14


#: Step halvings tried per Newton step before a point is given up as stuck.
_MAX_HALVINGS = 12


def _first_fold(is_valid, upper: float, samples: int = 4001) -> float:
    """Smallest ``t`` in ``(0, upper]`` where ``is_valid(t)`` turns False, or inf.

    ``is_valid`` maps an array of ``t`` to booleans. Located on a grid, then
    twice on finer grids inside the bracketing cell, to ~1e-11 of ``upper``;
    the returned value is the last valid sample (a conservative fold).
    """
    lo, hi = 0.0, upper
    for refinement in range(3):
        grid = np.linspace(lo, hi, samples)
        valid = is_valid(grid)
        valid[0] = True  # lo is valid (t = 0, or a valid sample of the coarser grid)
        if valid.all():
            if refinement == 0:
                return np.inf
            return hi  # the fold lies within the last rounding of the grid
        first = int(np.argmin(valid))
        lo, hi = grid[first - 1], grid[first]
    return lo


#: Normalised radius (about 87 deg off axis) up to which the polynomial models'
#: radial profile is searched for a fold.
_POLYNOMIAL_SEARCH_RADIUS = 20.0


@lru_cache(maxsize=32)  # keyed on (model, coefficient tuple); a lens is undistorted many times
def _polynomial_fold_radius(model, c) -> float:
    """First normalised radius where the radial profile ``rho(r) = r radial(r^2)``
    stops being a valid lens: ``radial <= 0``, ``d rho / d r <= 0`` or (rational)
    a vanishing denominator. Beyond it the model folds over and a distorted
    point has mirrored pre-images."""
    k1, k2, _, _, k3 = c[:5]
    k4, k5, k6 = c[5:8] if model == "rational_polynomial" else (0.0, 0.0, 0.0)
    if not any((k1, k2, k3, k4, k5, k6)):
        return np.inf

    def is_valid(r):
        r2 = r * r
        num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        d_num = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        d_den = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
        # sign of d rho/dr = radial + 2 r^2 d radial/d r2, times den^2 > 0
        d_rho = num * den + 2.0 * r2 * (d_num * den - num * d_den)
        return (den > 0.0) & (num > 0.0) & (d_rho > 0.0)

    return _first_fold(is_valid, _POLYNOMIAL_SEARCH_RADIUS)


def _undistort_polynomial(xd, yd, model, c, max_iterations, tolerance):
    n = xd.shape[0]
    r_fold = _polynomial_fold_radius(model, tuple(c))
    # Start from the distorted point, pulled inside the valid disc if needed.
    # Every accepted iterate stays inside it, so Newton cannot wander onto a
    # mirrored branch of the model.
    start_scale = np.ones(n)
    if np.isfinite(r_fold):
        rd = np.hypot(xd, yd)
        limit = 0.99 * r_fold
        np.divide(limit, rd, out=start_scale, where=rd > limit)
    x = xd * start_scale
    y = yd * start_scale
    r_fold2 = r_fold * r_fold
    converged = np.zeros(n, dtype=bool)
    active = np.arange(n)
    for iteration in range(max_iterations + 1):
        xa, ya = x[active], y[active]
        fxa, fya, (j11, j12, j21, j22), _ = _distort(xa, ya, model, c, True)
        rx = fxa - xd[active]
        ry = fya - yd[active]
        err = np.hypot(rx, ry)
        det = j11 * j22 - j12 * j21
        done = err <= tolerance
        # the tangential terms could still fold the map inside the disc
        good = done & (det > 0.0)
        if good.any():
            # one last Newton step from the jacobian already at hand: free, and
            # it takes the error from ~tolerance to rounding level
            idx = active[good]
            g11, g12, g21, g22, gdet = j11[good], j12[good], j21[good], j22[good], det[good]
            x[idx] = xa[good] + (g12 * ry[good] - g22 * rx[good]) / gdet
            y[idx] = ya[good] + (g21 * rx[good] - g11 * ry[good]) / gdet
            converged[idx] = True
        keep = ~done
        active = active[keep]
        if active.size == 0 or iteration == max_iterations:
            break
        xa, ya, rx, ry, err = xa[keep], ya[keep], rx[keep], ry[keep], err[keep]
        j11, j12, j21, j22, det = j11[keep], j12[keep], j21[keep], j22[keep], det[keep]
        with np.errstate(divide="ignore", invalid="ignore"):
            step_x = (j12 * ry - j22 * rx) / det
            step_y = (j21 * rx - j11 * ry) / det
        bad = ~(np.isfinite(step_x) & np.isfinite(step_y))
        if bad.any():  # singular jacobian: fall back to a steepest-descent-like step
            step_x[bad] = -rx[bad]
            step_y[bad] = -ry[bad]
        # A step that would leave the valid disc is first shortened to go half
        # way to its edge (closed form, |x + s step| = r_fold), then step
        # halving accepts the first length that lowers the residual.
        scale = np.ones_like(err)
        if np.isfinite(r_fold):
            a = step_x * step_x + step_y * step_y
            b = xa * step_x + ya * step_y
            c0 = xa * xa + ya * ya - r_fold2  # < 0 inside
            with np.errstate(divide="ignore", invalid="ignore"):
                to_edge = (np.sqrt(np.maximum(b * b - a * c0, 0.0)) - b) / a
            np.minimum(scale, 0.5 * to_edge, out=scale, where=to_edge < 2.0)
        pending = np.arange(active.size)
        for _ in range(_MAX_HALVINGS):
            tx = xa[pending] + scale[pending] * step_x[pending]
            ty = ya[pending] + scale[pending] * step_y[pending]
            gx, gy, _, _ = _distort(tx, ty, model, c, False)
            trial_err = np.hypot(gx - xd[active[pending]], gy - yd[active[pending]])
            ok = (trial_err < err[pending]) & (tx * tx + ty * ty < r_fold2)
            pending = pending[~ok]
            if pending.size == 0:
                break
            scale[pending] *= 0.5
        scale[pending] = 0.0
        x[active] = xa + scale * step_x
        y[active] = ya + scale * step_y
        if pending.size:
            # no step length lowers the residual inside the valid disc: the
            # point has no solution there (or sits on a singular jacobian);
            # stop iterating on it, it stays not converged
            active = np.delete(active, pending)
    return x, y, converged


@lru_cache(maxsize=32)
def _equidistant_fold_theta(c) -> float:
    """Smaller of pi/2 and the first theta where d theta_d / d theta <= 0."""
    k1, k2, k3, k4 = c

    def is_valid(theta):
        t2 = theta * theta
        return 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4))) > 0.0

    return min(0.5 * np.pi, _first_fold(is_valid, 0.5 * np.pi))


def _undistort_equidistant(xd, yd, model, c, max_iterations, tolerance):
    k1, k2, k3, k4 = c
    n = xd.shape[0]
    theta_d = np.hypot(xd, yd)

    def f(theta):
        t2 = theta * theta
        return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def df(theta):
        t2 = theta * theta
        return 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))

    # The valid range: 0 <= theta < pi/2 (in front of the camera) and before
    # the first fold of theta_d(theta). Every accepted iterate stays inside it.
    theta_max = _equidistant_fold_theta(tuple(c))
    theta = np.minimum(theta_d, 0.99 * theta_max)
    converged = np.zeros(n, dtype=bool)
    active = np.arange(n)
    for iteration in range(max_iterations + 1):
        ta = theta[active]
        res = f(ta) - theta_d[active]
        err = np.abs(res)
        slope = df(ta)
        done = err <= tolerance
        good = done & (slope > 0.0)
        if good.any():
            idx = active[good]
            theta[idx] = ta[good] - res[good] / slope[good]  # free final Newton step
            converged[idx] = True
        keep = ~done
        active = active[keep]
        if active.size == 0 or iteration == max_iterations:
            break
        ta, res, err, slope = ta[keep], res[keep], err[keep], slope[keep]
        with np.errstate(divide="ignore", invalid="ignore"):
            step = -res / slope
        bad = ~np.isfinite(step)
        step[bad] = -res[bad]
        scale = np.ones_like(err)
        pending = np.arange(active.size)
        for _ in range(_MAX_HALVINGS):
            trial = ta[pending] + scale[pending] * step[pending]
            trial_err = np.abs(f(trial) - theta_d[active[pending]])
            ok = (trial_err < err[pending]) & (trial >= 0.0) & (trial < theta_max)
            pending = pending[~ok]
            if pending.size == 0:
                break
            scale[pending] *= 0.5
        scale[pending] = 0.0
        theta[active] = ta + scale * step
        if pending.size:  # stuck, as in _undistort_polynomial
            active = np.delete(active, pending)

    # (x, y) = tan(theta) / theta_d * (xd, yd);  -> (xd, yd) as theta_d -> 0
    factor = np.ones(n)
    np.divide(np.tan(theta), theta_d, out=factor, where=theta_d > 0.0)
    converged &= theta < theta_max
    return xd * factor, yd * factor, converged


# ---------------------------------------------------------------------------
# the seed's affine cameras (1.1.2)


def project_weak_perspective(points, f: float, z0: float) -> np.ndarray:
    """Weak-perspective projection with magnification ``m = f / z0``.

    Seed eqs. 1.3-1.4: ``x' = -m x``, ``y' = -m y``.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Points in the seed's pinhole frame, whose image plane lies at
        ``z = f`` *behind* the pinhole while the scene lies on the negative z
        axis, near the reference plane ``z = -z0``. Perspective there is
        ``x' = f x / z`` (seed eq. 1.2) and, with ``z ~ -z0``, becomes
        ``-m x``: the minus is the inverted real image. In camcal's optical
        frame (scene at ``Z > 0``, virtual image in front) the same camera
        reads ``x' = +m X``; negate the result for that convention.
    f : float
        Focal distance (the pinhole-to-image-plane distance), in the unit
        wanted for ``x', y'``.
    z0 : float
        Distance of the reference plane in front of the pinhole, positive.

    Returns
    -------
    ndarray, shape (N, 2)
        ``(x', y')`` in the image plane.
    """
    P = _as_n_by(points, 3, "points")
    if not (np.isfinite(f) and np.isfinite(z0)) or z0 <= 0:
        raise InvalidInputError(f"z0 must be positive and f finite, got f={f!r}, z0={z0!r}")
    m = f / z0  # seed eq. 1.4: the magnification
    return -m * P[:, :2]


def project_orthographic(points) -> np.ndarray:
    """Orthographic projection ``x' = x``, ``y' = y``.

    Seed 1.1.2: weak perspective with the magnification normalised to
    ``m = -1``; all projecting rays are parallel to the optical axis.

    Parameters
    ----------
    points : array_like, shape (N, 3)

    Returns
    -------
    ndarray, shape (N, 2)
    """
    P = _as_n_by(points, 3, "points")
    return P[:, :2].copy()


def project_affine(points, A) -> np.ndarray:
    """General affine camera ``p = A [P; 1]``.

    The affine projection models of seed 1.1.2 are its special cases (weak
    perspective: ``A = [[-m, 0, 0, 0], [0, -m, 0, 0]]``); with intrinsics and
    pose folded in, ``A`` is the top two rows of an affine ``M`` (seed 1.46 with
    ``m3 = (0, 0, 0, 1)``).

    Parameters
    ----------
    points : array_like, shape (N, 3)
    A : array_like, shape (2, 4)

    Returns
    -------
    ndarray, shape (N, 2)
    """
    P = _as_n_by(points, 3, "points")
    A = np.asarray(A, dtype=float)
    if A.shape != (2, 4):
        raise InvalidInputError(f"A must have shape (2, 4), got {A.shape}")
    if not np.isfinite(A).all():
        raise InvalidInputError("A contains NaN or infinite values")
    return P @ A[:, :3].T + A[:, 3]
