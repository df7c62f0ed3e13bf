"""Production calibration: planar targets with unknown poses, and tracked targets.

:func:`calibrate_planar`
    A planar target seen in V views at unknown poses (what OpenCV's
    ``calibrateCamera`` solves). Zhang's closed form and homography poses start
    a sparse bundle adjustment over intrinsics, distortion and every view's pose.
:func:`calibrate_known_poses`
    The target rides on a tracked frame whose pose ``T_world_tracked_i`` is known
    per view (motion capture, robot kinematics). Only intrinsics, distortion and
    one ``T_camera_world`` are unknown (plus, optionally, the target's offset on
    the tracked frame): far fewer unknowns, hence a much better-determined focal
    length. ``camera_on_tracked=True`` is the mirror case (eye-in-hand: camera on
    the tracked frame, target fixed in the world).

Parameters held fixed (``fix``)
-------------------------------
Names of the camera vector ``fx, fy, cx, cy, skew`` and of the model's
distortion coefficients (``k1 k2 p1 p2 k3`` for plumb_bob,
``k1 k2 p1 p2 k3 k4 k5 k6`` for rational_polynomial, ``k1 k2 k3 k4`` for
equidistant), and the groups ``"principal_point"`` (cx, cy), ``"focal"``
(fx, fy), ``"tangential"`` (p1, p2), ``"distortion"`` (every coefficient).
``"aspect"`` ties ``fy / fx`` to its initial value (1 without
``initial_intrinsics``; OpenCV's ``CALIB_FIX_ASPECT_RATIO``). A string may list
several names separated by commas. Fixed values come from
``initial_intrinsics`` / ``initial_distortion``; without them a fixed principal
point sits at the image centre ``((w - 1) / 2, (h - 1) / 2)`` and fixed
coefficients are 0 (fixing a focal length needs ``initial_intrinsics``).
**Skew is always fixed at 0** unless ``estimate_skew=True``; listing ``"skew"`` in
``fix`` is allowed and redundant.

How many views (planar)
-----------------------
Each view at a new board orientation gives two constraints on the intrinsics
(Zhang 2000), so ``ceil(n / 2)`` differently oriented views are needed for ``n``
free intrinsics among focal (2, or 1 with ``"aspect"``), cx, cy and skew: 2 views
by default, 3 with ``estimate_skew``, 1 with the principal point fixed. Fewer
raises :class:`InsufficientDataError`; views that are all parallel (the same
board orientation, whatever the translation) raise
:class:`DegenerateGeometryError` when the principal point is free, as do views
that are all fronto-parallel when the focal length is free. Distortion is
estimated from the same data; more views covering the image corners improve it.

What every result carries (``cross_validate=True``, the default)
----------------------------------------------------------------
Besides the formal ``std``: ``std_cross_validation``, a grouped
leave-views-out jackknife (:mod:`cross_validation`; gates judge the larger of
the two, ``CalibrationResult.std_for_gates``); ``model_diagnostics``, binned
residuals and likelihood-ratio tests of board warp and a richer lens model
with advice in the message (:mod:`residual_diagnostics`); and
``projection_uncertainty``, mrcal's picture of the reprojection uncertainty
over the image (:mod:`projection_uncertainty`). A parameter the data cannot
determine has std ``inf`` and is named in ``std_undetermined``, never 0.

Tracked-pose faults
-------------------
``calibrate_known_poses`` estimates the pose noise by default (``"auto"``).
Tracked positions far from all others (a tracker glitch, 1 km or 1e300 m) are
rejected at the door (``views_rejected``). A solve that cannot start or
diverges raises a typed error whose message names the likely cause: identity
("tracking lost") or repeated poses, millimetres, and otherwise a clock offset,
inverted poses, the wrong mount or a missing target offset; the same faults
seen in the poses alone are a warning in a result's message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import bundle
from .cross_validation import CrossValidation, jackknife
from .errors import (
    ConfigurationError,
    ConvergenceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidInputError,
)
from .hand_eye import robust_average_pose, solve_robot_world_hand_eye
from .intrinsics import DISTORTION_COEFFICIENTS, INTRINSIC_NAMES, Distortion, Intrinsics
from .projection import undistort_points
from .projection_uncertainty import projection_uncertainty_grid
from .residual_diagnostics import diagnose_solution
from .result import CalibrationResult
from .robust import check_loss
from .transforms import invert_transform, make_transform
from .uncertainty import PoseNoisePrior, Uncertainty, estimate_uncertainty
from .variance_components import (
    DEFAULT_TUNING,
    POSE_SIGMA_LIMITS,
    iterate_on_linearisation,
    largest_sigma_change,
)
from .zhang import (
    MIN_FORESHORTENING,
    estimate_homographies,
    poses_from_homographies,
    view_foreshortening,
    zhang_solve,
)

__all__ = ["calibrate_planar", "calibrate_known_poses", "check_fix", "FIX_GROUPS"]

#: Group names accepted in ``fix`` besides the parameter names.
FIX_GROUPS: dict[str, tuple[str, ...]] = {
    "principal_point": ("cx", "cy"),
    "focal": ("fx", "fy"),
    "tangential": ("p1", "p2"),
}

#: Board normals all within this angle (radians) of their mean count as
#: parallel: the principal point is then undetermined.
_PARALLEL_VIEWS_RAD = math.radians(3.0)

#: Rounds of outlier rejection at most.
_MAX_OUTLIER_ROUNDS = 20

#: Range of estimated tracked-pose sigmas (:class:`variance_components.PoseSigmaLimits`
#: says why each bound exists); re-exported under their old names.
MIN_POSE_SIGMA_M = POSE_SIGMA_LIMITS.min_m
MIN_POSE_SIGMA_RAD = POSE_SIGMA_LIMITS.min_rad
MAX_POSE_SIGMA_M = POSE_SIGMA_LIMITS.max_m
MAX_POSE_SIGMA_RAD = POSE_SIGMA_LIMITS.max_rad

_STATUS_TEXT = {
    "cost": "converged (cost change below tolerance)",
    "gradient": "converged (gradient below tolerance)",
    "step": "converged (no further decrease possible)",
    "max_iterations": "NOT converged: stopped at max_iterations (raise max_iterations, or check the data)",
}


_INITIAL_ESTIMATE_UNUSABLE = (
    "the initial estimate puts target points behind the camera or the solve diverged; "
    "check that object_points and image_points correspond (same order) and the target is planar"
)

#: Tracked translations with a median norm above this (metres) are not metres.
_IMPLAUSIBLE_TRACKED_DISTANCE_M = 50.0
#: A tracked position farther from the median position than this many times the
#: median distance to it (and 1 m) is a glitch: every view sees the same target in
#: the camera's field of view, so the positions of a real set are clustered.
_GLITCH_SPREAD_FACTOR = 50.0
_GLITCH_MIN_DISTANCE_M = 1.0


def _glitched_positions(t_wt: np.ndarray) -> list[tuple[int, str]]:
    """Rows of ``t_wt`` (V, 3), metres, that are glitches, with a reason each.

    A single absurd pose (a 1 km or 1e300 m jump of a tracker) otherwise ruins
    the closed-form start for every view; dropping it at the door keeps the rest.
    """
    if len(t_wt) < 4:
        return []
    with np.errstate(over="ignore", invalid="ignore"):
        distance = np.linalg.norm(t_wt - np.median(t_wt, axis=0), axis=1)
    spread = float(np.median(distance))
    limit = max(_GLITCH_SPREAD_FACTOR * spread, _GLITCH_MIN_DISTANCE_M)
    return [
        (int(v), f"tracked position {distance[v]:.3g} m from the median of the others (a tracker glitch?)")
        for v in np.nonzero(~(distance <= limit))[0]
    ]


def _pose_faults_seen(R_wt: np.ndarray, t_wt: np.ndarray) -> list[str]:
    """Faults visible in the tracked poses ``T_world_tracked`` alone (R (V, 3, 3),
    t (V, 3)): identity poses of a tracker that lost tracking, repeated poses of a
    stalled one, millimetres. Each a clause; empty if none."""
    seen = []
    identity = np.all(np.abs(R_wt - np.eye(3)) < 1e-12, axis=(1, 2)) & np.all(np.abs(t_wt) < 1e-12, axis=1)
    if identity.any() and not identity.all():
        views = np.nonzero(identity)[0]
        listed = ", ".join(str(v) for v in views[:8]) + (", ..." if len(views) > 8 else "")
        seen.append(
            f"{len(views)} of {len(R_wt)} tracked poses are exactly the identity (views {listed}): trackers "
            "report that when tracking is lost; drop those views"
        )
    if len(R_wt) > 2:
        same = np.all(np.abs(np.diff(R_wt, axis=0)) < 1e-12, axis=(1, 2)) & np.all(
            np.abs(np.diff(t_wt, axis=0)) < 1e-12, axis=1
        )
        if same.any() and not same.all() and not identity[1:][same].all():
            seen.append(f"{int(same.sum())} tracked poses repeat the previous one exactly (a stalled tracker?)")
    distance = float(np.median(np.linalg.norm(t_wt, axis=1)))
    if distance > _IMPLAUSIBLE_TRACKED_DISTANCE_M:
        seen.append(
            f"the tracked translations have a median length of {distance:.4g} m: if they are millimetres, "
            "divide them by 1000"
        )
    return seen


#: The pose faults that only the images can tell apart (appended to every pose failure).
_POSE_MISMATCH_CAUSES = (
    "the poses do not belong to the images: a clock offset between the tracker and the camera "
    "(poses lag or lead the images; check the clock sync), inverted poses (tracked -> world instead of "
    "world -> tracked), the wrong camera mount (camera_on_tracked), or a missing target offset "
    "(estimate_target_offset)"
)


def _pose_fault_hint(seen: list[str]) -> str:
    """Sentence (leading space) naming the likely causes of a known-pose failure:
    the faults ``seen`` in the poses (:func:`_pose_faults_seen`), then the others."""
    return " Likely cause: " + "; ".join(seen + [("otherwise " if seen else "") + _POSE_MISMATCH_CAUSES]) + "."


# --------------------------------------------------------------------------- input checks


def _check_image_size(image_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
        ok = w > 0 and h > 0 and all(float(v) == int(v) for v in image_size)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InvalidInputError(f"image_size must be (width, height) in pixels, got {image_size!r}")
    return w, h


def _check_views(object_points, image_points) -> list[tuple[np.ndarray, np.ndarray]]:
    """Validate the per-view lists; object points (N, 2) are taken as z = 0."""
    if isinstance(object_points, np.ndarray) and object_points.ndim == 2:
        raise InvalidInputError("object_points must be a list with one (N, 3) array per view")
    try:
        n_obj, n_img = len(object_points), len(image_points)
    except TypeError:
        raise InvalidInputError("object_points and image_points must be lists of per-view arrays") from None
    if n_obj != n_img:
        raise InvalidInputError(
            f"object_points has {n_obj} views but image_points has {n_img}; pass one array per view in each"
        )
    views = []
    for i, (obj, img) in enumerate(zip(object_points, image_points)):
        obj = np.asarray(obj, dtype=float)
        img = np.asarray(img, dtype=float)
        # OpenCV's (N, 1, 2) / (N, 1, 3) layouts
        if obj.ndim == 3 and obj.shape[1] == 1:
            obj = obj[:, 0]
        if img.ndim == 3 and img.shape[1] == 1:
            img = img[:, 0]
        if obj.ndim != 2 or obj.shape[1] not in (2, 3):
            raise InvalidInputError(f"object_points[{i}] must have shape (N, 3), got {obj.shape}")
        if obj.shape[1] == 2:
            obj = np.column_stack([obj, np.zeros(len(obj))])
        if img.ndim != 2 or img.shape[1] != 2:
            raise InvalidInputError(f"image_points[{i}] must have shape (N, 2), got {img.shape}")
        if len(obj) != len(img):
            raise InvalidInputError(f"object_points[{i}] has {len(obj)} points but image_points[{i}] has {len(img)}")
        if not np.all(np.isfinite(obj)):
            raise InvalidInputError(f"object_points[{i}] contains NaN or infinite values")
        if not np.all(np.isfinite(img)):
            raise InvalidInputError(f"image_points[{i}] contains NaN or infinite values; drop those corners")
        views.append((obj, img))
    if not views:
        raise InsufficientDataError("no views given; collect views of the target first")
    return views


def _check_transforms(transforms, n_views: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """List of (4, 4) rigid transforms -> R (V, 3, 3), t (V, 3)."""
    try:
        n = len(transforms)
    except TypeError:
        raise InvalidInputError(f"{name} must be a list of (4, 4) transforms, one per view") from None
    if n != n_views:
        raise InvalidInputError(f"{name} has {n} poses but there are {n_views} views; pass one per view")
    Rs, ts = [], []
    for i, T in enumerate(transforms):
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise InvalidInputError(f"{name}[{i}] must have shape (4, 4), got {T.shape}")
        if not np.all(np.isfinite(T)):
            raise InvalidInputError(f"{name}[{i}] contains NaN or infinite values")
        R = T[:3, :3]
        if (
            np.abs(R.T @ R - np.eye(3)).max() > 1e-6
            or np.linalg.det(R) <= 0
            or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-12
        ):
            raise InvalidInputError(
                f"{name}[{i}] is not a rigid transform (orthonormal rotation, bottom row [0, 0, 0, 1])"
            )
        Rs.append(R)
        ts.append(T[:3, 3])
    return np.array(Rs).reshape(-1, 3, 3), np.array(ts).reshape(-1, 3)


def _check_single_transform(T, name: str) -> np.ndarray:
    R, t = _check_transforms([T], 1, name)
    return make_transform(R[0], t[0])


def _parse_fix(fix, model: str, estimate_skew: bool) -> tuple[frozenset[str], bool]:
    """``fix`` -> (fixed parameter names, tie aspect ratio); see the module docstring."""
    if model not in DISTORTION_COEFFICIENTS:
        raise ConfigurationError(f"unknown model {model!r}; use one of {sorted(DISTORTION_COEFFICIENTS)}")
    if fix is None:
        fix = ()
    if isinstance(fix, str):
        fix = [fix]
    items: list[str] = []
    for entry in fix:
        if not isinstance(entry, str):
            raise ConfigurationError(f"fix entries must be parameter names (str), got {entry!r}")
        items.extend(s.strip() for s in entry.split(",") if s.strip())
    coefficient_names = DISTORTION_COEFFICIENTS[model]
    valid = set(INTRINSIC_NAMES) | set(coefficient_names)
    fixed: set[str] = set()
    tie_aspect = False
    invalid = []
    for item in items:
        if item == "aspect":
            tie_aspect = True
        elif item == "distortion":
            fixed.update(coefficient_names)
        elif item in FIX_GROUPS:
            members = FIX_GROUPS[item]
            if not set(members) <= valid:
                invalid.append(item)
            fixed.update(members)
        elif item in valid:
            fixed.add(item)
        else:
            invalid.append(item)
    if invalid:
        raise ConfigurationError(
            f"cannot fix {invalid} for the {model!r} model; valid names are "
            f"{sorted(valid)} and the groups {sorted(FIX_GROUPS)}, 'distortion', 'aspect'"
        )
    if estimate_skew and "skew" in fixed:
        raise ConfigurationError("'skew' is listed in fix but estimate_skew=True; choose one")
    if not estimate_skew:
        fixed.add("skew")
    return frozenset(fixed), tie_aspect


def check_fix(fix, model: str = "plumb_bob", estimate_skew: bool = False) -> frozenset[str]:
    """The parameter names ``fix`` holds for ``model`` (module docstring), checked
    as the solvers check it, so a caller can refuse a bad ``fix`` before collecting data.

    Raises
    ------
    ConfigurationError
        Unknown model, or names that are not parameters of it (the message lists the valid ones).
    """
    fixed, tie_aspect = _parse_fix(fix, model, estimate_skew)
    return fixed | ({"aspect"} if tie_aspect else set())


def _solve_options(robust_loss, robust_scale_px, outlier_threshold_px, outlier_k_sigma, max_iterations, ftol) -> dict:
    """Check the solver options both calibrations share; return them as keywords.

    The dict holds the arguments as given (``robust_loss, robust_scale_px,
    outlier_threshold_px, outlier_k_sigma, max_iterations, ftol``): the keywords
    of :func:`_solve_with_outliers` and of :func:`calibrate_planar`.
    """
    check_loss(robust_loss, robust_scale_px)
    if outlier_threshold_px is not None and not (np.isfinite(outlier_threshold_px) and outlier_threshold_px > 0):
        raise ConfigurationError(f"outlier_threshold_px must be positive, got {outlier_threshold_px!r}")
    if outlier_k_sigma is not None and not (np.isfinite(outlier_k_sigma) and outlier_k_sigma > 0):
        raise ConfigurationError(f"outlier_k_sigma must be positive, got {outlier_k_sigma!r}")
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ConfigurationError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    return {
        "robust_loss": robust_loss,
        "robust_scale_px": robust_scale_px,
        "outlier_threshold_px": outlier_threshold_px,
        "outlier_k_sigma": outlier_k_sigma,
        "max_iterations": max_iterations,
        "ftol": ftol,
    }


def _check_initial(initial_intrinsics, initial_distortion, model):
    if initial_intrinsics is not None and not isinstance(initial_intrinsics, Intrinsics):
        initial_intrinsics = (
            Intrinsics.from_K(initial_intrinsics)
            if np.shape(initial_intrinsics) == (3, 3)
            else Intrinsics.from_array(initial_intrinsics)
        )
    if initial_distortion is not None:
        if not isinstance(initial_distortion, Distortion):
            initial_distortion = Distortion(model, tuple(np.ravel(initial_distortion)))
        if initial_distortion.model != model:
            raise ConfigurationError(f"initial_distortion is {initial_distortion.model!r} but model is {model!r}")
    return initial_intrinsics, initial_distortion


# --------------------------------------------------------------------------- packing


def _pack(views: list[tuple[np.ndarray, np.ndarray]]):
    """Pad per-view arrays to (V, N_max, ...) with a mask; padding repeats point 0."""
    counts = np.array([len(obj) for obj, _ in views])
    N = int(counts.max())
    V = len(views)
    if np.all(counts == N):
        obj = np.stack([o for o, _ in views])
        img = np.stack([i for _, i in views])
        return obj, img, np.ones((V, N), dtype=bool)
    obj = np.empty((V, N, 3))
    img = np.empty((V, N, 2))
    mask = np.zeros((V, N), dtype=bool)
    for v, (o, i) in enumerate(views):
        n = len(o)
        obj[v, :n], img[v, :n] = o, i
        if n:
            obj[v, n:], img[v, n:] = o[0], i[0]
        else:  # an empty view: any finite filler, it is masked out
            obj[v], img[v] = 0.0, 0.0
        mask[v, :n] = True
    return obj, img, mask


def _screen_planar_views(obj: np.ndarray, mask: np.ndarray):
    """Views a pose can be computed from, on packed arrays; returns (kept rows, rejected).

    A view needs 4 or more points that are not collinear (the 2x2 scatter matrix
    of its target coordinates must be non-singular; closed-form eigenvalues).
    """
    counts = mask.sum(axis=1)
    w = mask / np.maximum(counts, 1)[:, None]
    xy = obj[..., :2]
    centred = xy - np.einsum("vn,vnk->vk", w, xy)[:, None, :]
    c = np.einsum("vn,vni,vnj->vij", w, centred, centred)  # (V, 2, 2)
    half_trace = 0.5 * (c[:, 0, 0] + c[:, 1, 1])
    root = np.sqrt(np.maximum(half_trace**2 - (c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] ** 2), 0.0))
    collinear = half_trace - root <= 1e-12 * (half_trace + root)
    kept, rejected = [], []
    for v in range(len(counts)):
        if counts[v] < 4:
            rejected.append((v, f"only {int(counts[v])} points (a pose needs 4 or more)"))
        elif collinear[v]:
            rejected.append((v, "its points are collinear (a pose needs points spanning an area)"))
        else:
            kept.append(v)
    return kept, rejected


def _check_residual_count(mask: np.ndarray, n_unknown: int) -> None:
    """Raise unless the observed points (``mask`` (V, N) true) give more residuals than unknowns."""
    n_points = int(mask.sum())
    if 2 * n_points <= n_unknown:
        raise InsufficientDataError(
            f"{n_points} points give {2 * n_points} residuals for {n_unknown} unknowns; "
            "add views or detect more of the target"
        )


def _check_planar_target(views, mode_name: str):
    scale = max((np.abs(obj[:, :2]).max() for obj, _ in views if len(obj)), default=0.0) or 1.0
    for i, (obj, _) in enumerate(views):
        if len(obj) and np.abs(obj[:, 2]).max() > 1e-6 * scale:
            raise InvalidInputError(
                f"object_points[{i}] has z != 0: {mode_name} needs a planar target described in its "
                "own frame with z = 0 (as targets.Chessboard().object_points)"
            )


# --------------------------------------------------------------------------- camera init


def _default_principal_point(image_size):
    return (image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0


def _camera_vector(
    intrinsics: Intrinsics,
    fixed: frozenset[str],
    tie_aspect: bool,
    initial_intrinsics: Intrinsics | None,
    initial_distortion: Distortion | None,
    model: str,
    image_size,
):
    """Full camera vector with fixed entries set, and the parameterisation."""
    values = dict(zip(INTRINSIC_NAMES, intrinsics.as_array()))
    if ("fx" in fixed or "fy" in fixed) and initial_intrinsics is None:
        raise ConfigurationError("fixing fx or fy needs initial_intrinsics to give their values")
    cx0, cy0 = _default_principal_point(image_size)
    for name in fixed & set(INTRINSIC_NAMES):
        if initial_intrinsics is not None:
            values[name] = getattr(initial_intrinsics, name)
        else:
            values[name] = {"cx": cx0, "cy": cy0, "skew": 0.0}[name]
    aspect = None
    if tie_aspect:
        aspect = initial_intrinsics.fy / initial_intrinsics.fx if initial_intrinsics is not None else 1.0
        if "fx" in fixed or "fy" in fixed:
            fixed = fixed | {"fx", "fy"}
            values["fy"] = values["fx"] * aspect
            aspect = None
        else:
            f = 0.5 * (values["fx"] + values["fy"] / aspect)
            values["fx"], values["fy"] = f, f * aspect
    coeffs = (
        initial_distortion.as_array()
        if initial_distortion is not None
        else np.zeros(len(DISTORTION_COEFFICIENTS[model]))
    )
    camera = np.concatenate([[values[n] for n in INTRINSIC_NAMES], coeffs])
    param = bundle.CameraParameterization.build(model, fixed, aspect)
    return camera, param


# --------------------------------------------------------------------------- solving


@dataclass(frozen=True)
class CalibrationProblem:
    """Inputs and solution of a calibration, kept on the result.

    ``bundle`` (a :class:`bundle.PlanarBundle` or :class:`bundle.ChainBundle`)
    holds the observations and the final inlier mask; ``solution`` the state,
    residuals and undamped normal equations at the optimum; ``view_indices`` maps
    bundle rows to input views; ``robust_loss`` / ``robust_scale_px`` the loss;
    ``pixel_noise_px`` the pixel noise the result's covariance uses when it is not
    the plain residual estimate (noisy tracked poses: the variance-component
    estimate). :meth:`information` rebuilds the marginal information matrix so
    the uncertainty can be recomputed for any assumed noise.
    ``pose_noise_prior`` marks estimated ("auto") pose sigmas, over whose
    posterior the covariance is integrated (:func:`uncertainty.pose_noise_posterior`).
    """

    bundle: Any
    solution: bundle.BundleSolution
    view_indices: tuple[int, ...]
    robust_loss: str | None
    robust_scale_px: float
    pixel_noise_px: float | None = None
    pose_noise_prior: PoseNoisePrior | None = None

    def information(self) -> np.ndarray:
        """``J^T W J`` (+ the pose prior) of the shared parameters with the view
        blocks marginalised (pixels^-2 units)."""
        S, _ = bundle.marginal_information(self.solution.normal_equations)
        return S

    def uncertainty(self, observed_pixel_noise_px: float | None = None) -> Uncertainty:
        """Covariances again, for an assumed noise (default: the result's)."""
        if observed_pixel_noise_px is None:
            observed_pixel_noise_px = self.pixel_noise_px
        return estimate_uncertainty(self.bundle, self.solution, observed_pixel_noise_px, self.pose_noise_prior)


@dataclass(frozen=True)
class _SolveOutcome:
    """What :func:`_solve_with_outliers` (and :func:`_solve_pose_noise`) found.

    ``problem`` is the bundle restricted to the surviving views and inlier mask,
    ``solution`` its :class:`bundle.BundleSolution`; ``view_indices`` maps its
    rows to input views; ``outliers`` lists ``(view, point, residual_px)``,
    ``views_rejected`` ``(view, reason)``; ``iterations`` counts every solve's.
    """

    problem: Any
    solution: bundle.BundleSolution
    view_indices: list
    outliers: list
    views_rejected: list
    iterations: int


def _solve_with_outliers(
    problem,
    state,
    view_indices: list[int],
    *,
    robust_loss,
    robust_scale_px,
    outlier_threshold_px,
    outlier_k_sigma,
    max_iterations,
    ftol,
    min_points_per_view: int,
    min_views: int = 1,
    initial_damping: float = 1e-4,
    failure_hint: str = "",
):
    """Bundle adjustment with iterative outlier rejection.

    Each round rejects the points whose residual exceeds the threshold
    (``outlier_threshold_px``, or ``outlier_k_sigma`` times a robust noise
    estimate), but only those above half the worst residual, so points
    dragged by a gross outlier are not discarded with it. A view left with
    fewer than ``min_points_per_view`` points or half its points is dropped.
    ``failure_hint`` ends the message of a diverged solve (the likely cause).
    """
    outliers: list[tuple[int, int, float]] = []
    views_rejected: list[tuple[int, str]] = []
    original_counts = problem.mask.sum(axis=1)
    total_iterations = 0
    for _ in range(_MAX_OUTLIER_ROUNDS):
        sol = bundle.solve(
            problem,
            state,
            loss=robust_loss,
            loss_scale=robust_scale_px,
            max_iterations=max_iterations,
            ftol=ftol,
            initial_damping=initial_damping,
        )
        total_iterations += sol.iterations
        if not math.isfinite(sol.cost):
            raise ConvergenceError(_INITIAL_ESTIMATE_UNUSABLE + failure_hint)
        state = sol.state
        if outlier_threshold_px is None and outlier_k_sigma is None:
            break
        mask = problem.mask
        e = np.where(mask, np.linalg.norm(sol.residuals, axis=2), 0.0)
        if outlier_threshold_px is not None:
            threshold = outlier_threshold_px
        else:
            # Rayleigh: the median 2-D residual norm is sigma * sqrt(2 ln 2)
            sigma = np.median(e[mask]) / math.sqrt(2.0 * math.log(2.0))
            threshold = outlier_k_sigma * sigma
        worst = e.max()
        bad = mask & (e > threshold) & (e >= 0.5 * worst)
        if not bad.any():
            break
        for v, n in zip(*np.nonzero(bad)):
            outliers.append((view_indices[v], int(n), float(e[v, n])))
        new_mask = mask & ~bad
        remaining = new_mask.sum(axis=1)
        drop = (remaining < min_points_per_view) | (remaining < 0.5 * original_counts)
        if drop.any():
            keep = np.nonzero(~drop)[0]
            for v in np.nonzero(drop)[0]:
                views_rejected.append(
                    (
                        view_indices[v],
                        f"{int(original_counts[v] - remaining[v])} of {int(original_counts[v])} points were outliers",
                    )
                )
            if len(keep) < min_views:
                raise InsufficientDataError(
                    f"outlier rejection left {len(keep)} usable views, fewer than the {min_views} needed; "
                    "check the detections (mismatched corners?) or relax outlier_threshold_px / outlier_k_sigma"
                )
            problem, state = _select_views(problem, state, keep, new_mask)
            original_counts = original_counts[keep]
            view_indices = [view_indices[k] for k in keep]
        else:
            problem = problem.with_mask(new_mask)
    else:
        # rounds exhausted right after a rejection: solve the final inlier set
        sol = bundle.solve(
            problem,
            state,
            loss=robust_loss,
            loss_scale=robust_scale_px,
            max_iterations=max_iterations,
            ftol=ftol,
            initial_damping=initial_damping,
        )
        total_iterations += sol.iterations
    return _SolveOutcome(problem, sol, view_indices, outliers, views_rejected, total_iterations)


def _select_views(problem, state, keep, mask):
    """Problem and state restricted to the views ``keep`` (rows of the arrays)."""
    fields = {"object_points": problem.object_points[keep], "observed": problem.observed[keep], "mask": mask[keep]}
    if problem.warp_basis is not None:
        fields["warp_basis"] = problem.warp_basis[keep]
    if isinstance(problem, bundle.ChainBundle):
        fields.update(R_X=problem.R_X[keep], t_X=problem.t_X[keep])
        if state.delta is not None:
            state = replace(state, delta=state.delta[keep])
        return replace(problem, **fields), state
    state = bundle.PlanarState(state.camera, state.warp, state.R_camera_target[keep], state.t_camera_target[keep])
    return replace(problem, **fields), state


def _residual_tables(problem, sol, view_indices):
    mask = problem.mask
    v_idx, n_idx = np.nonzero(mask)
    residuals = sol.residuals[v_idx, n_idx]
    counts = mask.sum(axis=1)
    sq = np.where(mask, np.einsum("vnk,vnk->vn", sol.residuals, sol.residuals), 0.0)
    per_view = np.sqrt(sq.sum(axis=1) / np.maximum(counts, 1))
    rms = math.sqrt(sq.sum() / max(counts.sum(), 1))
    return residuals, np.asarray(view_indices)[v_idx], n_idx, per_view, rms


#: Relative eigenvalue of the Jacobi-scaled information below which a direction
#: is not determined by the data, and the share of a parameter in such a
#: direction that makes it undetermined.
_NULL_EIGENVALUE = 1e-12
_NULL_SHARE = 1e-2


def _undetermined_parameters(ne: bundle.NormalEquations, names) -> tuple[str, ...]:
    """Names of the shared parameters in the null space of the marginal information."""
    S, _ = bundle.marginal_information(ne)
    d = np.sqrt(np.maximum(np.diag(S), 0.0))
    scale = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    values, vectors = np.linalg.eigh(S * np.outer(scale, scale))
    null = vectors[:, values <= _NULL_EIGENVALUE * max(float(values.max(initial=0.0)), 1e-300)]
    involved = (d == 0) | (np.abs(null) > _NULL_SHARE).any(axis=1)
    return tuple(name for name, flag in zip(names, involved) if flag)


def _median_target_depth_m(problem, T_camera_target) -> float:
    """Median depth (metres, camera z) of the target's centre over the views: the
    distance the projection uncertainty is stated at."""
    points = problem.object_points[problem.mask]
    centre = np.append(points.mean(axis=0), 1.0) if len(points) else np.array([0.0, 0.0, 0.0, 1.0])
    depths = [float((np.asarray(T) @ centre)[2]) for T in T_camera_target]
    depth = float(np.median(depths)) if depths else 1.0
    return depth if math.isfinite(depth) and depth > 0 else 1.0


def _check_solution(camera: np.ndarray, failure_hint: str = ""):
    if not np.all(np.isfinite(camera)) or camera[0] <= 0 or camera[1] <= 0:
        raise ConvergenceError(
            f"the solve diverged to an invalid camera (fx={camera[0]:.4g}, fy={camera[1]:.4g}); "
            "check the point correspondences, or pass initial_intrinsics close to the truth" + failure_hint
        )


def _build_result(
    mode: str,
    solved: _SolveOutcome,
    options: dict,
    *,
    image_size,
    views_rejected: list,
    transforms: dict,
    T_camera_target,
    extra_message="",
    pixel_noise_px=None,
    pose_fields: dict | None = None,
    failure_hint: str = "",
    cross_validate: bool = True,
):
    """The :class:`CalibrationResult` of a finished solve.

    With ``cross_validate`` (the public entry points' default) it also carries the
    jackknife std, the model-error diagnostics and their advice
    (:mod:`residual_diagnostics`) and the projection uncertainty over the image
    (:mod:`projection_uncertainty`); without it (internal solves whose poses alone
    are used) none of the three.

    ``options`` are the :func:`_solve_options` the solve ran with (for the loss);
    ``views_rejected`` those screened out before it (the solve's own rejections
    are appended); ``transforms`` the mode's named 4x4 results.
    """
    problem, sol, view_indices = solved.problem, solved.solution, solved.view_indices
    outliers, iterations = solved.outliers, solved.iterations
    views_rejected = views_rejected + solved.views_rejected
    robust_loss, robust_scale_px = options["robust_loss"], options["robust_scale_px"]
    shared_names = problem.shared_names
    state = sol.state
    _check_solution(state.camera, failure_hint)
    intrinsics, distortion = problem.camera.split(state.camera)
    pose_noise_prior = _pose_noise_prior(pose_fields, pixel_noise_px)
    unc = estimate_uncertainty(problem, sol, pixel_noise_px, pose_noise_prior)
    cov = unc.covariance
    std = {name: float(math.sqrt(max(cov[i, i], 0.0))) for i, name in enumerate(shared_names)}
    undetermined = _undetermined_parameters(sol.normal_equations, shared_names) if unc.singular else ()
    for name in undetermined:
        std[name] = math.inf  # not 0: the data say nothing about it
    if cross_validate:
        cv = jackknife(problem, sol, loss=robust_loss, loss_scale=robust_scale_px, ftol=options["ftol"])
    else:
        cv = CrossValidation({}, 0, len(view_indices), reason="not computed (cross_validate=False)")
    std_cv = dict(cv.std)
    for name in undetermined:
        if name in std_cv:
            std_cv[name] = math.inf
    pose_std: dict = {}
    if unc.pose_covariance is not None:
        rot = np.sqrt(np.maximum(np.trace(unc.pose_covariance[:, :3, :3], axis1=1, axis2=2), 0.0))
        trans = np.sqrt(np.maximum(np.trace(unc.pose_covariance[:, 3:, 3:], axis1=1, axis2=2), 0.0))
        pose_std = {
            "rotation_rad": rot.tolist(),
            "translation_m": trans.tolist(),
            "rotation_rad_median": float(np.median(rot)),
            "translation_m_median": float(np.median(trans)),
        }
    note = ""
    if unc.singular:
        note = (
            f" {', '.join(undetermined) or 'Some parameters'} not determined by the data (singular information "
            "matrix): their std is reported as inf; fix them or add views that constrain them."
        )
    if unc.posterior is not None and pose_fields is not None:
        pose_fields, posterior_note = _with_posterior_summary(pose_fields, unc, len(view_indices))
        extra_message += posterior_note
    residuals, res_view, res_point, per_view, rms = _residual_tables(problem, sol, view_indices)
    diagnostics: dict = {}
    grid: dict = {}
    if cross_validate and math.isfinite(unc.sigma_px) and unc.sigma_px > 0:
        diagnostics = diagnose_solution(
            problem,
            sol,
            sigma_px=unc.sigma_px,
            image_size=image_size,
            principal_point=(intrinsics.cx, intrinsics.cy),
            loss=robust_loss,
            loss_scale=robust_scale_px,
            ftol=options["ftol"],
        )
        if diagnostics["advice"]:
            extra_message += " Model check: " + "; ".join(diagnostics["advice"]) + "."
        grid = projection_uncertainty_grid(
            intrinsics,
            distortion,
            problem,
            sol,
            unc.sigma_px**2,
            image_size,
            _median_target_depth_m(problem, T_camera_target),
        )
    converged = sol.status in ("cost", "gradient", "step")
    message = f"{_STATUS_TEXT.get(sol.status, sol.status)} after {iterations} iterations; RMS {rms:.4f} px"
    if outliers:
        message += f"; {len(outliers)} outlier points rejected"
    if views_rejected:
        message += f"; {len(views_rejected)} views rejected"
    message += "." + note + extra_message
    return CalibrationResult(
        intrinsics=intrinsics,
        distortion=distortion,
        image_size=image_size,
        mode=mode,
        rms_px=rms,
        per_view_rms_px=per_view,
        residuals=residuals,
        residual_view=res_view,
        residual_point=res_point,
        parameter_names=tuple(shared_names),
        covariance=cov,
        std=std,
        std_cross_validation=std_cv,
        cross_validation=cv.to_dict(),
        std_undetermined=tuple(undetermined),
        model_diagnostics=diagnostics,
        projection_uncertainty=grid,
        pose_std=pose_std,
        sigma_px=unc.sigma_px,
        n_points=unc.n_points,
        n_parameters=unc.n_parameters,
        degrees_of_freedom=unc.degrees_of_freedom,
        T_camera_target=T_camera_target,
        board_warp=state.warp.copy() if problem.warp_basis is not None else None,
        iterations=iterations,
        status=sol.status,
        success=converged,
        message=message,
        views_used=tuple(int(v) for v in view_indices),
        views_rejected=tuple(views_rejected),
        outliers=tuple(outliers),
        robust_loss=robust_loss,
        robust_scale_px=robust_scale_px if robust_loss is not None else None,
        problem=CalibrationProblem(
            problem, sol, tuple(view_indices), robust_loss, robust_scale_px, pixel_noise_px, pose_noise_prior
        ),
        **transforms,
        **(pose_fields or {}),
    )


# --------------------------------------------------------------------------- planar


def _initial_planar(
    obj, img, mask, image_size, param_fixed, tie_aspect, estimate_skew, initial_intrinsics, initial_distortion, model
):
    """Intrinsics, camera vector, parameterisation and poses to start the bundle adjustment."""
    V = len(obj)
    H = estimate_homographies(obj[..., :2], img, mask)
    if initial_intrinsics is None:
        focal_free = not {"fx", "fy"} <= param_fixed
        if focal_free:
            eps = view_foreshortening(H, obj[..., :2], mask)
            if eps.max() < MIN_FORESHORTENING:
                raise DegenerateGeometryError(
                    "every view shows the board (nearly) fronto-parallel, so the focal length cannot be "
                    f"determined (largest depth variation across the board {eps.max():.1%}); tilt the board "
                    "by at least 20 degrees about different axes in several views"
                )
        pp_fixed = {"cx", "cy"} <= param_fixed
        zs = zhang_solve(H, image_size, fix_skew=not estimate_skew, fix_principal_point=pp_fixed or V < 2)
        intrinsics = zs.intrinsics
    else:
        intrinsics = initial_intrinsics
    camera, param = _camera_vector(
        intrinsics, param_fixed, tie_aspect, initial_intrinsics, initial_distortion, model, image_size
    )
    intr0, dist0 = param.split(camera)
    if initial_distortion is not None and np.any(dist0.as_array() != 0):
        # poses from homographies of the undistorted, normalised points
        flat = undistort_points(img.reshape(-1, 2), intr0, dist0).reshape(img.shape)
        good = mask & np.all(np.isfinite(flat), axis=2)
        flat = np.where(good[..., None], flat, 0.0)
        Hn = estimate_homographies(obj[..., :2], flat, good, refine_iterations=1)
        R, t = poses_from_homographies(Hn, np.eye(3))
    else:
        R, t = poses_from_homographies(H, intr0.K)
    return camera, param, R, t


def _check_orientations(R: np.ndarray, param: bundle.CameraParameterization):
    """Raise if all board normals are parallel while the principal point is free."""
    if not ({"cx", "cy"} & set(param.free_names)) or len(R) < 2:
        return
    normals = R[:, :, 2]
    mean = normals.sum(axis=0)
    mean /= np.linalg.norm(mean)
    # O(V) stand-in for the largest pairwise angle (which lies between this
    # largest deviation from the mean and twice it)
    if np.arccos(np.clip(normals @ mean, -1.0, 1.0)).max() < _PARALLEL_VIEWS_RAD:
        raise DegenerateGeometryError(
            "the board has the same orientation in every view (only translated), so the principal "
            "point cannot be determined; rotate the board by at least 20 degrees about different axes "
            "between views, or fix='principal_point'"
        )


def calibrate_planar(
    object_points,
    image_points,
    image_size,
    model: str = "plumb_bob",
    fix=(),
    *,
    estimate_skew: bool = False,
    robust_loss: str | None = None,
    robust_scale_px: float = 1.0,
    outlier_threshold_px: float | None = None,
    outlier_k_sigma: float | None = None,
    estimate_board_warp: bool = False,
    max_iterations: int = 100,
    ftol: float = 1e-10,
    initial_intrinsics: Intrinsics | None = None,
    initial_distortion: Distortion | None = None,
    cross_validate: bool = True,
) -> CalibrationResult:
    """Calibrate a camera from views of a planar target at unknown poses.

    Zhang's closed form (:mod:`camcal_ros.core.zhang`) and per-view homography
    poses initialise a sparse Levenberg-Marquardt bundle adjustment
    (:mod:`camcal_ros.core.bundle`) over the intrinsics, distortion, every view's
    ``T_camera_target`` and, optionally, the board warp.

    Parameters
    ----------
    object_points : list of (N_i, 3) arrays
        Target points of each view in the target frame (metres, ``z = 0``).
    image_points : list of (N_i, 2) arrays
        Their pixels, ``(0, 0)`` the centre of the top-left pixel.
    image_size : (width, height)
    model : str
        ``"plumb_bob"``, ``"rational_polynomial"``, ``"equidistant"`` or ``"none"``.
    fix : str or sequence of str
        Parameters held at their initial values (module docstring).
    estimate_skew : bool
        Free the skew (fixed at 0 by default).
    robust_loss : None, "huber" or "cauchy"
        Per-point robust loss with scale ``robust_scale_px`` (pixels).
    outlier_threshold_px : float, optional
        Reject corners whose residual exceeds this, iteratively (reported in
        ``outliers``).
    outlier_k_sigma : float, optional
        Or reject beyond ``k`` times the robustly estimated noise (sigma from the
        median residual); ``k = 4`` flags 0.03 % of Gaussian inliers.
    estimate_board_warp : bool
        Estimate mrcal's 2-parameter board flex (``board_warp``, metres).
    max_iterations : int
        Levenberg-Marquardt iterations per solve.
    ftol : float
        Stop when an iteration lowers the cost by less than this fraction.
    initial_intrinsics, initial_distortion : optional
        Start values (replacing Zhang's) and the values of fixed parameters.
    cross_validate : bool
        Compute ``std_cross_validation`` (the grouped leave-views-out jackknife,
        :mod:`camcal_ros.core.cross_validation`: up to 20 warm-started re-solves).

    Returns
    -------
    CalibrationResult
        ``mode == "planar"``.

    Raises
    ------
    InvalidInputError
        Mismatched or non-finite inputs (the view index is named), non-planar target.
    InsufficientDataError
        Too few usable views for the free intrinsics, or fewer residuals than unknowns.
    DegenerateGeometryError
        All views fronto-parallel (focal free) or parallel (principal point free).
    ConfigurationError
        Unknown model, ``fix`` names not of the model, bad options.
    ConvergenceError
        The solve diverged (points behind the camera, invalid focal length).
    """
    image_size = _check_image_size(image_size)
    views = _check_views(object_points, image_points)
    fixed, tie_aspect = _parse_fix(fix, model, estimate_skew)
    options = _solve_options(robust_loss, robust_scale_px, outlier_threshold_px, outlier_k_sigma, max_iterations, ftol)
    initial_intrinsics, initial_distortion = _check_initial(initial_intrinsics, initial_distortion, model)
    _check_planar_target(views, "calibrate_planar")
    obj, img, mask = _pack(views)
    kept, views_rejected = _screen_planar_views(obj, mask)
    # free intrinsic unknowns -> differently oriented views needed (Zhang: 2 constraints each)
    n_intr = sum(1 for n in ("fx", "fy", "cx", "cy", "skew") if n not in fixed) - (
        1 if tie_aspect and not {"fx", "fy"} & fixed else 0
    )
    required = max(1, math.ceil(n_intr / 2))
    if len(kept) < required:
        raise InsufficientDataError(
            f"calibrate_planar with {n_intr} free intrinsics needs at least {required} usable views "
            f"of the target in different orientations, got {len(kept)}"
            + (f" ({len(views_rejected)} rejected: {views_rejected[0][1]})" if views_rejected else "")
            + "; add views, or fix more parameters (e.g. fix='principal_point')"
        )
    if len(kept) < len(views):
        obj, img, mask = _pack([views[i] for i in kept])
    camera, param, R, t = _initial_planar(
        obj,
        img,
        mask,
        image_size,
        fixed,
        tie_aspect,
        estimate_skew,
        initial_intrinsics,
        initial_distortion,
        model,
    )
    _check_orientations(R, param)
    warp_basis = bundle.warp_basis(obj, mask) if estimate_board_warp else None
    problem = bundle.PlanarBundle(obj, img, mask, param, warp_basis)
    _check_residual_count(mask, problem.n_shared + 6 * len(kept))
    state = bundle.PlanarState(camera, np.zeros(2), R, t)
    solved = _solve_with_outliers(problem, state, list(kept), min_points_per_view=4, min_views=required, **options)
    final = solved.solution.state
    T_camera_target = list(make_transform(final.R_camera_target, final.t_camera_target))
    return _build_result(
        "planar",
        solved,
        options,
        image_size=image_size,
        views_rejected=views_rejected,
        transforms={},
        T_camera_target=T_camera_target,
        cross_validate=cross_validate,
    )


# --------------------------------------------------------------------------- known poses


def _dlt_initial(world_points: np.ndarray, image_points: np.ndarray):
    """K, R_camera_world, t from a DLT on the union of points (seed 1.3.2).

    The projection matrix comes from the Hartley-normalised DLT system (seed eqs.
    1.99-1.100) solved through its 12x12 normal matrix: the same estimate as
    :func:`camcal_ros.core.dlt.estimate_projection_matrix`, whose full SVD of the
    (2n, 12) system costs O(n^2) (50-300 ms for a few hundred points under a
    multithreaded LAPACK here); thousands of points are normal in this mode. The
    decomposition is the seed's (1.101-1.115).
    """
    from .dlt import decompose_projection_matrix

    centred = world_points - world_points.mean(axis=0)
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(centred.T @ centred), 0.0))
    if spread[0] <= 1e-3 * spread[2]:
        raise DegenerateGeometryError(
            "the target points, mapped through the known poses, are (nearly) coplanar - e.g. all poses "
            "identical or moving only within the board plane - so the camera cannot be initialised; "
            f"move the tracked target to different depths and tilt it between views "
            f"(thickness/extent {spread[0] / spread[2]:.1e})"
        )

    def normaliser(points):
        dim = points.shape[1]
        c = points.mean(axis=0)
        scale = math.sqrt(dim) / np.mean(np.linalg.norm(points - c, axis=1))
        T = np.eye(dim + 1)
        T[:dim, :dim] *= scale
        T[:dim, dim] = -scale * c
        return T

    T_world, T_image = normaliser(world_points), normaliser(image_points)
    P = np.column_stack([world_points, np.ones(len(world_points))]) @ T_world.T
    uv = np.column_stack([image_points, np.ones(len(image_points))]) @ T_image.T
    A = np.zeros((2 * len(P), 12))
    A[0::2, 0:4], A[0::2, 8:12] = P, -uv[:, 0:1] * P  # (m1 - u m3) . P = 0
    A[1::2, 4:8], A[1::2, 8:12] = P, -uv[:, 1:2] * P  # (m2 - v m3) . P = 0
    _, vecs = np.linalg.eigh(A.T @ A)
    M = np.linalg.solve(T_image, vecs[:, 0].reshape(3, 4)) @ T_world
    M /= np.linalg.norm(M[2, :3])
    if np.median(np.column_stack([world_points, np.ones(len(world_points))]) @ M[2]) < 0:
        M = -M  # the points lie in front of the camera
    decomposition = decompose_projection_matrix(M)
    return decomposition.K, decomposition.R, decomposition.t


