"""Linear calibration: the DLT projection matrix and its decomposition (seed 1.3.2).

Glossary
--------
``M`` (3, 4)
    Projection matrix, ``M = K [R | t]`` up to scale (seed eq. 1.50), mapping a
    world point ``P = (x, y, z, 1)`` to pixels ``u = m1.P / m3.P``,
    ``v = m2.P / m3.P`` (1.49). ``R``, ``t`` map world points into the camera
    optical frame (``T_camera_world``), so ``m3.P`` is the depth of ``P``.
``K`` (3, 3)
    ``[[alpha, -alpha cot(theta), u0], [0, beta / sin(theta), v0], [0, 0, 1]]``
    (seed 1.40-1.42), pixels; ``theta`` is the angle between the image axes.

Conventions chosen here (the seed leaves them open):

* :func:`estimate_projection_matrix` returns ``M`` scaled so ``|m3[:3]| = 1``
  (``m3.P`` is then the metric depth) and signed so the points lie in front
  (``m3.P > 0`` for most of them).
* :func:`decompose_projection_matrix` takes the sign ``epsilon`` of
  ``rho = epsilon / |a3|`` (1.103) as ``sign(det A)``. With ``alpha, beta > 0``
  (1.109-1.110) and a proper rotation, ``rho A = K R`` forces
  ``det(rho A) = det K > 0``; the other sign gives a ``K R`` that does not
  reproduce ``M``. For a camera that sees the world points this is exactly the
  seed's "points in front" choice, and unlike the shortcut ``t_z > 0`` it stays
  right when the world origin is behind the camera. Pass ``world_points`` to have
  the points' depths verified too.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg

from .errors import DegenerateGeometryError, InvalidInputError
from .intrinsics import Intrinsics
from .linalg import UnderdeterminedError, _homogeneous_svd

__all__ = [
    "ProjectionDecomposition",
    "estimate_projection_matrix",
    "decompose_projection_matrix",
    "rq_decomposition",
    "planarity_ratio",
    "project_with_matrix",
]

#: Default relative thickness (smallest / largest singular value of the centred
#: world points) below which the points count as coplanar for the DLT: a plane
#: leaves the three entries of ``M`` that multiply ``z`` undetermined.
DEFAULT_PLANARITY_THRESHOLD = 1e-3

#: Second-smallest singular value of the normalised DLT system, relative to the
#: largest, below which the null space is more than one-dimensional (a critical
#: configuration: the solution is not unique even though the points are 3-D).
_NULL_SPACE_GAP = 1e-8


# --------------------------------------------------------------------------- helpers


def _points(value, columns: int, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim != 2 or array.shape[1] != columns:
        raise InvalidInputError(f"{name} must have shape (N, {columns}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{name} contains NaN or infinite values; drop those correspondences")
    return array


def _correspondences(world_points, image_points) -> tuple[np.ndarray, np.ndarray]:
    world = _points(world_points, 3, "world_points")
    image = _points(image_points, 2, "image_points")
    if world.shape[0] != image.shape[0]:
        raise InvalidInputError(
            f"world_points and image_points must pair up: {world.shape[0]} world vs {image.shape[0]} image points"
        )
    return world, image


def _require_points(n: int, minimum: int, requirement: str) -> None:
    """Raise :class:`UnderdeterminedError` ``"<requirement>, got <n>"`` if ``n < minimum``.

    ``requirement`` says what the method needs and why, e.g. "DLT needs at least 6
    point correspondences for the 11 unknowns of M".
    """
    if n < minimum:
        raise UnderdeterminedError(f"{requirement}, got {n}")


def _require_non_planar(world: np.ndarray, threshold: float, message: str) -> None:
    """Raise :class:`DegenerateGeometryError` if the world points (N, 3) are (nearly) coplanar.

    Coplanar means :func:`planarity_ratio` ``<= threshold``; ``message`` is a
    :meth:`str.format` template that may use ``{ratio}`` and ``{threshold}``.
    """
    ratio = planarity_ratio(world)
    if ratio <= threshold:
        raise DegenerateGeometryError(message.format(ratio=ratio, threshold=threshold))


def planarity_ratio(points) -> float:
    """Smallest over largest singular value of the centred points (N, 3).

    0 for coplanar (or collinear / coincident) points, about 0.3-1 for a
    well-spread 3-D rig: the relative thickness of the point cloud.
    """
    P = _points(points, 3, "points")
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if s.size < 3 or s[0] == 0.0:
        return 0.0
    return float(s[2] / s[0])


def _similarity_normaliser(points: np.ndarray) -> np.ndarray:
    """Hartley: centroid to the origin, mean distance sqrt(dim). Returns (dim+1, dim+1)."""
    dim = points.shape[1]
    centroid = points.mean(axis=0)
    mean_distance = np.mean(np.linalg.norm(points - centroid, axis=1))
    if mean_distance == 0.0:
        raise DegenerateGeometryError("all points coincide; a projection cannot be estimated from one point")
    scale = np.sqrt(dim) / mean_distance
    T = np.eye(dim + 1)
    T[:dim, :dim] *= scale
    T[:dim, dim] = -scale * centroid
    return T


def project_with_matrix(M, world_points) -> np.ndarray:
    """Pixels ``(N, 2)`` of world points ``(N, 3)`` under ``M`` (seed eq. 1.49)."""
    M = np.asarray(M, dtype=float)
    P = np.column_stack([_points(world_points, 3, "world_points"), np.ones(len(world_points))])
    h = P @ M.T
    return h[:, :2] / h[:, 2:3]


# --------------------------------------------------------------------------- DLT


def estimate_projection_matrix(
    world_points,
    image_points,
    *,
    planarity_threshold: float = DEFAULT_PLANARITY_THRESHOLD,
) -> np.ndarray:
    """Linear estimate of the projection matrix ``M`` (DLT, seed eqs. 1.99-1.100).

    Each correspondence gives ``(m1 - u_i m3).P_i = 0`` and
    ``(m2 - v_i m3).P_i = 0`` (1.99); stacked, ``P m = 0`` (2N, 12) is solved
    for ``|m| = 1`` by the smallest right singular vector (1.61-1.71). Points and
    pixels are first Hartley-normalised (centroid at the origin, mean distance
    sqrt(3) resp. sqrt(2)) and ``M`` is denormalised afterwards, which makes the
    system far better conditioned than raw pixels and metres.

    Parameters
    ----------
    world_points : array_like, shape (N, 3)
        Points in the world frame (any unit, e.g. metres), ``N >= 6``, not coplanar.
    image_points : array_like, shape (N, 2)
        Their pixels ``(u, v)``.
    planarity_threshold : float
        Minimum :func:`planarity_ratio` of the world points (default 1e-3).

    Returns
    -------
    M : ndarray, shape (3, 4)
        Scaled so ``|M[2, :3]| = 1`` and signed so the points have positive depth
        ``M[2] . P``.

    Raises
    ------
    InvalidInputError
        Shapes do not match or values are not finite.
    UnderdeterminedError
        Fewer than 6 correspondences (also a :class:`DegenerateGeometryError`).
    DegenerateGeometryError
        Coplanar (or nearly) world points, or a critical configuration where the
        solution is not unique.
    """
    world, image = _correspondences(world_points, image_points)
    n = world.shape[0]
    # 11 unknowns, 2 equations per point (seed 1.100).
    _require_points(n, 6, "DLT needs at least 6 point correspondences for the 11 unknowns of M")
    _require_non_planar(
        world,
        planarity_threshold,
        "the world points are coplanar (thickness/extent {ratio:.1e} <= {threshold:.0e}): "
        "a plane leaves the z-column of M undetermined, so the DLT needs a non-planar rig; "
        "for a planar target use tsai_calibrate or calibrate_planar",
    )
    T_world = _similarity_normaliser(world)  # (4, 4)
    T_image = _similarity_normaliser(image)  # (3, 3)
    P = np.column_stack([world, np.ones(n)]) @ T_world.T  # (N, 4) normalised
    uv = np.column_stack([image, np.ones(n)]) @ T_image.T  # (N, 3) normalised
    u, v = uv[:, 0:1], uv[:, 1:2]
    zeros = np.zeros_like(P)
    # Seed eq. 1.100: rows [P^T, 0, -u P^T] and [0, P^T, -v P^T].
    system = np.empty((2 * n, 12))
    system[0::2] = np.hstack([P, zeros, -u * P])
    system[1::2] = np.hstack([zeros, P, -v * P])
    m, singular = _homogeneous_svd(system)
    if singular[-2] <= _NULL_SPACE_GAP * singular[0]:
        raise DegenerateGeometryError(
            "the DLT solution is not unique (two near-zero singular values): the points and the "
            "camera centre lie on a critical configuration (e.g. a twisted cubic or two lines); "
            "spread the points over the volume"
        )
    M = np.linalg.solve(T_image, m.reshape(3, 4)) @ T_world  # denormalise
    M /= np.linalg.norm(M[2, :3])
    depth = np.column_stack([world, np.ones(n)]) @ M[2]
    if np.median(depth) < 0:
        M = -M  # M and -M project identically; choose points in front
    return M


# --------------------------------------------------------------------------- decomposition


# The seed's single-view solvers (this module, radial, tsai) report a camera as
# K, R, t; their result types share these accessors as properties.
def _pose_matrix(R, t) -> np.ndarray:
    """(4, 4) ``[[R, t], [0, 1]]`` as given: no orthonormality check (unlike
    :func:`~camcal_ros.core.transforms.make_transform`), so a linear estimate is
    reported unchanged."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _intrinsics_of(result) -> Intrinsics:
    """:class:`Intrinsics` of ``K`` (skew included)."""
    return Intrinsics.from_K(result.K)


