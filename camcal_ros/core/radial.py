"""Calibration with radial distortion by the radial alignment constraint (seed 1.3.3).

Distortion model (seed eqs. 1.116-1.119), **not OpenCV's**
----------------------------------------------------------
Let ``p_ideal`` be the pinhole projection (seed eq. 1.49) and ``p`` the observed
point, both relative to the principal point. The seed writes

    p = p_ideal / lambda,   lambda = 1 + sum_{p=1..q} k_p d^(2p)        (1.116-1.117)

where ``d`` is the distance of the **observed** point from the principal point
in normalised image coordinates, ``d^2 = u_hat^2 + v_hat^2`` (1.118-1.119). So
``lambda`` maps observed -> ideal explicitly, ``p_ideal = lambda(d(p)) p``, and the
forward direction (ideal -> observed) needs a 1-D root solve along the ray.

OpenCV's ``plumb_bob`` goes the other way: ``x_d = x (1 + k1 r^2 + ...)`` with
``r`` the radius of the *ideal* point. To first order ``k1_seed ~= -k1_opencv``
(positive seed ``k1`` is barrel distortion: observed points pulled inwards), but
the models are not identical at higher order. Convert by refitting, never by
copying coefficients.

Method
------
Radial distortion changes a point's distance from the centre, not its direction,
so with the principal point ``(u0, v0)`` known, centred pixels satisfy the radial
alignment constraint ``v_i (m1.P_i) - u_i (m2.P_i) = 0`` (1.123): linear in the 8
entries of ``m1, m2`` (``Q n = 0``, 1.124, ``N >= 8``). From them follow
``theta``, ``r1, r2, r3``, ``t_x, t_y`` and the ratio of ``alpha`` and ``beta``
(1.126-1.136); the remaining scale ``rho``, ``t_z`` and ``k_1..k_q`` are solved
non-linearly from (1.137) starting from ``lambda = 1`` and ``k = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arrays import frozen_copy
from .dlt import (
    DEFAULT_PLANARITY_THRESHOLD,
    _correspondences,
    _intrinsics_of,
    _require_non_planar,
    _require_points,
    _similarity_normaliser,
    _T_camera_world_of,
)
from .errors import ConfigurationError, DegenerateGeometryError, InvalidInputError
from .linalg import _homogeneous_svd, solve_linear_least_squares
from .optimize import OptimizeResult, levenberg_marquardt

__all__ = [
    "RadialAlignmentResult",
    "calibrate_radial_alignment",
    "seed_radial_factor",
    "seed_distort",
    "seed_undistort",
    "seed_project",
]


# --------------------------------------------------------------------------- the seed's model


def seed_radial_factor(d_squared, k) -> np.ndarray:
    """``lambda = 1 + sum_p k_p d^(2p)`` (seed eq. 1.117) for ``d_squared`` (N,)."""
    d2 = np.asarray(d_squared, dtype=float)
    lam = np.ones_like(d2)
    power = np.ones_like(d2)
    for kp in np.asarray(k, dtype=float).ravel():
        power = power * d2
        lam = lam + kp * power
    return lam


def seed_undistort(xy_observed, k) -> np.ndarray:
    """Ideal coordinates ``lambda(|p|^2) p`` of observed ones (seed eq. 1.122).

    ``xy_observed`` (N, 2) in coordinates where ``d^2 = x^2 + y^2`` (normalised
    image coordinates for :func:`calibrate_radial_alignment`, metric image-plane
    coordinates for Tsai's method), centred on the principal point.
    """
    p = np.asarray(xy_observed, dtype=float)
    return p * seed_radial_factor(np.sum(p**2, axis=1), k)[:, None]


def seed_distort(xy_ideal, k, *, max_iterations: int = 50, tolerance: float = 1e-15) -> np.ndarray:
    """Observed coordinates of ideal ones under the seed's model (inverse of :func:`seed_undistort`).

    The observed point lies on the ray of the ideal one, ``p = s p_ideal``, where
    ``s lambda(s^2 r^2) = 1`` and ``r = |p_ideal|``; ``s`` is found by Newton's
    method from ``s = 1`` (unique near 1 for the small ``k`` of real lenses).

    Raises
    ------
    DegenerateGeometryError
        The scale equation has no root near 1 for some point (distortion so
        strong that the model folds over).
    """
    p = np.asarray(xy_ideal, dtype=float)
    k = np.asarray(k, dtype=float).ravel()
    r2 = np.sum(p**2, axis=1)
    s = np.ones_like(r2)
    for _ in range(max_iterations):
        d2 = s**2 * r2
        lam = seed_radial_factor(d2, k)
        # d lambda / d s = sum_p k_p p (s^2 r^2)^(p-1) 2 s r^2
        dlam = np.zeros_like(r2)
        power = np.ones_like(r2)
        for index, kp in enumerate(k, start=1):
            dlam = dlam + kp * index * power * 2.0 * s * r2
            power = power * d2
        g = s * lam - 1.0
        dg = lam + s * dlam
        step = g / dg
        s = s - step
        if np.all(np.abs(step) <= tolerance * np.abs(s)):
            break
    if not np.all(np.isfinite(s)) or np.any(s <= 0) or np.any(np.abs(s * seed_radial_factor(s**2 * r2, k) - 1) > 1e-9):
        raise DegenerateGeometryError(
            "the seed's radial model has no observed point for some ideal point (distortion too strong at that radius)"
        )
    return p * s[:, None]


def seed_project(world_points, K, R, t, k) -> np.ndarray:
    """Observed pixels (N, 2) of world points (N, 3) under ``K [R | t]`` and the seed's model."""
    X = np.asarray(world_points, dtype=float) @ np.asarray(R).T + np.asarray(t)
    xy_ideal = X[:, :2] / X[:, 2:3]
    xy = seed_distort(xy_ideal, k)
    K = np.asarray(K, dtype=float)
    return xy @ K[:2, :2].T + K[:2, 2]


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class RadialAlignmentResult:
    """Outcome of :func:`calibrate_radial_alignment`.

    Attributes
    ----------
    K : ndarray, shape (3, 3)
        Intrinsics with skew (seed 1.42); ``K[:2, 2]`` is the given image centre.
    R : ndarray, shape (3, 3)
        ``R_camera_world``, proper rotation.
    t : ndarray, shape (3,)
        World origin in the camera frame (world units).
    k : ndarray, shape (q,)
        The seed's radial coefficients ``k_1..k_q`` (module docstring; not OpenCV's).
    rms_px : float
        Reprojection RMS per 2-D point (observed vs. model pixels).
    alpha, beta, theta : float
        The seed's intrinsic parameters (pixels, pixels, radians).
    m12 : ndarray, shape (2, 4)
        The linear solution ``[m1; m2]`` of ``Q n = 0`` (unit norm, world units),
        for inspection.
    optimize : OptimizeResult
        The non-linear solve of ``rho, t_z, k`` (seed eq. 1.137).
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    k: np.ndarray
    rms_px: float
    alpha: float
    beta: float
    theta: float
    m12: np.ndarray
    optimize: OptimizeResult

    intrinsics = property(_intrinsics_of)
    T_camera_world = property(_T_camera_world_of)

    def project(self, world_points) -> np.ndarray:
        """Model pixels (N, 2) of world points (N, 3), distortion included."""
        return seed_project(world_points, self.K, self.R, self.t, self.k)


# --------------------------------------------------------------------------- calibration


def calibrate_radial_alignment(
    world_points,
    image_points,
    image_center,
    num_radial: int = 1,
    *,
    planarity_threshold: float = DEFAULT_PLANARITY_THRESHOLD,
    max_iterations: int = 100,
) -> RadialAlignmentResult:
    """Calibrate a camera with radial distortion from one view of a 3-D rig (seed 1.3.3).

    Parameters
    ----------
    world_points : array_like, shape (N, 3)
        Non-coplanar points in the world frame, ``N >= 8``.
    image_points : array_like, shape (N, 2)
        Their observed (distorted) pixels ``(u, v)``.
    image_center : array_like, shape (2,)
        Known principal point ``(u0, v0)`` in pixels (the centre of distortion).
    num_radial : int
        Number ``q`` of radial coefficients, 0..3 (seed: ``q <= 3``).
    planarity_threshold : float
        Minimum relative thickness of the world points (see
        :func:`~camcal_ros.core.dlt.planarity_ratio`).
    max_iterations : int
        Cap for the Levenberg-Marquardt solve of ``rho, t_z, k``.

    Returns
    -------
    RadialAlignmentResult

    Raises
    ------
    InvalidInputError, ConfigurationError
        Bad shapes, non-finite values, ``num_radial`` outside 0..3.
    UnderdeterminedError
        Fewer than 8 points.
    DegenerateGeometryError
        Coplanar points, a non-unique radial alignment solution, or a solution
        that puts the points behind the camera.
    """
    world, image = _correspondences(world_points, image_points)
    centre = np.asarray(image_center, dtype=float).ravel()
    if centre.shape != (2,) or not np.all(np.isfinite(centre)):
        raise InvalidInputError(f"image_center must be finite (u0, v0), got {image_center!r}")
    if not isinstance(num_radial, (int, np.integer)) or not 0 <= num_radial <= 3:
        raise ConfigurationError(f"num_radial must be an integer in 0..3 (seed: q <= 3), got {num_radial!r}")
    n = world.shape[0]
    _require_points(
        n, 8, "the radial alignment constraint needs at least 8 points for the 8 unknowns of m1, m2 (seed 1.124)"
    )
    _require_non_planar(
        world,
        planarity_threshold,
        "the world points are coplanar (thickness/extent {ratio:.1e}): the radial alignment "
        "constraint then leaves m13, m23 undetermined; use a 3-D rig, or tsai_calibrate for a planar target",
    )
    uv = image - centre  # centred pixels: u0 = v0 = 0 (seed 1.3.3)

    # ---- linear step: Q n = 0 (seed eqs. 1.123-1.124), world points normalised.
    T_world = _similarity_normaliser(world)
    P = np.column_stack([world, np.ones(n)])
    Pn = P @ T_world.T
    scale = 1.0 / max(np.sqrt(np.mean(np.sum(uv**2, axis=1))), np.finfo(float).tiny)
    u, v = (uv * scale).T
    Q = np.hstack([v[:, None] * Pn, -u[:, None] * Pn])  # seed eq. 1.124
    n_vec, singular = _homogeneous_svd(Q)
    if singular[-2] <= 1e-8 * singular[0]:
        raise DegenerateGeometryError(
            "the radial alignment solution is not unique: too many points lie on a line through the "
            "image centre or the rig is degenerate; spread the points over the image and the volume"
        )
    # m1.P = m1'.(T P), so m1 = T^T m1'; then unit norm for a well-scaled rho.
    m12 = np.vstack([T_world.T @ n_vec[:4], T_world.T @ n_vec[4:]])
    m12 /= np.linalg.norm(m12)
    a1, b1 = m12[0, :3], m12[0, 3]
    a2, b2 = m12[1, :3], m12[1, 3]

    # ---- closed form (seed eqs. 1.126-1.136); epsilon = sign(rho) comes later.
    n1, n2 = np.linalg.norm(a1), np.linalg.norm(a2)
    cos_theta = float(np.clip(-(a1 @ a2) / (n1 * n2), -1.0, 1.0))  # seed eq. 1.131
    sin_theta = np.sqrt(1.0 - cos_theta**2)
    r2_pos = a2 / n2  # seed eq. 1.132, for epsilon = +1
    r1_pos = (a1 / n1 + r2_pos * cos_theta) / sin_theta  # seed eq. 1.133
    r3 = np.cross(r1_pos, r2_pos)  # independent of epsilon (both rows flip)

    # ---- rho, t_z with lambda = 1 (seed 1.137 linear in rho, t_z): signed rho.
    #   rho (a1.X + b1) - u t_z = u (r3.X),  rho (a2.X + b2) - v t_z = v (r3.X)
    X = world
    g1 = X @ a1 + b1  # (N,)
    g2 = X @ a2 + b2
    depth_rot = X @ r3
    U = np.vstack([np.column_stack([g1, -uv[:, 0]]), np.column_stack([g2, -uv[:, 1]])])
    y = np.concatenate([uv[:, 0] * depth_rot, uv[:, 1] * depth_rot])
    rho0, tz0 = solve_linear_least_squares(U, y)

    # d^2 of each observed point times rho^2 (seed eq. 1.138).
    cross_norm2 = np.sum(np.cross(a1, a2) ** 2)
    D = np.sum((uv[:, 0:1] * a2 - uv[:, 1:2] * a1) ** 2, axis=1) / cross_norm2

    q = int(num_radial)

    def residuals(params):
        # Seed eq. 1.137 divided by m3.P: ideal minus undistorted observed, pixels.
        rho, tz = params[0], params[1]
        lam = seed_radial_factor(D / rho**2, params[2:])
        z = depth_rot + tz
        return np.concatenate([rho * g1 / z - lam * uv[:, 0], rho * g2 / z - lam * uv[:, 1]])

    def jacobian(params):
        rho, tz = params[0], params[1]
        k = params[2:]
        d2 = D / rho**2
        z = depth_rot + tz
        dlam_dd2 = np.zeros_like(d2)
        power = np.ones_like(d2)
        for index, kp in enumerate(k, start=1):
            dlam_dd2 += kp * index * power
            power = power * d2
        dlam_drho = dlam_dd2 * (-2.0 * D / rho**3)
        J = np.empty((2 * n, 2 + q))
        for row, (g, w) in enumerate(((g1, uv[:, 0]), (g2, uv[:, 1]))):
            block = slice(row * n, (row + 1) * n)
            J[block, 0] = g / z - dlam_drho * w
            J[block, 1] = -rho * g / z**2
            for p in range(1, q + 1):
                J[block, 1 + p] = -w * d2**p
        return J

    x0 = np.concatenate([[rho0, tz0], np.zeros(q)])  # seed: start from lambda = 1, k = 0
    solution = levenberg_marquardt(
        residuals,
        x0,
        jacobian,
        max_iterations=max_iterations,
        ftol=1e-15,
        xtol=1e-15,
        gtol=1e-15,
        scaling="marquardt",
    )
    rho, tz = float(solution.x[0]), float(solution.x[1])
    k = np.array(solution.x[2:], dtype=float)

    epsilon = 1.0 if rho > 0 else -1.0
    r1, r2 = epsilon * r1_pos, epsilon * r2_pos
    ty = epsilon * b2 / n2  # seed eq. 1.135
    tx = epsilon / sin_theta * (b1 / n1 + b2 * cos_theta / n2)  # seed eq. 1.136
    alpha = abs(rho) * n1 * sin_theta  # seed eq. 1.129
    beta = abs(rho) * n2 * sin_theta
    R = np.vstack([r1, r2, r3])
    t = np.array([tx, ty, tz])
    depth = X @ r3 + tz
    if np.median(depth) <= 0:
        raise DegenerateGeometryError(
            "the radial alignment solution puts the points behind the camera: the world frame is "
            "mirrored (left-handed) or the image centre is wrong"
        )
    K = np.array(
        [
            [alpha, -alpha * cos_theta / sin_theta, centre[0]],  # seed eq. 1.42
            [0.0, beta / sin_theta, centre[1]],
            [0.0, 0.0, 1.0],
        ]
    )
    predicted = seed_project(world, K, R, t, k)
    rms_px = float(np.sqrt(np.mean(np.sum((predicted - image) ** 2, axis=1))))
    return RadialAlignmentResult(
        K=frozen_copy(K),
        R=frozen_copy(R),
        t=frozen_copy(t),
        k=frozen_copy(k),
        rms_px=rms_px,
        alpha=float(alpha),
        beta=float(beta),
        theta=float(np.arccos(cos_theta)),
        m12=frozen_copy(m12),
        optimize=solution,
    )