def calibrate_known_poses(
    object_points,
    image_points,
    T_world_tracked,
    image_size,
    model: str = "plumb_bob",
    fix=(),
    *,
    estimate_skew: bool = False,
    estimate_target_offset: bool = False,
    T_tracked_target=None,
    camera_on_tracked: bool = False,
    T_world_target=None,
    trust_poses: bool = True,
    pose_sigma_m="auto",
    pose_sigma_rad="auto",
    robust_loss: str | None = None,
    robust_scale_px: float = 1.0,
    outlier_threshold_px: float | None = None,
    outlier_k_sigma: float | None = None,
    estimate_board_warp: bool = False,
    max_iterations: int = 100,
    ftol: float = 1e-10,
    initial_intrinsics: Intrinsics | None = None,
    initial_distortion: Distortion | None = None,
    cross_validate: bool = True,
) -> CalibrationResult:
    """Calibrate a camera from views of a target whose poses are tracked.

    Eye-to-hand (default): a static camera sees a target rigidly mounted on a
    tracked frame; ``p_world = T_world_tracked_i @ T_tracked_target @ p_target``
    and the unknowns are the intrinsics, distortion and one ``T_camera_world``
    (plus ``T_tracked_target`` with ``estimate_target_offset``).

    Eye-in-hand (``camera_on_tracked=True``): the camera rides on the tracked
    frame and the target is fixed in the world;
    ``p_camera = T_camera_tracked @ inv(T_world_tracked_i) @ T_world_target @ p_target``
    with unknown ``T_camera_tracked`` (and ``T_world_target`` with
    ``estimate_target_offset``).

    Parameters
    ----------
    object_points, image_points, image_size, model, fix, estimate_skew
        As :func:`calibrate_planar` (any rigid target; planar if the offset is
        estimated, the board warp is estimated or ``trust_poses=False``).
    T_world_tracked : list of (4, 4) arrays
        The tracked frame's pose per view (maps tracked-frame points to world).
    estimate_target_offset : bool
        Estimate the target's fixed transform (``T_tracked_target``, or
        ``T_world_target`` when ``camera_on_tracked``) jointly; initialised from
        per-view poses by a linear robot-world hand-eye solve. Needs rotations of
        the tracked frame about two different axes.
    T_tracked_target, T_world_target : (4, 4) array, optional
        Known target offset (identity by default); the start value when estimated.
    camera_on_tracked : bool
        Eye-in-hand geometry (see above).
    trust_poses : bool
        False: do not fuse the tracked poses into the solve; calibrate with per-view
        poses (planar bundle adjustment) and report ``T_camera_world`` (or
        ``T_camera_tracked``) as a robust average of the per-view estimates.
    pose_sigma_m, pose_sigma_rad : None, float or "auto"
        Noise of the tracked poses, 1-sigma per axis: translation of the tracked
        frame's origin (metres, world frame) and rotation about that origin
        (radians). Default ``"auto"`` (estimated, below): the honest choice, since
        exact poses make the reported std 3-12x too small against real arms
        (issue 13); exact poses cost nothing when the poses are exact (the
        estimates settle at their floor). Both None or 0: the poses are taken as
        exact (the pre-0.x default; use it for simulations). Otherwise every
        view gets a correction ``delta_i`` of its pose, ``T_world_tracked_i <-
        [exp([w_i]x) R_i, t_i + tau_i]``, with the prior ``w_i ~ N(0,
        pose_sigma_rad^2 I3)``, ``tau_i ~ N(0, pose_sigma_m^2 I3)`` (eye-in-hand
        too: the correction perturbs the measured ``T_world_tracked_i``), and the
        reported covariance includes the pose noise. ``w_i`` is about world axes;
        the prior being isotropic, that is the same as a rotation vector in the
        tracked frame (``R_i exp([w']x)``, how ``camcal synth`` perturbs poses).
        ``"auto"`` estimates that sigma from the data by iterated
        variance-component estimation (Helmert's equations, Foerstner's update
        as the fallback; the REML estimate), alternating with the solve; a
        number holds it (a 0 beside a nonzero other holds that part exact). The
        pixel noise is always estimated. Used values: ``result.pose_sigma_m``,
        ``pose_sigma_rad``. With ``"auto"`` the estimated sigmas are not
        plugged in as if exact: the covariance is integrated over their
        posterior (uniform prior on each sigma; :mod:`uncertainty`), which
        matters with few views, where they are poorly determined;
        ``variance_components`` gives their 95 % intervals
        (``pose_sigma_rad_interval``, ``pose_sigma_m_interval``) and the
        largest std increase over the plug-in value (``std_inflation``).
        Estimates that reach ``MAX_POSE_SIGMA_*`` are flagged in
        ``variance_components`` (``at_ceiling``) and the message: the poses
        disagree with the images.
    robust_loss, robust_scale_px, outlier_threshold_px, outlier_k_sigma,
    estimate_board_warp, max_iterations, ftol, initial_intrinsics, initial_distortion, cross_validate
        As :func:`calibrate_planar`.

    Returns
    -------
    CalibrationResult
        ``mode`` is ``"known_poses"`` (``"camera_on_tracked"`` for eye-in-hand) and
        ``T_camera_world``/``T_tracked_target`` (or
        ``T_camera_tracked``/``T_world_target``) are set; ``parameter_names`` include
        their 6 perturbation parameters each (``.rx .ry .rz`` rad, ``.tx .ty .tz`` m).
        With pose noise, ``pose_noise``, ``pose_sigma_*``, ``pose_corrections``
        and ``variance_components`` describe it and ``T_camera_target`` uses the
        corrected poses.

    Raises
    ------
    As :func:`calibrate_planar`; :class:`DegenerateGeometryError` also when the
    points mapped through the poses are coplanar (e.g. identical poses) or, with
    ``estimate_target_offset``, the tracked frame never rotates about two axes.
    """
    image_size = _check_image_size(image_size)
    views = _check_views(object_points, image_points)
    fixed, tie_aspect = _parse_fix(fix, model, estimate_skew)
    options = _solve_options(robust_loss, robust_scale_px, outlier_threshold_px, outlier_k_sigma, max_iterations, ftol)
    pose_sigma = (_check_pose_sigma(pose_sigma_rad, "pose_sigma_rad"), _check_pose_sigma(pose_sigma_m, "pose_sigma_m"))
    initial_intrinsics, initial_distortion = _check_initial(initial_intrinsics, initial_distortion, model)
    R_wt, t_wt = _check_transforms(T_world_tracked, len(views), "T_world_tracked")
    offset_given = T_world_target if camera_on_tracked else T_tracked_target
    offset_name = "T_world_target" if camera_on_tracked else "T_tracked_target"
    if camera_on_tracked and T_tracked_target is not None:
        raise ConfigurationError(
            "with camera_on_tracked=True the target offset is T_world_target, not T_tracked_target"
        )
    if not camera_on_tracked and T_world_target is not None:
        raise ConfigurationError("T_world_target applies to camera_on_tracked=True; use T_tracked_target")
    B0 = _check_single_transform(offset_given, offset_name) if offset_given is not None else np.eye(4)
    if camera_on_tracked:
        # X_i = T_tracked_world_i = inv(T_world_tracked_i)
        R_X = R_wt.transpose(0, 2, 1)
        t_X = -np.einsum("vij,vj->vi", R_X, t_wt)
        names = ("T_camera_tracked", "T_world_target")
        mode = "camera_on_tracked"
    else:
        R_X, t_X = R_wt, t_wt
        names = ("T_camera_world", "T_tracked_target")
        mode = "known_poses"
    needs_planar = estimate_target_offset or not trust_poses or estimate_board_warp
    if needs_planar:
        _check_planar_target(views, "this option (offset, warp or untrusted poses)")

    if not trust_poses:
        return _known_poses_untrusted(
            views,
            R_X,
            t_X,
            B0,
            image_size,
            model,
            fix,
            estimate_skew,
            estimate_target_offset,
            names,
            mode,
            dict(
                options,
                estimate_board_warp=estimate_board_warp,
                initial_intrinsics=initial_intrinsics,
                initial_distortion=initial_distortion,
                cross_validate=cross_validate,
            ),
        )

    kept = [i for i, (obj, _) in enumerate(views) if len(obj) > 0]
    views_rejected = [(i, "no points") for i in range(len(views)) if i not in kept]
    glitches = [(kept[v], reason) for v, reason in _glitched_positions(t_wt[kept])]
    if glitches:
        views_rejected += glitches
        kept = [i for i in kept if i not in {v for v, _ in glitches}]
    obj, img, mask = _pack([views[i] for i in kept])
    R_X, t_X = R_X[kept], t_X[kept]
    faults_seen = _pose_faults_seen(R_wt[kept], t_wt[kept])
    pose_hint = _pose_fault_hint(faults_seen)
    # what the poses alone show is said even when the solve converges (to a wrong camera)
    pose_warning = " Warning: " + "; ".join(faults_seen) + "." if faults_seen else ""

    if estimate_target_offset:
        # per-view poses from a planar calibration, then the linear hand-eye solve
        planar = calibrate_planar(
            [views[i][0] for i in kept],
            [views[i][1] for i in kept],
            image_size,
            model,
            fix,
            estimate_skew=estimate_skew,
            robust_loss=robust_loss,
            robust_scale_px=robust_scale_px,
            max_iterations=max_iterations,
            initial_intrinsics=initial_intrinsics,
            initial_distortion=initial_distortion,
            cross_validate=False,  # only its poses are used
        )
        used = list(planar.views_used)
        C = np.array(planar.T_camera_target)
        R_A, t_A, R_B, t_B = solve_robot_world_hand_eye(C[:, :3, :3], C[:, :3, 3], R_X[used], t_X[used])
        camera, param = _camera_vector(
            planar.intrinsics,
            fixed,
            tie_aspect,
            initial_intrinsics,
            planar.distortion,
            model,
            image_size,
        )
    else:
        R_B, t_B = B0[:3, :3], B0[:3, 3]
        p_world = np.matmul(obj @ R_B.T + t_B, R_X.transpose(0, 2, 1)) + t_X[:, None, :]
        try:
            K, R_A, t_A = _dlt_initial(p_world[mask], img[mask])
        except DegenerateGeometryError as exc:
            raise DegenerateGeometryError(str(exc) + pose_hint) from None
        intr0 = initial_intrinsics or Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1] if estimate_skew else 0.0)
        camera, param = _camera_vector(
            intr0, fixed, tie_aspect, initial_intrinsics, initial_distortion, model, image_size
        )
    warp_basis = bundle.warp_basis(obj, mask) if estimate_board_warp else None
    problem = bundle.ChainBundle(
        obj,
        img,
        mask,
        param,
        R_X,
        t_X,
        estimate_target_offset,
        warp_basis,
        names_A=tuple(f"{names[0]}.{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz")),
        names_B=tuple(f"{names[1]}.{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz")),
        X_is_inverse=camera_on_tracked,
    )
    _check_residual_count(mask, problem.n_shared)
    state = bundle.ChainState(camera, np.zeros(2), R_A, t_A, R_B, t_B)
    solve_options = dict(options, min_points_per_view=1)
    pixel_noise_px = None
    extra_message = ""
    if all(value is None for value in pose_sigma):
        solved = _solve_with_outliers(problem, state, list(kept), failure_hint=pose_hint, **solve_options)
        pose_fields = {"pose_noise": "exact", "pose_sigma_m": 0.0, "pose_sigma_rad": 0.0}
    else:
        # the MAP problem with a correction per tracked pose, from the start: the
        # outliers are judged against residuals that the pose noise does not inflate
        solved, pose_fields, pixel_noise_px = _solve_pose_noise(
            problem, state, list(kept), pose_sigma, solve_options, pose_hint
        )
        extra_message = _pose_noise_message(pose_fields, pose_hint)
    extra_message += pose_warning
    problem, st = solved.problem, solved.solution.state
    A = make_transform(st.R_A, st.t_A)
    B = make_transform(st.R_B, st.t_B)
    R_Xc, t_Xc = problem.corrected_X(st.delta if problem.has_view_blocks else None)
    T_camera_target = list(A @ make_transform(R_Xc, t_Xc) @ B)
    return _build_result(
        mode,
        solved,
        options,
        image_size=image_size,
        views_rejected=views_rejected,
        transforms={names[0]: A, names[1]: B},
        T_camera_target=T_camera_target,
        extra_message=extra_message,
        pixel_noise_px=pixel_noise_px,
        pose_fields=pose_fields,
        failure_hint=pose_hint,
        cross_validate=cross_validate,
    )