def _T_camera_world_of(result) -> np.ndarray:
    """(4, 4) rigid transform mapping world points into the camera frame."""
    return _pose_matrix(result.R, result.t)


class ProjectionDecomposition(NamedTuple):
    """``M ~ K [R | t]``; unpacks as ``K, R, t``.

    Attributes
    ----------
    K : ndarray, shape (3, 3)
        Intrinsics with skew, ``K[2, 2] = 1``, positive diagonal (pixels).
    R : ndarray, shape (3, 3)
        ``R_camera_world``, a proper rotation.
    t : ndarray, shape (3,)
        World origin in the camera frame (world units).
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def intrinsics(self) -> Intrinsics:
        """:class:`Intrinsics` of ``K`` (skew included)."""
        return _intrinsics_of(self)

    @property
    def T_camera_world(self) -> np.ndarray:
        """(4, 4) rigid transform mapping world points into the camera frame."""
        return _T_camera_world_of(self)

    @property
    def seed_parameters(self) -> tuple[float, float, float, float, float]:
        """``(alpha, beta, theta, u0, v0)`` of seed eq. 1.42, theta in radians."""
        return self.intrinsics.to_seed()


def decompose_projection_matrix(M, *, world_points=None) -> ProjectionDecomposition:
    """Split ``M`` into ``K``, ``R``, ``t`` by the seed's formulas (1.101-1.115).

    With ``M = rho [A | b]`` and rows ``a1, a2, a3`` of ``A`` (1.101-1.102)::

        rho   = epsilon / |a3|                                   (1.103)
        r3    = rho a3
        u0    = rho^2 (a1 . a3),   v0 = rho^2 (a2 . a3)          (1.104-1.105)
        cos(theta) = -((a1 x a3).(a2 x a3)) / (|a1 x a3| |a2 x a3|)   (1.112)
        alpha = rho^2 |a1 x a3| sin(theta)                       (1.109)
        beta  = rho^2 |a2 x a3| sin(theta)                       (1.110)
        r1    = (a2 x a3) / |a2 x a3|,  r2 = r3 x r1             (1.113-1.114)
        t     = rho K^-1 b                                       (1.115)

    ``K = [[alpha, -alpha cot(theta), u0], [0, beta / sin(theta), v0], [0, 0, 1]]``.
    ``epsilon = sign(det A)`` (see the module docstring); ``R`` is then a proper
    rotation and ``K R = rho A`` holds exactly, so ``K [R | t] = rho M``.

    Parameters
    ----------
    M : array_like, shape (3, 4)
        Any non-zero scale and sign.
    world_points : array_like, shape (N, 3), optional
        If given, their depths under the decomposition are checked to be positive.

    Returns
    -------
    ProjectionDecomposition
        ``(K, R, t)``.

    Raises
    ------
    InvalidInputError
        Wrong shape or non-finite values.
    DegenerateGeometryError
        ``A`` is singular (not a finite projective camera), or the given world
        points come out behind the camera (a mirrored, left-handed world frame).
    """
    M = np.asarray(M, dtype=float)
    if M.shape != (3, 4):
        raise InvalidInputError(f"M must have shape (3, 4), got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise InvalidInputError("M contains NaN or infinite values")
    A, b = M[:, :3], M[:, 3]
    a1, a2, a3 = A
    norm_a3 = np.linalg.norm(a3)
    det_A = np.linalg.det(A)
    if norm_a3 == 0.0 or abs(det_A) <= 1e-12 * np.prod(np.linalg.norm(A, axis=1)):
        raise DegenerateGeometryError(
            "the left 3x3 block of M is singular: M is not a finite projective camera "
            "(camera centre at infinity or rank-deficient M)"
        )
    epsilon = 1.0 if det_A > 0 else -1.0
    rho = epsilon / norm_a3  # seed eq. 1.103
    r3 = rho * a3
    u0 = rho**2 * (a1 @ a3)  # seed eq. 1.104
    v0 = rho**2 * (a2 @ a3)  # seed eq. 1.105
    c13 = np.cross(a1, a3)
    c23 = np.cross(a2, a3)
    n13, n23 = np.linalg.norm(c13), np.linalg.norm(c23)
    cos_theta = -(c13 @ c23) / (n13 * n23)  # seed eq. 1.112
    cos_theta = float(np.clip(cos_theta, -1.0, 1.0))
    sin_theta = np.sqrt(1.0 - cos_theta**2)  # theta in (0, pi), sin > 0 (seed, after 1.108)
    alpha = rho**2 * n13 * sin_theta  # seed eq. 1.109
    beta = rho**2 * n23 * sin_theta  # seed eq. 1.110
    r1 = c23 / n23  # seed eq. 1.113
    r2 = np.cross(r3, r1)  # seed eq. 1.114
    R = np.vstack([r1, r2, r3])
    K = np.array(
        [
            [alpha, -alpha * cos_theta / sin_theta, u0],  # seed eq. 1.42
            [0.0, beta / sin_theta, v0],
            [0.0, 0.0, 1.0],
        ]
    )
    t = rho * np.linalg.solve(K, b)  # seed eq. 1.115
    if world_points is not None:
        world = _points(world_points, 3, "world_points")
        depth = world @ R[2] + t[2]
        if np.median(depth) <= 0:
            raise DegenerateGeometryError(
                "with positive focal lengths and a proper rotation, M puts these world points behind "
                "the camera: the world frame is mirrored (left-handed) or M does not belong to them"
            )
    return ProjectionDecomposition(K=K, R=R, t=t)


def rq_decomposition(A) -> tuple[np.ndarray, np.ndarray]:
    """``A = K R`` with ``K`` upper triangular, positive diagonal, ``R`` orthogonal.

    Parameters
    ----------
    A : array_like, shape (3, 3)
        Non-singular, e.g. the left block of a projection matrix.

    Returns
    -------
    K : ndarray, shape (3, 3)
        Upper triangular with ``K[i, i] > 0``; not normalised (``K @ R == A``).
    R : ndarray, shape (3, 3)
        Orthogonal; ``det R = sign(det A)``, so a proper rotation iff ``det A > 0``.

    Raises
    ------
    DegenerateGeometryError
        ``A`` is singular (the factorisation is then not unique).
    """
    A = np.asarray(A, dtype=float)
    if A.shape != (3, 3):
        raise InvalidInputError(f"A must have shape (3, 3), got {A.shape}")
    if not np.all(np.isfinite(A)):
        raise InvalidInputError("A contains NaN or infinite values")
    K, R = scipy.linalg.rq(A)
    diag = np.diag(K)
    if np.any(np.abs(diag) <= 1e-12 * np.max(np.abs(A))):
        raise DegenerateGeometryError("A is singular: its RQ decomposition is not unique")
    signs = np.sign(diag)
    # K R = (K S)(S R) for S = diag(+-1), S^2 = I: move signs into R.
    return K * signs, signs[:, None] * R
