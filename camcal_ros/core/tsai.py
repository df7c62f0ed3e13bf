"""Tsai's calibration from one view of a planar target (seed 1.3.4; Tsai 1987).

Frames and units (the seed's, Table 1.1)
----------------------------------------
World points ``(x, y, z)`` lie on the target plane ``z = 0``. Image points
``(u, v)`` are *metric* image-plane coordinates centred on the image centre,
``u`` to the right and ``v`` **up** (seed 1.139-1.140, see :func:`pixel_to_metric`).
``R``, ``t`` map world points into the seed's camera frame (x right, y up, z
forward); ``u = f x_c / z_c``, ``v = f y_c / z_c``; ``f`` is in the units of
``(u, v)`` (e.g. mm when ``dx, dy`` are in mm per pixel). That camera frame is a
mirror image of the REP-103 optical frame (y down); :attr:`TsaiResult.T_optical_world`
gives the pose in the optical frame for a right-handed target frame.

Radial distortion (step 7, seed 1.158-1.160): the observed point times
``1 + k1 d^2`` is the ideal one, ``d^2 = u^2 + v^2`` of the *observed* point (the
same direction convention as :mod:`camcal_ros.core.radial`, opposite to OpenCV's).

Deviation from the printed seed, step 5
---------------------------------------
The seed's formulas for the third row, ``r31 = (1 - r11^2 - r12 r21) / r13``,
``r32 = (1 - r21 r12 - r22^2) / r23`` (1.153-1.154), equal a rotation's entries
only when ``R^2`` has unit diagonal (e.g. the rotation about one axis of the
worked example); for a general pose they give ``|r31| > 1``. This module uses the
orthonormal completion instead: ``|r31| = sqrt(1 - r11^2 - r21^2)``,
``|r32| = sqrt(1 - r12^2 - r22^2)`` (unit columns), ``r31 r32`` of the sign of
``-(r11 r12 + r21 r22)`` (orthogonal columns), the larger of the two positive
first (the seed's positive root), with the sign settled by ``f`` in step 6 as the
seed says. After that
flip the third column is ``c1 x c2`` so ``R`` is a proper rotation; the seed's
printed final ``r13 = -0.5`` for Table 1.1 gives ``det R = 0.5`` (not a rotation),
whereas ``R`` here has ``r13 = +0.5``. Every other printed value is reproduced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arrays import frozen_copy
from .dlt import _pose_matrix, _require_points, _T_camera_world_of
from .errors import DegenerateGeometryError, InvalidInputError
from .intrinsics import Intrinsics
from .linalg import solve_linear_least_squares
from .optimize import OptimizeResult, levenberg_marquardt
from .radial import seed_distort

__all__ = ["TsaiResult", "tsai_calibrate", "pixel_to_metric", "metric_to_pixel"]

#: Mirror between the seed's camera frame (y up) and the optical frame (y down).
_FLIP_Y = np.diag([1.0, -1.0, 1.0])


# --------------------------------------------------------------------------- pixel <-> metric


def _pixel_parameters(image_center, pixel_size, aspect):
    centre = np.asarray(image_center, dtype=float).ravel()
    size = np.asarray(pixel_size, dtype=float).ravel()
    if centre.shape != (2,) or not np.all(np.isfinite(centre)):
        raise InvalidInputError(f"image_center must be finite (u0, v0) in pixels, got {image_center!r}")
    if size.shape != (2,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise InvalidInputError(f"pixel_size must be positive (dx, dy), got {pixel_size!r}")
    if not (np.isfinite(aspect) and aspect > 0):
        raise InvalidInputError(f"aspect (tau) must be a positive number, got {aspect!r}")
    return centre, size, float(aspect)


def pixel_to_metric(pixels, image_center, pixel_size, aspect: float = 1.0) -> np.ndarray:
    """Seed eqs. 1.139-1.140: ``u = tau dx (c - u0)``, ``v = -dy (r - v0)``.

    Parameters
    ----------
    pixels : array_like, shape (N, 2)
        ``(c, r)``: column and row, i.e. OpenCV's ``(u, v)`` pixel coordinates.
    image_center : array_like, shape (2,)
        ``(u0, v0)``: column and row of the image centre, pixels.
    pixel_size : array_like, shape (2,)
        ``(dx, dy)``: pixel width and height (e.g. mm).
    aspect : float
        ``tau``, the aspect-ratio correction factor.

    Returns
    -------
    ndarray, shape (N, 2)
        Metric ``(u, v)``, ``u`` right, ``v`` up.
    """
    centre, (dx, dy), tau = _pixel_parameters(image_center, pixel_size, aspect)
    cr = np.asarray(pixels, dtype=float)
    if cr.ndim != 2 or cr.shape[1] != 2:
        raise InvalidInputError(f"pixels must have shape (N, 2) as (column, row), got {cr.shape}")
    return np.column_stack([tau * dx * (cr[:, 0] - centre[0]), -dy * (cr[:, 1] - centre[1])])


def metric_to_pixel(points_uv, image_center, pixel_size, aspect: float = 1.0) -> np.ndarray:
    """Inverse of :func:`pixel_to_metric`: metric ``(u, v)`` (N, 2) -> pixels ``(c, r)``."""
    centre, (dx, dy), tau = _pixel_parameters(image_center, pixel_size, aspect)
    uv = np.asarray(points_uv, dtype=float)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InvalidInputError(f"points_uv must have shape (N, 2), got {uv.shape}")
    return np.column_stack([uv[:, 0] / (tau * dx) + centre[0], centre[1] - uv[:, 1] / dy])


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class TsaiResult:
    """Outcome of :func:`tsai_calibrate`, with the intermediates of each step.

    Attributes
    ----------
    R : ndarray, shape (3, 3)
        Proper rotation, world -> the seed's camera frame (module docstring).
    t : ndarray, shape (3,)
        ``(t_x, t_y, t_z)``, world units.
    f : float
        Focal length in the units of the image coordinates.
    k1 : float
        Radial coefficient of step 7 (0 unless ``estimate_k1``), 1 / (image units)^2.
    rms : float
        Reprojection RMS per 2-D point, in image-plane units (both coordinates).
    mu : ndarray, shape (5,)
        Step 1: ``(r11, r12, r21, r22, t_x) / t_y`` (seed 1.141-1.142).
    U, D, ty_squared : float
        Step 2 (1.143): ``U = mu1^2 + ... + mu4^2``, ``D = mu1 mu4 - mu2 mu3``.
    step3 : ndarray, shape (5,)
        ``(r11, r12, r21, r22, t_x)`` for ``t_y > 0`` (1.144-1.148).
    reference_point : int
        Index of the point farthest from the image centre used in step 4.
    xi : ndarray, shape (2,)
        ``(xi_x, xi_y)`` of step 4 (1.149-1.150), computed from ``step3``.
    ty_flipped : bool
        Whether step 4 changed the sign of ``t_y``.
    step5 : ndarray, shape (5,)
        ``(r13, r23, r31, r32, r33)`` before the sign test of step 6 (module docstring).
    step6 : ndarray, shape (2,)
        ``(f, t_z)`` as solved from (1.156-1.157), before any flip.
    f_flipped : bool
        Whether ``f < 0`` flipped ``r13, r23, r31, r32, f, t_z``.
    optimize : OptimizeResult or None
        Step 7's solve of ``f, t_z, k1`` (1.160), if requested.
    """

    R: np.ndarray
    t: np.ndarray
    f: float
    k1: float
    rms: float
    mu: np.ndarray
    U: float
    D: float
    ty_squared: float
    step3: np.ndarray
    reference_point: int
    xi: np.ndarray
    ty_flipped: bool
    step5: np.ndarray
    step6: np.ndarray
    f_flipped: bool
    optimize: OptimizeResult | None = None

    @property
    def tx(self) -> float:
        return float(self.t[0])

    @property
    def ty(self) -> float:
        return float(self.t[1])

    @property
    def tz(self) -> float:
        return float(self.t[2])

    T_camera_world = property(
        _T_camera_world_of, doc="(4, 4) ``[R | t]``: world -> the seed's camera frame (x right, y up, z forward)."
    )

    @property
    def T_optical_world(self) -> np.ndarray:
        """(4, 4) pose of the target in the REP-103 optical frame (x right, y down, z forward).

        For a right-handed target frame with the points at ``z = 0``: the seed's
        camera frame is the optical frame mirrored in y, and Tsai's ``R`` is the
        proper rotation of a target frame mirrored in z (the two agree on the
        plane ``z = 0``), so ``R_optical = diag(1,-1,1) R diag(1,1,-1)``.
        """
        return _pose_matrix(_FLIP_Y @ self.R @ np.diag([1.0, 1.0, -1.0]), _FLIP_Y @ self.t)

    def to_intrinsics(self, image_center, pixel_size, aspect: float = 1.0) -> Intrinsics:
        """Pixel intrinsics: ``fx = f / (tau dx)``, ``fy = f / dy``, principal point ``image_center``."""
        centre, (dx, dy), tau = _pixel_parameters(image_center, pixel_size, aspect)
        return Intrinsics(fx=self.f / (tau * dx), fy=self.f / dy, cx=centre[0], cy=centre[1])

    def project(self, world_points) -> np.ndarray:
        """Model metric image points ``(u, v)`` (N, 2) of world points (N, 3), k1 included."""
        X = np.asarray(world_points, dtype=float) @ self.R.T + self.t
        ideal = self.f * X[:, :2] / X[:, 2:3]
        return seed_distort(ideal, [self.k1]) if self.k1 != 0.0 else ideal


# --------------------------------------------------------------------------- calibration


def tsai_calibrate(
    world_points,
    image_points,
    *,
    estimate_k1: bool = False,
    max_iterations: int = 100,
) -> TsaiResult:
    """Tsai's method, steps 1-7 of the seed (1.141-1.160), for a coplanar target.

    Parameters
    ----------
    world_points : array_like, shape (N, 3) or (N, 2)
        Target points with ``z = 0`` (a 2-column array is taken as ``(x, y)``),
        ``N >= 5``, not collinear.
    image_points : array_like, shape (N, 2)
        Metric image coordinates ``(u, v)`` (seed Table 1.1; see :func:`pixel_to_metric`).
    estimate_k1 : bool
        Run step 7: solve ``f, t_z, k1`` non-linearly (needs ``N >= 3`` points off
        the image's horizontal axis; uses the v-equation, as the seed).
    max_iterations : int
        Cap for step 7's Levenberg-Marquardt.

    Returns
    -------
    TsaiResult

    Raises
    ------
    InvalidInputError
        Bad shapes, non-finite values, or points off the plane ``z = 0``.
    UnderdeterminedError
        Fewer than 5 points.
    DegenerateGeometryError
        Collinear points, the world origin on the camera's y = 0 plane
        (``t_y ~ 0``), or a target parallel to the image plane (``f`` and ``t_z``
        inseparable).
    """
    world = np.asarray(world_points, dtype=float)
    image = np.asarray(image_points, dtype=float)
    if world.ndim != 2 or world.shape[1] not in (2, 3):
        raise InvalidInputError(f"world_points must have shape (N, 3) or (N, 2), got {world.shape}")
    if image.ndim != 2 or image.shape[1] != 2:
        raise InvalidInputError(f"image_points must have shape (N, 2) as metric (u, v), got {image.shape}")
    if world.shape[0] != image.shape[0]:
        raise InvalidInputError(
            f"world_points and image_points must pair up: {world.shape[0]} vs {image.shape[0]} points"
        )
    if not (np.all(np.isfinite(world)) and np.all(np.isfinite(image))):
        raise InvalidInputError("world_points and image_points must be finite")
    n = world.shape[0]
    _require_points(n, 5, "Tsai's step 1 has 5 unknowns and needs at least 5 points")
    x, y = world[:, 0], world[:, 1]
    extent = max(float(np.max(np.abs(world[:, :2]))), 1.0)
    if world.shape[1] == 3 and np.max(np.abs(world[:, 2])) > 1e-9 * extent:
        raise InvalidInputError(
            f"tsai_calibrate implements the coplanar variant: world points must have z = 0, got max |z| = "
            f"{np.max(np.abs(world[:, 2])):.3g}; express them in the target's own plane frame"
        )
    centred_xy = world[:, :2] - world[:, :2].mean(axis=0)
    s_xy = np.linalg.svd(centred_xy, compute_uv=False)
    if s_xy[1] <= 1e-9 * s_xy[0]:
        raise DegenerateGeometryError("the world points are collinear: a plane pose needs points spread in 2-D")
    u, v = image[:, 0], image[:, 1]

    # ---- step 1 (seed 1.141-1.142): A mu = b.
    A = np.column_stack([v * x, v * y, -u * x, -u * y, v])
    try:
        mu = solve_linear_least_squares(A, u)
    except DegenerateGeometryError as error:
        raise DegenerateGeometryError(
            "Tsai step 1 is rank deficient: the world origin lies (almost) on the camera's y = 0 "
            "plane (t_y ~ 0), or the points are degenerate; move the world origin off the image's "
            f"horizontal axis ({error})"
        ) from error

    # ---- step 2 (seed 1.143): t_y^2.
    U = float(mu[0] ** 2 + mu[1] ** 2 + mu[2] ** 2 + mu[3] ** 2)
    D = float(mu[0] * mu[3] - mu[1] * mu[2])
    if abs(D) > 1e-12 * U:
        ty2 = (U - np.sqrt(max(U**2 - 4.0 * D**2, 0.0))) / (2.0 * D**2)
    elif mu[0] ** 2 + mu[1] ** 2 > 1e-12 * U:
        ty2 = 1.0 / (mu[0] ** 2 + mu[1] ** 2)
    else:
        ty2 = 1.0 / (mu[2] ** 2 + mu[3] ** 2)

    # ---- step 3 (seed 1.144-1.148): t_y > 0 first.
    def rows_from(ty: float) -> np.ndarray:
        return np.array([mu[0] * ty, mu[1] * ty, mu[2] * ty, mu[3] * ty, mu[4] * ty])

    ty = float(np.sqrt(ty2))
    step3 = rows_from(ty)

    # ---- step 4 (seed 1.149-1.150): sign of t_y from the point farthest from the centre.
    ref = int(np.argmax(u**2 + v**2))
    r11, r12, r21, r22, tx = step3
    xi = np.array([r11 * x[ref] + r12 * y[ref] + tx, r21 * x[ref] + r22 * y[ref] + ty])
    # Seed: flip if xi_x, xi_y differ in sign from u, v. For exact data the two
    # components agree; the dot product makes the test immune to a component ~0.
    ty_flipped = bool(xi[0] * u[ref] + xi[1] * v[ref] < 0)
    if ty_flipped:
        ty = -ty
        r11, r12, r21, r22, tx = rows_from(ty)

    # ---- step 5 (seed 1.151-1.155, third row corrected: module docstring).
    r13 = np.sqrt(max(1.0 - r11**2 - r12**2, 0.0))  # seed eq. 1.151
    r23 = np.sqrt(max(1.0 - r21**2 - r22**2, 0.0))  # seed eq. 1.152
    if r11 * r21 + r12 * r22 > 0:  # rows 1, 2 orthogonal: r13 r23 = -(r11 r21 + r12 r22)
        r23 = -r23
    r31 = np.sqrt(max(1.0 - r11**2 - r21**2, 0.0))  # unit first column
    r32 = np.sqrt(max(1.0 - r12**2 - r22**2, 0.0))  # unit second column
    if r31 * r32 * (r11 * r12 + r21 * r22) > 0:  # columns 1, 2 orthogonal
        if r31 >= r32:
            r32 = -r32
        else:
            r31 = -r31
    r33 = r11 * r22 - r12 * r21  # (c1 x c2)_z, independent of the signs still open
    step5 = np.array([r13, r23, r31, r32, r33])

    # ---- step 6 (seed 1.156-1.157): [r21 x + r22 y + ty, -v] [f, tz]^T = (r31 x + r32 y) v.
    # A target parallel to the image plane has constant depth: v is then
    # proportional to the first column and r31 = r32 = 0, so f and t_z only
    # appear as f / t_z. (r31, r32 are square roots, hence ~1e-8 from rounding.)
    parallel = (
        "Tsai step 6 cannot separate f and t_z: the target is (nearly) parallel to the image "
        "plane, or all points lie on the image's horizontal axis; tilt the target relative to the camera"
    )
    numerator = r21 * x + r22 * y + ty
    rhs = (r31 * x + r32 * y) * v
    if np.linalg.norm(rhs) <= 1e-6 * np.linalg.norm(numerator * v):
        raise DegenerateGeometryError(parallel)
    A6 = np.column_stack([numerator, -v])
    try:
        f, tz = solve_linear_least_squares(A6, rhs)
    except DegenerateGeometryError as error:
        raise DegenerateGeometryError(f"{parallel} ({error})") from error
    step6 = np.array([f, tz])
    f_flipped = bool(f < 0)
    if f_flipped:
        r13, r23, r31, r32, f, tz = -r13, -r23, -r31, -r32, -f, -tz

    # Proper rotation: the data fix columns 1 and 2; column 3 = c1 x c2.
    c1 = np.array([r11, r21, r31])
    c2 = np.array([r12, r22, r32])
    R = np.column_stack([c1, c2, np.cross(c1, c2)])
    # Noise leaves the columns slightly non-orthonormal: nearest rotation (SVD).
    Uo, _, Vt = np.linalg.svd(R)
    R = Uo @ np.diag([1.0, 1.0, np.linalg.det(Uo @ Vt)]) @ Vt
    t = np.array([tx, ty, tz])

    k1 = 0.0
    solution = None
    if estimate_k1:
        # ---- step 7 (seed 1.158-1.160): v_i (1 + k1 d^2) = f Y_i / (W_i + tz).
        d2 = u**2 + v**2
        Yc = world[:, :2] @ R[1, :2] + t[1]
        Wc = world[:, :2] @ R[2, :2]

        def residuals(p):
            return v * (1.0 + p[2] * d2) - p[0] * Yc / (Wc + p[1])

        def jacobian(p):
            z = Wc + p[1]
            return np.column_stack([-Yc / z, p[0] * Yc / z**2, v * d2])

        solution = levenberg_marquardt(
            residuals,
            np.array([f, tz, 0.0]),
            jacobian,
            max_iterations=max_iterations,
            ftol=1e-15,
            xtol=1e-15,
            gtol=1e-15,
            scaling="marquardt",
        )
        f, tz, k1 = (float(value) for value in solution.x)
        t = np.array([tx, ty, tz])

    X = world[:, :2] @ R[:, :2].T + t
    if np.median(X[:, 2]) <= 0:
        raise DegenerateGeometryError(
            "Tsai's solution puts the target behind the camera; check the image coordinates' signs"
        )
    ideal = f * X[:, :2] / X[:, 2:3]
    model = seed_distort(ideal, [k1]) if k1 != 0.0 else ideal
    rms = float(np.sqrt(np.mean(np.sum((model - image) ** 2, axis=1))))

    return TsaiResult(
        R=frozen_copy(R),
        t=frozen_copy(t),
        f=float(f),
        k1=float(k1),
        rms=rms,
        mu=frozen_copy(mu),
        U=U,
        D=D,
        ty_squared=float(ty2),
        step3=frozen_copy(step3),
        reference_point=ref,
        xi=frozen_copy(xi),
        ty_flipped=ty_flipped,
        step5=frozen_copy(step5),
        step6=frozen_copy(step6),
        f_flipped=f_flipped,
        optimize=solution,
    )