def _check_pose_sigma(value, name: str):
    """None (exact), ``"auto"`` or a sigma >= 0 (0 -> None)."""
    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() == "auto":
            return "auto"
        raise ConfigurationError(f"{name} must be None, a number >= 0 or 'auto', got {value!r}")
    try:
        sigma = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name} must be None, a number >= 0 or 'auto', got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(sigma) or sigma < 0:
        raise ConfigurationError(f"{name} must be None, a number >= 0 or 'auto', got {value!r}")
    return sigma if sigma > 0 else None


def _pose_noise_message(fields: dict, pose_hint: str = "") -> str:
    vc = fields["variance_components"]
    text = (
        f" Tracked-pose noise modelled ({fields['pose_noise']}): "
        f"{fields['pose_sigma_m'] * 1000:.3g} mm, {math.degrees(fields['pose_sigma_rad']):.3g} deg per axis"
    )
    if fields["pose_noise"] == "auto":
        text += (
            f" (estimated by variance components: {vc['iterations']} iterations, {vc['solves']} solves"
            + ("" if vc["converged"] else ", not converged")
            + ")"
        )
    text += "."
    if vc.get("at_floor"):
        text += f" The {' and '.join(vc['at_floor'])} of the tracked poses counts as exact (sigma at its floor)."
    if vc.get("at_ceiling"):
        text += (
            f" The estimated {', '.join(vc['at_ceiling'])} noise reached its ceiling: the tracked poses "
            "disagree with the images far beyond tracker noise; check the frames, T_tracked_target "
            "(estimate_target_offset) and the pose stamps, or use trust_poses=False." + pose_hint
        )
    return text


def _pose_noise_prior(fields: dict | None, pixel_noise_px) -> PoseNoisePrior | None:
    """The sigmas a pose-noise solve estimated ("auto"), each with a uniform prior
    over ``[MIN, MAX]_POSE_SIGMA_*``; None if none was estimated."""
    if not fields or fields.get("pose_noise") != "auto" or pixel_noise_px is None:
        return None
    estimated = fields["variance_components"]["estimated"]
    return PoseNoisePrior(
        sigma_rad=(MIN_POSE_SIGMA_RAD, MAX_POSE_SIGMA_RAD) if "rotation" in estimated else None,
        sigma_m=(MIN_POSE_SIGMA_M, MAX_POSE_SIGMA_M) if "translation" in estimated else None,
        pixel_noise_px=float(pixel_noise_px),
    )


def _with_posterior_summary(fields: dict, unc: Uncertainty, n_views: int) -> tuple[dict, str]:
    """``variance_components`` with the posterior's intervals and std inflation, and a message note.

    The note is added when the integration over the estimated sigmas widens some
    std by 5 % or more (few views: the sigmas themselves are uncertain).
    """
    posterior = unc.posterior
    if posterior is None or unc.plugin_covariance is None:
        return fields, ""
    plugin = np.sqrt(np.maximum(np.diag(unc.plugin_covariance), 0.0))
    ratio = np.sqrt(np.maximum(np.diag(unc.covariance), 0.0)) / np.where(plugin > 0, plugin, np.inf)
    inflation = float(np.max(ratio, initial=1.0))
    vc = dict(fields["variance_components"], std_inflation=inflation, posterior_evaluations=posterior.evaluations)
    parts = []
    if posterior.sigma_rad_interval is not None:
        vc["pose_sigma_rad_interval"] = [float(v) for v in posterior.sigma_rad_interval]
        lo, hi = np.degrees(posterior.sigma_rad_interval)
        parts.append(f"rotation {lo:.2g}-{hi:.2g} deg")
    if posterior.sigma_m_interval is not None:
        vc["pose_sigma_m_interval"] = [float(v) for v in posterior.sigma_m_interval]
        lo, hi = 1000.0 * posterior.sigma_m_interval
        parts.append(f"translation {lo:.2g}-{hi:.2g} mm")
    note = ""
    if inflation >= 1.05:
        note = (
            f" With {n_views} views the pose-noise estimate is itself uncertain (95 %: {', '.join(parts)}); "
            f"the std integrates over it (up to {inflation:.2f}x the plug-in value)."
        )
    return dict(fields, variance_components=vc), note


def _solve_pose_noise(problem, state, view_indices, pose_sigma, solve_options, pose_hint: str = ""):
    """MAP solve with a per-view tracked-pose correction, alternating with
    variance-component estimation of the ``"auto"`` sigmas and of the pixel noise.

    ``pose_sigma`` is ``(rotation, translation)``, each None (exact: the floor),
    a sigma, or ``"auto"``. The prior weights are ``lambda = sigma_px^2 /
    sigma^2`` (pixel units, :mod:`bundle`). An ``"auto"`` sigma starts where the
    prior is as informative as a median view's image about that pose
    coordinate (neither side dominates) and is updated by variance-component
    estimation (:mod:`camcal_ros.core.variance_components`), clipped to
    ``[MIN, MAX]_POSE_SIGMA_*``; the pixel noise likewise (starting from
    :attr:`VceTuning.pixel_noise_guess_px`). The fixed point is the REML
    estimate of the variance components. The iteration runs on the problem
    linearised at the latest nonlinear solve; the nonlinear solve is repeated
    with the new weights until no sigma moves by more than
    :attr:`VceTuning.solve_rtol` between solves
    (:attr:`VceTuning.max_solves` at most). The final solve and covariance use
    the sigmas it was run with. ``pose_hint`` is appended to the error raised
    when the initial estimate is unusable (the likely pose faults).

    Returns
    -------
    solved : _SolveOutcome
        The last solve, with the outliers, rejected views and iterations of all.
    pose_fields : dict
        The pose-noise fields of the result.
    sigma_px : float
        The pixel noise the final solve was weighted with.
    """
    tuning, limits = DEFAULT_TUNING, POSE_SIGMA_LIMITS
    floors, ceilings = limits.floors, limits.ceilings
    auto = np.array([s == "auto" for s in pose_sigma])
    sigma_px = tuning.pixel_noise_guess_px
    state = replace(state, delta=np.zeros((problem.mask.shape[0], 6)))
    sigma = np.array([s if isinstance(s, float) else 0.0 for s in pose_sigma])
    if auto.any():
        # image information about each pose coordinate, per view (pixel^-2 units)
        probe = replace(problem, pose_weight=np.zeros(2))
        cost, _, _, ne = bundle._linearize(probe, state, solve_options["robust_loss"], solve_options["robust_scale_px"])
        if ne is None or ne.Vb is None or not math.isfinite(cost):
            # the same condition the exact-pose solve meets in _solve_with_outliers
            raise ConvergenceError(_INITIAL_ESTIMATE_UNUSABLE + pose_hint)
        info = np.diagonal(ne.Vb, axis1=1, axis2=2)  # (V, 6)
        per_view = np.array([np.median(info[:, :3].mean(axis=1)), np.median(info[:, 3:].mean(axis=1))])
        sigma = np.where(auto, sigma_px / np.sqrt(np.maximum(per_view, 1e-300)), sigma)
    sigma = np.clip(sigma, floors, np.where(auto, ceilings, np.inf))
    outliers: list = []
    rejected: list = []
    iterations = 0
    converged = False
    linear_iterations = 0
    solves = 0
    for solves in range(1, tuning.max_solves + 1):
        lam_pair = (sigma_px / sigma) ** 2
        problem = replace(problem, pose_weight=lam_pair)
        # warm starts get little damping (Nielsen's schedule needs many steps to
        # shed 1e-4 along the weakly determined pose-correction directions)
        solved = _solve_with_outliers(
            problem,
            state,
            view_indices,
            initial_damping=1e-4 if solves == 1 else 1e-8,
            failure_hint=pose_hint,
            **solve_options,
        )
        problem, sol, view_indices = solved.problem, solved.solution, solved.view_indices
        outliers += solved.outliers
        rejected += solved.views_rejected
        iterations += solved.iterations
        state = sol.state
        ssr = float(
            np.sum(np.where(problem.mask, np.einsum("vnk,vnk->vn", sol.residuals, sol.residuals), 0.0) * sol.weights)
        )
        linear = iterate_on_linearisation(
            sol.normal_equations,
            prior_diagonal=np.repeat(lam_pair, 3),
            corrections=state.delta,
            image_ssr_px2=ssr,
            n_points=int(problem.mask.sum()),
            sigma_px=sigma_px,
            sigma=sigma,
            estimated=auto,
            limits=limits,
            tuning=tuning,
        )
        linear_iterations += linear.iterations
        vc = linear.components
        change = largest_sigma_change(sigma_px, sigma, linear.sigma_px, linear.sigma, vc, tuning)
        if change <= tuning.solve_rtol:
            converged = True
            break
        if solves < tuning.max_solves:
            sigma_px, sigma = linear.sigma_px, linear.sigma
            state = problem.retract(state, *linear.step)
    names = ("rotation", "translation")
    at_ceiling = [name for name, a, s, top in zip(names, auto, sigma, ceilings) if a and s >= 0.999 * top]
    at_floor = [name for name, s, low in zip(names, sigma, floors) if s <= 1.001 * low]
    fields = {
        "pose_noise": "auto" if auto.any() else "fixed",
        "pose_sigma_rad": float(sigma[0]),
        "pose_sigma_m": float(sigma[1]),
        "pose_corrections": sol.state.delta.copy(),
        "variance_components": {
            "sigma_px": float(linear.sigma_px),
            "pose_sigma_rad": float(linear.sigma[0]),
            "pose_sigma_m": float(linear.sigma[1]),
            "redundancy_px": vc.redundancy_px,
            "redundancy_rotation": vc.redundancy_rotation,
            "redundancy_translation": vc.redundancy_translation,
            "estimated": [name for name, a in zip(names, auto) if a],
            "solves": solves,
            "iterations": linear_iterations,
            "converged": converged,
            "at_floor": at_floor,
            "at_ceiling": at_ceiling,
        },
    }
    return _SolveOutcome(problem, sol, view_indices, outliers, rejected, iterations), fields, sigma_px


def _known_poses_untrusted(
    views, R_X, t_X, B0, image_size, model, fix, estimate_skew, estimate_target_offset, names, mode, options
):
    """``trust_poses=False``: planar bundle adjustment, then A (and B) from the per-view poses."""
    planar = calibrate_planar(
        [v[0] for v in views],
        [v[1] for v in views],
        image_size,
        model,
        fix,
        estimate_skew=estimate_skew,
        **options,
    )
    used = list(planar.views_used)
    C = np.array(planar.T_camera_target)
    if estimate_target_offset:
        R_A, t_A, R_B, t_B = solve_robot_world_hand_eye(C[:, :3, :3], C[:, :3, 3], R_X[used], t_X[used])
        B = make_transform(R_B, t_B)
    else:
        B = B0
    # A_i = C_i B^-1 X_i^-1 per view, then a robust average
    A_i = C @ invert_transform(B) @ invert_transform(make_transform(R_X[used], t_X[used]))
    R_A, t_A, spread = robust_average_pose(A_i[:, :3, :3], A_i[:, :3, 3])
    A = make_transform(R_A, t_A)
    pose_std = dict(planar.pose_std)
    pose_std.update({f"{names[0]}_spread_{k}": v for k, v in spread.items()})
    extra = (
        f" Poses not trusted: per-view target poses were estimated; {names[0]} is their robust average "
        f"(median deviation {math.degrees(spread['rotation_median_rad']):.3f} deg, "
        f"{spread['translation_median_m'] * 1000:.2f} mm)."
    )
    return replace(
        planar,
        mode=mode,
        pose_std=pose_std,
        message=planar.message + extra,
        **{names[0]: A, names[1]: B},
    )
