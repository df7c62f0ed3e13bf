"""Camera rigs: N >= 2 cameras calibrated jointly, their relative poses with uncertainty.

:func:`calibrate_rig_planar`
    A planar target at unknown poses, seen by several cameras at once. Each rig
    view ``i`` is one instant; camera ``k`` may or may not see the board then.
    One bundle adjustment (:class:`~camcal_ros.core.rig_bundle.RigPlanarBundle`)
    over every camera's intrinsics and distortion, one ``T_camk_cam0`` per camera
    and one ``T_cam0_target`` per view.
:func:`calibrate_rig_known_poses`
    The target rides on a tracked frame (eye-to-hand: static cameras) or the
    cameras ride on it (eye-in-hand), and every observation carries its tracked
    pose. Observations of different cameras need not be simultaneous: cameras
    that never see the board at the same time (non-overlapping) are still put
    into one frame through the tracked poses and the shared target offset
    (:class:`~camcal_ros.core.rig_bundle.RigChainBundle`). Tracked-pose noise is
    modelled as for one camera (``pose_sigma_m``/``pose_sigma_rad``, ``"auto"``:
    estimated by variance components), so every sigma includes it.

Frames: camera 0's optical frame is the rig frame. ``T_cam0_camk`` maps points
of camera ``k``'s optical frame into camera 0's, so the position of camera
``k``'s centre in camera 0's frame (the baseline vector) is its translation.

Initialisation: every camera is first calibrated on its own
(:func:`~camcal_ros.core.calibrate.calibrate_planar` or
:func:`~camcal_ros.core.calibrate.calibrate_known_poses`); planar: the per-view
relative poses ``T_cama_target_i inv(T_camb_target_i)`` of every pair of
cameras that saw view ``i`` are robustly averaged (chordal geometric median,
:func:`~camcal_ros.core.hand_eye.robust_average_pose`) and chained from camera 0
along the pairs with the most shared views; known poses: the per-camera target
offsets are averaged.

Uncertainty of a relative pose
------------------------------
Formal: the covariance of the shared parameters (poses marginalised, sigma
estimated from the residuals; :func:`~camcal_ros.core.uncertainty.estimate_uncertainty`)
propagated to ``T_cam0_camk`` through the exact first-order jacobian of
``T_cam0_camk = A_0 inv(A_k)`` (planar: ``A_0 = I``, ``A_k = T_camk_cam0``).
Rotation errors are left perturbations about camera 0's axes.

Cross-validated: the grouped jackknife (Efron & Tibshirani, "An Introduction
to the Bootstrap", 1993, eq. 11.5 with groups): the views are split into ``G``
groups, the problem is solved ``G`` times leaving one group out, and
``sigma^2 = (G - 1) / G sum_g (theta_g - mean theta)^2``. It needs no noise
model, so it also catches what the formal sigma cannot: corner bias that
differs between views, a board that is not flat, unsynchronised captures.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import bundle
from .calibrate import (
    _check_pose_sigma,
    _pose_noise_message,
    _pose_noise_prior,
    _solve_options,
    _solve_pose_noise,
    calibrate_known_poses,
    calibrate_planar,
)
from .errors import (
    CalibrationError,
    ConfigurationError,
    ConvergenceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidInputError,
)
from .hand_eye import robust_average_pose
from .intrinsics import DISTORTION_COEFFICIENTS, INTRINSIC_NAMES, Distortion, Intrinsics
from .result import CalibrationResult, _frozen, _jsonable
from .rig_bundle import RigChainBundle, RigChainState, RigPlanarBundle, RigPlanarState, camera_offsets
from .transforms import invert_transform, make_transform, matrix_to_rodrigues
from .uncertainty import estimate_uncertainty

__all__ = [
    "TransformStd",
    "RigTransform",
    "RigCalibrationResult",
    "calibrate_rig_planar",
    "calibrate_rig_known_poses",
    "relative_pose_jacobian",
    "rig_gate_failures",
]

#: Rounds of outlier rejection at most (as calibrate_planar).
_MAX_OUTLIER_ROUNDS = 20
#: Jackknife groups at most: each costs one (warm-started) solve.
DEFAULT_CV_GROUPS = 20
#: Fewer groups than this give no usable spread estimate.
_MIN_CV_GROUPS = 3
#: Iterations of each warm-started jackknife solve (they start at the optimum
#: of the full problem, a few steps away).
_CV_MAX_ITERATIONS = 30


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class TransformStd:
    """1-sigma uncertainty of one relative transform ``T_cam0_camk``.

    Attributes
    ----------
    translation_mm : (3,) tuple
        Of the baseline vector (camera k's centre in camera 0's frame), per axis, mm.
    baseline_mm : float
        Of the baseline length ``|t|``, mm.
    rotation_deg : (3,) tuple
        Of the rotation, per axis of camera 0's frame (left perturbation), degrees.
    angle_deg : float
        Root of the trace of the rotation covariance: the expected rotation error, degrees.
    """

    translation_mm: tuple[float, float, float]
    baseline_mm: float
    rotation_deg: tuple[float, float, float]
    angle_deg: float

    @classmethod
    def from_covariance(cls, cov: np.ndarray, t_m: np.ndarray) -> TransformStd:
        """From the (6, 6) covariance of ``(rotation rad, translation m)`` and the translation."""
        var = np.maximum(np.diag(cov), 0.0)
        u = t_m / max(float(np.linalg.norm(t_m)), 1e-300)
        var_b = max(float(u @ cov[3:, 3:] @ u), 0.0)
        return cls(
            tuple(float(v) for v in 1e3 * np.sqrt(var[3:])),  # type: ignore[arg-type]
            1e3 * math.sqrt(var_b),
            tuple(float(v) for v in np.degrees(np.sqrt(var[:3]))),  # type: ignore[arg-type]
            math.degrees(math.sqrt(float(var[:3].sum()))),
        )

    def to_dict(self) -> dict:
        return {
            "translation_mm": list(self.translation_mm),
            "baseline_mm": self.baseline_mm,
            "rotation_deg": list(self.rotation_deg),
            "angle_deg": self.angle_deg,
        }


@dataclass(frozen=True, eq=False)
class RigTransform:
    """One camera-to-camera transform of a rig with its uncertainty.

    Attributes
    ----------
    parent, child : str
        Camera names; ``T_parent_child`` maps points of the child's optical
        frame into the parent's (its translation: the child's centre, metres).
    T_parent_child : (4, 4) array
    std : TransformStd
        Formal 1-sigma (rotation about the parent's axes).
    cross_validated_std : TransformStd or None
        Jackknife 1-sigma; None when not computed.
    covariance : (6, 6) array
        Formal covariance of ``(rotation rad about the parent's axes, translation m)``
        (left perturbation ``T <- (exp([w]x) R, t + dt)``).
    """

    parent: str
    child: str
    T_parent_child: np.ndarray
    std: TransformStd
    cross_validated_std: TransformStd | None = None
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_parent_child", _frozen(self.T_parent_child))
        object.__setattr__(self, "covariance", _frozen(self.covariance))

    @property
    def name(self) -> str:
        return f"T_{self.parent}_{self.child}"

    def to_dict(self) -> dict:
        T = self.T_parent_child
        return {
            "parent": self.parent,
            "child": self.child,
            "name": self.name,
            "T": T,
            "translation_mm": 1e3 * T[:3, 3],
            "baseline_mm": 1e3 * float(np.linalg.norm(T[:3, 3])),
            "rotation_vector_deg": np.degrees(matrix_to_rodrigues(T[:3, :3])),
            "std": self.std.to_dict(),
            "cross_validated_std": self.cross_validated_std.to_dict() if self.cross_validated_std else None,
            "covariance": self.covariance,
        }


@dataclass(frozen=True, eq=False)
class RigCalibrationResult:
    """A solved rig.

    Attributes
    ----------
    mode : str
        ``"planar"``, ``"known_poses"`` (static cameras, tracked target) or
        ``"camera_on_tracked"`` (cameras on the tracked frame, static target).
    camera_names : tuple of str
    cameras : tuple of CalibrationResult
        Per camera, from the joint solve: intrinsics, distortion, the camera's
        residuals (``residual_view`` are input view indices: rig views in planar
        mode, the camera's own observations otherwise), ``std`` and ``covariance``
        of its free parameters (others' marginalised), ``T_camera_target`` per
        view it saw (``views_used`` order).
    T_cam0_camk : tuple of (4, 4) arrays
        Camera k's optical frame in camera 0's (index 0 the identity), metres.
    relative_std : tuple of TransformStd or None
        Formal 1-sigma of each ``T_cam0_camk`` (None for camera 0).
    cross_validated_std : tuple of TransformStd or None
        Jackknife 1-sigma (module notes); None for camera 0 or when not computed.
    transforms : tuple of RigTransform
        Every camera pair ``(a, b)``, ``a < b`` in camera order, with both sigmas
        (the formal one includes the cross-covariance of the two cameras).
    cv_groups : int
        Jackknife groups used (0: not computed).
    parameter_names : tuple of str
        Names of the shared free parameters, the order of ``covariance``.
    covariance : (P, P) array
        Of those parameters, board poses marginalised (units as :mod:`result`).
    rms_px : float
        Per 2-D point RMS over every camera.
    rms_px_per_camera : tuple of float
    sigma_px : float
        Noise per coordinate estimated from the residuals.
    n_points, degrees_of_freedom : int
    T_cam0_target : tuple of (4, 4) arrays
        Planar: the board in camera 0's frame per view in ``views_used``.
    views_used : tuple of int
        Planar: input rig views in the solve (seen by at least one camera).
    T_camera_world : tuple of (4, 4) arrays or None
        ``known_poses``: each camera's ``T_camk_world``.
    T_camera_tracked : tuple of (4, 4) arrays or None
        ``camera_on_tracked``: each camera's ``T_camk_tracked``.
    T_tracked_target, T_world_target : (4, 4) array or None
        The shared target offset of the known-pose modes.
    iterations, status, success, message
        As :class:`CalibrationResult`.
    pose_noise : str
        Known-pose modes: ``"auto"`` (tracked-pose noise estimated by variance
        components), ``"fixed"`` (as given) or ``"exact"``; planar: ``""``.
    pose_sigma_m, pose_sigma_rad : float
        The tracked-pose noise the final solve and every sigma used, 1-sigma per
        axis (metres, radians); 0 when exact.
    variance_components : dict or None
        As :attr:`CalibrationResult.variance_components` (``at_ceiling``:
        the poses disagree with the images far beyond tracker noise).
    problem, solution : object
        The solved problem and :class:`~camcal_ros.core.bundle.BundleSolution`
        (not serialised, not compared).
    """

    mode: str
    camera_names: tuple[str, ...]
    cameras: tuple[CalibrationResult, ...]
    T_cam0_camk: tuple[np.ndarray, ...]
    relative_std: tuple[TransformStd | None, ...]
    cross_validated_std: tuple[TransformStd | None, ...]
    transforms: tuple[RigTransform, ...]
    cv_groups: int
    parameter_names: tuple[str, ...]
    covariance: np.ndarray
    rms_px: float
    rms_px_per_camera: tuple[float, ...]
    sigma_px: float
    n_points: int
    degrees_of_freedom: int
    T_cam0_target: tuple[np.ndarray, ...] = ()
    views_used: tuple[int, ...] = ()
    T_camera_world: tuple[np.ndarray, ...] | None = None
    T_camera_tracked: tuple[np.ndarray, ...] | None = None
    T_tracked_target: np.ndarray | None = None
    T_world_target: np.ndarray | None = None
    iterations: int = 0
    status: str = ""
    success: bool = True
    message: str = ""
    pose_noise: str = ""
    pose_sigma_m: float = 0.0
    pose_sigma_rad: float = 0.0
    variance_components: dict | None = None
    problem: Any = field(default=None, repr=False, compare=False)
    solution: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("T_cam0_camk", "T_cam0_target", "T_camera_world", "T_camera_tracked"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(_frozen(T) for T in value))
        for name in ("covariance", "T_tracked_target", "T_world_target"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    @property
    def n_cameras(self) -> int:
        return len(self.camera_names)

    def camera(self, name: str) -> CalibrationResult:
        """The per-camera result of camera ``name``."""
        return self.cameras[self._index(name)]

    def _index(self, name: str) -> int:
        try:
            return self.camera_names.index(name)
        except ValueError:
            raise ConfigurationError(f"no camera {name!r} in the rig; cameras are {list(self.camera_names)}") from None

    def transform(self, parent: str, child: str) -> RigTransform:
        """The :class:`RigTransform` ``T_parent_child`` (either order of a pair)."""
        a, b = self._index(parent), self._index(child)
        for t in self.transforms:
            if (t.parent, t.child) == (self.camera_names[a], self.camera_names[b]):
                return t
            if (t.parent, t.child) == (self.camera_names[b], self.camera_names[a]):
                return _inverted(t)
        raise ConfigurationError(f"no transform between {parent!r} and {child!r}")

    def T_cama_camb(self, a: str, b: str) -> np.ndarray:
        """``T_a_b``: camera b's optical frame in camera a's (4, 4)."""
        return invert_transform(self.T_cam0_camk[self._index(a)]) @ self.T_cam0_camk[self._index(b)]

    @property
    def std(self) -> dict[str, float]:
        """Formal 1-sigma of every shared free parameter by name (``parameter_names``; units
        as :mod:`result`: ``T_<camera>_world.rx`` rad about the camera's axes, ``.tx`` m)."""
        return {n: math.sqrt(max(float(v), 0.0)) for n, v in zip(self.parameter_names, np.diag(self.covariance))}

    def baseline_m(self, k: int = 1) -> float:
        """Distance of camera k's centre from camera 0's, metres."""
        return float(np.linalg.norm(self.T_cam0_camk[k][:3, 3]))

    def to_dict(self) -> dict:
        """JSON-able dict: every camera, every camera-to-camera transform and its sigmas."""
        names = self.camera_names
        transforms = [t.to_dict() for t in self.transforms]
        out = {
            "mode": self.mode,
            "camera_names": list(names),
            "cameras": {n: c.to_dict() for n, c in zip(names, self.cameras)},
            "transforms": transforms,
            "cv_groups": self.cv_groups,
            "parameter_names": list(self.parameter_names),
            "covariance": self.covariance,
            "rms_px": self.rms_px,
            "rms_px_per_camera": dict(zip(names, self.rms_px_per_camera)),
            "sigma_px": self.sigma_px,
            "n_points": self.n_points,
            "degrees_of_freedom": self.degrees_of_freedom,
            "T_cam0_target": list(self.T_cam0_target),
            "views_used": list(self.views_used),
            "T_camera_world": dict(zip(names, self.T_camera_world)) if self.T_camera_world else None,
            "T_camera_tracked": dict(zip(names, self.T_camera_tracked)) if self.T_camera_tracked else None,
            "T_tracked_target": self.T_tracked_target,
            "T_world_target": self.T_world_target,
            "std": self.std,
            "iterations": self.iterations,
            "status": self.status,
            "success": self.success,
            "message": self.message,
            "pose_noise": self.pose_noise,
            "pose_sigma_m": self.pose_sigma_m,
            "pose_sigma_rad": self.pose_sigma_rad,
            "variance_components": self.variance_components,
        }
        return _jsonable(out)


# --------------------------------------------------------------------------- relative-pose algebra


def _inverted(t: RigTransform) -> RigTransform:
    """``T_child_parent`` with its sigmas: the rotation covariance rotates into the
    child's axes, the translation's is that of ``-R^T t`` (first order, formal only)."""
    T = invert_transform(t.T_parent_child)
    _, J = relative_pose_jacobian(np.eye(4), t.T_parent_child)  # inv(T) = I inv(T)
    cov = J @ t.covariance @ J.T
    return RigTransform(t.child, t.parent, T, TransformStd.from_covariance(cov, T[:3, 3]), None, cov)


def relative_pose_jacobian(T_A0: np.ndarray, T_Ak: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First-order jacobians of ``T_cam0_camk = A_0 inv(A_k)``.

    With left perturbations ``A <- (exp([w]x) R, t + dt)`` of both and the error
    of ``T_cam0_camk`` written as ``(w', dc)`` (rotation about camera 0's axes,
    translation in metres), ``R = R_0 R_k^T``, ``m = R t_k``:
    ``d(w', dc)/d(w_0, dt_0) = [[I, 0], [[m]x, I]]`` and
    ``d(w', dc)/d(w_k, dt_k) = [[-R, 0], [-R [t_k]x, -R]]``.

    Returns
    -------
    J_0, J_k : (6, 6) arrays
    """
    R = T_A0[:3, :3] @ T_Ak[:3, :3].T
    t_k = T_Ak[:3, 3]
    J_0 = np.eye(6)
    J_0[3:, :3] = _skew(R @ t_k)
    J_k = np.zeros((6, 6))
    J_k[:3, :3] = -R
    J_k[3:, :3] = -R @ _skew(t_k)
    J_k[3:, 3:] = -R
    return J_0, J_k


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _relative_error(T: np.ndarray, T_ref: np.ndarray) -> np.ndarray:
    """``(rotation deg about camera 0's axes, translation mm)`` of ``T`` relative to ``T_ref``."""
    w = matrix_to_rodrigues(T[:3, :3] @ T_ref[:3, :3].T)
    return np.concatenate([np.degrees(w), 1e3 * (T[:3, 3] - T_ref[:3, 3])])


# --------------------------------------------------------------------------- input checks


def _per_camera(value, n: int, name: str, default) -> list:
    """A scalar (or None) for every camera, or one per camera."""
    if value is None:
        return [default] * n
    if isinstance(value, str) or not isinstance(value, Sequence):
        return [value] * n
    if len(value) != n:
        raise ConfigurationError(f"{name} has {len(value)} entries for {n} cameras; give one per camera or one for all")
    return list(value)


def _per_camera_fix(fix, n: int) -> list:
    """``fix`` as one list per camera: a string or a flat list of names applies to all."""
    if fix is None or isinstance(fix, str):
        return [fix or ()] * n
    items = list(fix)
    if all(isinstance(f, str) for f in items):  # also the empty list
        return [tuple(items)] * n
    if len(items) != n:
        raise ConfigurationError(f"fix has {len(items)} entries for {n} cameras; give one per camera or one for all")
    return [f or () for f in items]


def _check_rig_lists(object_points, image_points, name: str) -> tuple[int, int]:
    try:
        K = len(object_points)
        if len(image_points) != K:
            raise InvalidInputError(
                f"object_points has {K} cameras but image_points has {len(image_points)}; pass one list per camera"
            )
        lengths = [len(o) for o in object_points]
        lengths_img = [len(o) for o in image_points]
    except TypeError:
        raise InvalidInputError(
            f"{name}: object_points and image_points must be lists (one per camera) of per-view arrays or None"
        ) from None
    if K < 2:
        raise InsufficientDataError(f"{name} needs at least 2 cameras, got {K}; calibrate one camera on its own")
    for k in range(K):
        if lengths[k] != lengths_img[k]:
            raise InvalidInputError(
                f"camera {k}: object_points has {lengths[k]} views but image_points has {lengths_img[k]}"
            )
    return K, max(lengths)


def _names(camera_names, K: int) -> tuple[str, ...]:
    names = tuple(str(n) for n in camera_names) if camera_names is not None else tuple(f"cam{k}" for k in range(K))
    if len(names) != K:
        raise ConfigurationError(f"camera_names has {len(names)} names for {K} cameras")
    if len(set(names)) != K:
        raise ConfigurationError(f"camera_names must be distinct, got {list(names)}")
    return names


def _known_camera_options(known_cameras, k: int, model: str, fix) -> tuple[str, Any, dict]:
    """``model, fix, initial`` keyword arguments for camera ``k`` (all fixed if known)."""
    if not known_cameras or k not in known_cameras:
        return model, fix, {}
    intrinsics, distortion = known_cameras[k]
    if not isinstance(intrinsics, Intrinsics) or not isinstance(distortion, Distortion):
        raise InvalidInputError(f"known_cameras[{k}] must be (Intrinsics, Distortion)")
    every = INTRINSIC_NAMES + DISTORTION_COEFFICIENTS[distortion.model]
    return distortion.model, every, {"initial_intrinsics": intrinsics, "initial_distortion": distortion}


def _reraise(exc: CalibrationError, camera: str):
    """The same error type, its message naming the camera."""
    return type(exc)(f"camera {camera!r}: {exc}")


# --------------------------------------------------------------------------- shared helpers


def _pad(points: np.ndarray, N: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``points`` (n, dim) zero-padded to (N, dim), and the (N,) mask of the real rows."""
    out = np.zeros((N, dim))
    mask = np.zeros(N, dtype=bool)
    for_view = np.asarray(points, dtype=float)
    out[: len(for_view)] = for_view
    mask[: len(for_view)] = True
    return out, mask


def _solve(problem, state, robust_loss, robust_scale_px, max_iterations, outlier_k_sigma=None, view_indices=None):
    """Joint solve, with iterative outlier rejection when ``outlier_k_sigma`` is set.

    The rule of :func:`~camcal_ros.core.calibrate.calibrate_planar`: a round
    rejects the points whose residual norm exceeds ``k`` times the robust noise
    (Rayleigh: the median norm is ``sigma sqrt(2 ln 2)``), but only those above
    half the worst residual, so points dragged by a gross outlier stay. A
    camera's observation of a view left with fewer than 4 points or half of its
    points is dropped whole (that camera did not see that view, as far as the
    solve is concerned).

    Returns
    -------
    problem, solution, outliers
        The problem with the final inlier mask, its solution, and
        ``(camera, view, point, residual_px)`` of every rejected point
        (``view`` from ``view_indices``; ``point`` within that camera's observation).
    """
    outliers: list[tuple[int, int, int, float]] = []
    for _ in range(_MAX_OUTLIER_ROUNDS):
        sol = bundle.solve(problem, state, loss=robust_loss, loss_scale=robust_scale_px, max_iterations=max_iterations)
        if sol.status == "diverged" or not math.isfinite(sol.cost):
            raise ConvergenceError(
                "the rig solve diverged (points behind a camera); check that the cameras' views are "
                "paired correctly (the same instant in every folder or topic) and that the calibration target is rigid"
            )
        state = sol.state
        if outlier_k_sigma is None:
            return problem, sol, outliers
        mask = problem.mask
        e = np.where(mask, np.linalg.norm(sol.residuals, axis=2), 0.0)
        threshold = outlier_k_sigma * np.median(e[mask]) / math.sqrt(2.0 * math.log(2.0))
        bad = mask & (e > threshold) & (e >= 0.5 * e.max())
        if not bad.any():
            return problem, sol, outliers
        for v, n in zip(*np.nonzero(bad)):
            k, point = _slot_owner(problem, int(v), int(n))
            view = int(view_indices[v]) if view_indices is not None else int(v)
            outliers.append((k, view, point, float(e[v, n])))
        new_mask = mask & ~bad
        for k in range(problem.n_cameras):
            own = problem.camera_mask(k)
            before, after = (own & mask).sum(axis=1), (own & new_mask).sum(axis=1)
            drop = (after < 4) | (after < 0.5 * before)
            new_mask[drop[:, None] & own] = False
        problem = problem.with_mask(new_mask)
    sol = bundle.solve(problem, state, loss=robust_loss, loss_scale=robust_scale_px, max_iterations=max_iterations)
    return problem, sol, outliers


def _slot_owner(problem, v: int, n: int) -> tuple[int, int]:
    """Camera and point index (within that camera's observation) of mask entry ``(v, n)``."""
    if isinstance(problem, RigPlanarBundle):
        N = problem.points_per_camera
        return n // N, n % N
    return int(problem.camera_index[v]), n


def _camera_result(
    problem, sol, unc, k: int, mode: str, image_size, view_indices, T_camera_target, transforms: dict, outliers=()
) -> CalibrationResult:
    """The :class:`CalibrationResult` of camera ``k`` from the joint solve."""
    param = problem.cameras[k]
    mask = problem.camera_mask(k)
    rows = np.flatnonzero(mask.any(axis=1))
    v_idx, n_idx = np.nonzero(mask)
    sq = np.where(mask, np.einsum("vnk,vnk->vn", sol.residuals, sol.residuals), 0.0)
    counts = mask.sum(axis=1)
    per_view = np.sqrt(sq[rows].sum(axis=1) / counts[rows])
    rms = math.sqrt(sq.sum() / max(int(counts.sum()), 1))
    o = camera_offsets(problem.cameras)[k]
    cov = unc.covariance[o : o + param.n_free, o : o + param.n_free]
    intrinsics, distortion = param.split(sol.state.cameras[k])
    slot0 = k * problem.points_per_camera if isinstance(problem, RigPlanarBundle) else 0
    converged = sol.status in ("cost", "gradient", "step")
    return CalibrationResult(
        intrinsics=intrinsics,
        distortion=distortion,
        image_size=image_size,
        mode=mode,
        rms_px=rms,
        per_view_rms_px=per_view,
        residuals=sol.residuals[v_idx, n_idx],
        residual_view=np.asarray(view_indices)[v_idx],
        residual_point=n_idx - slot0,
        parameter_names=param.free_names,
        covariance=cov,
        std={n: float(math.sqrt(max(cov[i, i], 0.0))) for i, n in enumerate(param.free_names)},
        pose_std={},
        sigma_px=unc.sigma_px,
        n_points=int(mask.sum()),
        n_parameters=param.n_free,
        degrees_of_freedom=unc.degrees_of_freedom,
        T_camera_target=[T_camera_target[r] for r in rows],
        iterations=sol.iterations,
        status=sol.status,
        success=converged,
        message=f"joint rig solve: RMS {rms:.4f} px over {len(rows)} views",
        views_used=tuple(int(view_indices[r]) for r in rows),
        outliers=tuple((view, point, e) for cam, view, point, e in outliers if cam == k),
        **transforms,
    )


def _pairs(K: int) -> list[tuple[int, int]]:
    """Every camera pair ``(a, b)``, ``a < b``."""
    return [(a, b) for a in range(K) for b in range(a + 1, K)]


def _jackknife(problem, state, groups: list[np.ndarray], relative, robust_loss, robust_scale_px):
    """Grouped jackknife sigma of every pair's relative pose (module notes).

    ``relative(state)`` gives the list of ``T_cam0_camk``. Returns
    ``({(a, b): TransformStd}, groups used)``; empty when too few groups solved.
    """
    T_full = relative(state)
    pairs = _pairs(len(T_full))
    samples = []
    for leave in groups:
        keep = np.setdiff1d(np.arange(problem.mask.shape[0]), leave)
        sub = problem.select_views(keep)
        sub_state = _select_state(state, keep)
        try:
            sol = bundle.solve(
                sub, sub_state, loss=robust_loss, loss_scale=robust_scale_px, max_iterations=_CV_MAX_ITERATIONS
            )
        except np.linalg.LinAlgError:
            continue
        if not math.isfinite(sol.cost):
            continue
        T_sub = relative(sol.state)
        samples.append(np.stack([_relative_error(_between(T_sub, a, b), _between(T_full, a, b)) for a, b in pairs]))
    G = len(samples)
    if G < _MIN_CV_GROUPS:
        return {}, 0
    theta = np.stack(samples)  # (G, pairs, 6): rotation deg, translation mm
    d = theta - theta.mean(axis=0)
    var = (G - 1) / G * (d**2).sum(axis=0)  # (pairs, 6)
    out = {}
    for p, (a, b) in enumerate(pairs):
        t = _between(T_full, a, b)[:3, 3]
        u = t / max(float(np.linalg.norm(t)), 1e-300)
        var_b = (G - 1) / G * float(((d[:, p, 3:] @ u) ** 2).sum())
        out[(a, b)] = TransformStd(
            tuple(float(v) for v in np.sqrt(var[p, 3:])),  # type: ignore[arg-type]
            math.sqrt(var_b),
            tuple(float(v) for v in np.sqrt(var[p, :3])),  # type: ignore[arg-type]
            math.sqrt(float(var[p, :3].sum())),
        )
    return out, G


def _between(T_cam0: list[np.ndarray], a: int, b: int) -> np.ndarray:
    """``T_cama_camb`` from the ``T_cam0_camk``."""
    return invert_transform(T_cam0[a]) @ T_cam0[b]


def _select_state(state, keep: np.ndarray):
    if isinstance(state, RigPlanarState):
        return RigPlanarState(
            state.cameras, state.R_cam_cam0, state.t_cam_cam0, state.R_cam0_target[keep], state.t_cam0_target[keep]
        )
    if state.delta is not None:  # a known-pose rig with pose noise: one correction per observation
        return replace(state, delta=state.delta[keep])
    return state


def _cv_groups(owner: np.ndarray, n_groups: int) -> list[np.ndarray]:
    """Split rows into ``n_groups`` groups, each taking ~1/G of every camera's rows.

    ``owner`` (M,) is the camera of each row (planar: any constant)."""
    rank = np.zeros(len(owner), dtype=int)
    for c in np.unique(owner):
        rows = np.flatnonzero(owner == c)
        rank[rows] = np.arange(len(rows))
    return [np.flatnonzero(rank % n_groups == g) for g in range(n_groups)]


def _relative_stds(cov: np.ndarray, T_A: list[np.ndarray], A_offsets: list[int | None]) -> dict:
    """Formal ``(TransformStd, (6, 6) covariance)`` of every pair's ``T_cama_camb = A_a inv(A_b)``.

    ``A_offsets[k]``: start of ``A_k``'s 6 parameters in ``cov``, None when ``A_k``
    is fixed (camera 0 of a planar rig). Cross-covariances between the two
    cameras' parameters are included."""
    out = {}
    for a, b in _pairs(len(T_A)):
        J_a, J_b = relative_pose_jacobian(T_A[a], T_A[b])
        J = np.zeros((6, cov.shape[0]))
        for Jx, off in ((J_a, A_offsets[a]), (J_b, A_offsets[b])):
            if off is not None:
                J[:, off : off + 6] += Jx
        T = T_A[a] @ invert_transform(T_A[b])
        cov_ab = J @ cov @ J.T
        out[(a, b)] = (TransformStd.from_covariance(cov_ab, T[:3, 3]), cov_ab)
    return out


# --------------------------------------------------------------------------- planar rig


def _initial_relative_poses(names, T_camera_target: list[dict[int, np.ndarray]]) -> list[np.ndarray]:
    """``T_cam0_camk`` from the per-view poses, chained from camera 0 along the
    pairs that share the most views (module notes)."""
    K = len(T_camera_target)
    T_cam0: list[np.ndarray | None] = [np.eye(4)] + [None] * (K - 1)
    while any(T is None for T in T_cam0):
        best = None
        for a in range(K):
            if T_cam0[a] is None:
                continue
            for b in range(K):
                if T_cam0[b] is not None:
                    continue
                common = sorted(set(T_camera_target[a]) & set(T_camera_target[b]))
                if common and (best is None or len(common) > len(best[2])):
                    best = (a, b, common)
        if best is None:
            missing = [names[k] for k in range(K) if T_cam0[k] is None]
            raise DegenerateGeometryError(
                f"camera(s) {missing} never see the board in the same view as camera {names[0]!r} "
                "(directly or through another camera), so the planar rig cannot relate them; capture views "
                "where both see the board, or use calibrate_rig_known_poses with tracked poses"
            )
        a, b, common = best
        T_a_b = [T_camera_target[a][i] @ invert_transform(T_camera_target[b][i]) for i in common]
        R_mean, t_mean, _ = robust_average_pose(
            np.stack([T[:3, :3] for T in T_a_b]), np.stack([T[:3, 3] for T in T_a_b])
        )
        T_prev = T_cam0[a]
        assert T_prev is not None
        T_cam0[b] = T_prev @ make_transform(R_mean, t_mean)
    return [T for T in T_cam0 if T is not None]


def calibrate_rig_planar(
    object_points,
    image_points,
    image_sizes,
    *,
    camera_names=None,
    model="plumb_bob",
    fix=(),
    known_cameras: Mapping[int, tuple[Intrinsics, Distortion]] | None = None,
    robust_loss: str | None = None,
    robust_scale_px: float = 1.0,
    outlier_k_sigma: float | None = None,
    max_iterations: int = 100,
    cross_validation_groups: int = DEFAULT_CV_GROUPS,
) -> RigCalibrationResult:
    """Calibrate N >= 2 cameras that see a planar target at unknown poses.

    Parameters
    ----------
    object_points : list (one per camera) of lists (one per rig view) of (N, 3) arrays or None
        Target points (metres, target frame) camera k saw in view i; None when
        it did not see the board then. Every camera's list has the same length
        (one entry per rig view, i.e. per capture instant).
    image_points : same layout, (N, 2) arrays or None
        Pixels, ``(0, 0)`` the centre of the top-left pixel.
    image_sizes : (width, height) or one per camera
    camera_names : sequence of str, optional
        Default ``cam0, cam1, ...``; camera 0 is the rig frame.
    model : str or one per camera
        Distortion model (``calibrate_planar``'s).
    fix : names, or one list of names per camera
        Parameters held fixed (``calibrate_planar``'s ``fix``).
    known_cameras : {camera index: (Intrinsics, Distortion)}, optional
        Already calibrated cameras: their intrinsics and distortion are held.
    robust_loss, robust_scale_px, max_iterations
        As :func:`~camcal_ros.core.calibrate.calibrate_planar`.
    outlier_k_sigma : float, optional
        Reject corners beyond ``k`` times the robust noise estimate, iteratively,
        in each camera's own solve and in the joint one (``k = 4`` flags 0.03 %
        of Gaussian inliers); each camera's ``outliers`` lists its rejections.
    cross_validation_groups : int
        Jackknife groups (module notes); 0 skips the cross-validated sigma.

    Returns
    -------
    RigCalibrationResult
        ``mode == "planar"``.

    Raises
    ------
    InvalidInputError, InsufficientDataError, ConfigurationError
        Malformed lists, a camera with too few views (the message names it).
    DegenerateGeometryError
        A camera shares no view (directly or through others) with camera 0.
    ConvergenceError
        The joint solve diverged.
    """
    K, V = _check_rig_lists(object_points, image_points, "calibrate_rig_planar")
    names = _names(camera_names, K)
    sizes = _image_sizes(image_sizes, K)
    models = _per_camera(model, K, "model", "plumb_bob")
    fixes = _per_camera_fix(fix, K)
    counts = [len(o) for o in object_points]
    if len(set(counts)) != 1:
        raise InvalidInputError(
            f"the cameras {list(names)} have {counts} views: every camera needs one entry per rig view "
            "(None where it did not see the board)"
        )

    # 1. every camera on its own
    singles: list[CalibrationResult] = []
    poses: list[dict[int, np.ndarray]] = []
    for k in range(K):
        seen = [i for i in range(V) if object_points[k][i] is not None and image_points[k][i] is not None]
        if not seen:
            raise InsufficientDataError(f"camera {names[k]!r} saw the target in none of the {V} views")
        m, f, initial = _known_camera_options(known_cameras, k, models[k], fixes[k])
        try:
            single = calibrate_planar(
                [object_points[k][i] for i in seen],
                [image_points[k][i] for i in seen],
                sizes[k],
                model=m,
                fix=f,
                robust_loss=robust_loss,
                robust_scale_px=robust_scale_px,
                outlier_k_sigma=outlier_k_sigma,
                max_iterations=max_iterations,
                **initial,
            )
        except CalibrationError as exc:
            raise _reraise(exc, names[k]) from exc
        singles.append(single)
        poses.append({seen[j]: T for j, T in zip(single.views_used, single.T_camera_target)})

    # 2. relative poses and board poses
    T_cam0_camk = _initial_relative_poses(names, poses)
    views = sorted(set().union(*[set(p) for p in poses]))
    T_cam0_target = []
    for i in views:
        k = min(c for c in range(K) if i in poses[c])
        T_cam0_target.append(T_cam0_camk[k] @ poses[k][i])

    # 3. pack: camera k in slots [k N, (k + 1) N) of every view
    N = max(len(np.asarray(object_points[k][i])) for k in range(K) for i in poses[k])
    obj = np.zeros((len(views), K * N, 3))
    img = np.zeros((len(views), K * N, 2))
    mask = np.zeros((len(views), K * N), dtype=bool)
    for row, i in enumerate(views):
        for k in range(K):
            if i not in poses[k]:
                continue
            o = np.asarray(object_points[k][i], dtype=float)
            if o.shape[-1] == 2:
                o = np.column_stack([o, np.zeros(len(o))])
            sl = slice(k * N, k * N + len(o))
            obj[row, sl] = o.reshape(-1, 3)
            img[row, sl] = np.asarray(image_points[k][i], dtype=float).reshape(-1, 2)
            mask[row, sl] = True
    params = tuple(s.problem.bundle.camera for s in singles)
    problem = RigPlanarBundle(obj, img, mask, params, names)
    T_k0 = [invert_transform(T) for T in T_cam0_camk]
    state = RigPlanarState(
        tuple(np.concatenate([s.intrinsics.as_array(), s.distortion.as_array()]) for s in singles),
        np.stack([T[:3, :3] for T in T_k0]),
        np.stack([T[:3, 3] for T in T_k0]),
        np.stack([T[:3, :3] for T in T_cam0_target]),
        np.stack([T[:3, 3] for T in T_cam0_target]),
    )

    # 4. the joint solve and its uncertainty
    problem, sol, outliers = _solve(
        problem, state, robust_loss, robust_scale_px, max_iterations, outlier_k_sigma, np.asarray(views)
    )
    final = sol.state
    unc = estimate_uncertainty(problem, sol)

    def relative(st: RigPlanarState) -> list[np.ndarray]:
        return [invert_transform(make_transform(st.R_cam_cam0[k], st.t_cam_cam0[k])) for k in range(K)]

    T_A = [make_transform(final.R_cam_cam0[k], final.t_cam_cam0[k]) for k in range(K)]
    offsets: list[int | None] = [None] + [problem.extrinsic_offset(k) for k in range(1, K)]
    relative_std = _relative_stds(unc.covariance, T_A, offsets)
    cv_std: dict = {}
    G = 0
    n_groups = min(cross_validation_groups, len(views))
    if n_groups >= _MIN_CV_GROUPS:
        groups = _cv_groups(np.zeros(len(views), dtype=int), n_groups)
        cv_std, G = _jackknife(problem, final, groups, relative, robust_loss, robust_scale_px)

    T_board = list(make_transform(final.R_cam0_target, final.t_cam0_target))
    cameras = tuple(
        _camera_result(problem, sol, unc, k, "planar", sizes[k], views, [T_A[k] @ T for T in T_board], {}, outliers)
        for k in range(K)
    )
    return _rig_result(
        "planar",
        names,
        cameras,
        problem,
        sol,
        unc,
        relative(final),
        relative_std,
        cv_std,
        G,
        T_cam0_target=tuple(T_board),
        views_used=tuple(views),
    )


def _offset(result: CalibrationResult, camera_on_tracked: bool) -> np.ndarray:
    """The target offset a known-pose result holds (``T_world_target`` or ``T_tracked_target``)."""
    T = result.T_world_target if camera_on_tracked else result.T_tracked_target
    assert T is not None  # calibrate_known_poses always sets its mode's offset
    return T


def _image_sizes(image_sizes, K: int) -> list[tuple[int, int]]:
    sizes = np.asarray(image_sizes, dtype=float)
    if sizes.shape == (2,):
        sizes = np.tile(sizes, (K, 1))
    if sizes.shape != (K, 2) or not np.all(sizes > 0):
        raise InvalidInputError(f"image_sizes must be (width, height) or one per camera ({K}), got {image_sizes!r}")
    return [(int(w), int(h)) for w, h in sizes]


def _rig_result(
    mode, names, cameras, problem, sol, unc, T_cam0_camk, pair_std: dict, pair_cv: dict, G, extra_message="", **extra
):
    K = len(names)
    relative_std = (None,) + tuple(pair_std[(0, k)][0] for k in range(1, K))
    cv_std = (None,) + tuple(pair_cv.get((0, k)) for k in range(1, K))
    transforms = tuple(
        RigTransform(
            names[a],
            names[b],
            _between(T_cam0_camk, a, b),
            pair_std[(a, b)][0],
            pair_cv.get((a, b)),
            pair_std[(a, b)][1],
        )
        for a, b in _pairs(K)
    )
    mask = problem.mask
    sq = np.where(mask, np.einsum("vnk,vnk->vn", sol.residuals, sol.residuals), 0.0)
    rms = math.sqrt(sq.sum() / max(int(mask.sum()), 1))
    converged = sol.status in ("cost", "gradient", "step")
    baselines = ", ".join(
        f"{names[k]} {1e3 * np.linalg.norm(T_cam0_camk[k][:3, 3]):.2f} ± {relative_std[k].baseline_mm:.2f} mm"
        for k in range(1, len(names))
    )
    message = (
        f"rig of {len(names)} cameras {'converged' if converged else 'NOT converged (' + sol.status + ')'} after "
        f"{sol.iterations} iterations; RMS {rms:.4f} px; baselines from {names[0]}: {baselines}."
    )
    n_outliers = sum(len(c.outliers) for c in cameras)
    if n_outliers:
        message += f" {n_outliers} outlier corners rejected."
    if unc.singular:
        message += " Some parameters are not determined by the data (singular information matrix)."
    message += extra_message
    return RigCalibrationResult(
        mode=mode,
        camera_names=tuple(names),
        cameras=cameras,
        T_cam0_camk=tuple(T_cam0_camk),
        relative_std=relative_std,
        cross_validated_std=cv_std,
        transforms=transforms,
        cv_groups=G,
        parameter_names=problem.shared_names,
        covariance=unc.covariance,
        rms_px=rms,
        rms_px_per_camera=tuple(c.rms_px for c in cameras),
        sigma_px=unc.sigma_px,
        n_points=unc.n_points,
        degrees_of_freedom=unc.degrees_of_freedom,
        iterations=sol.iterations,
        status=sol.status,
        success=converged,
        message=message,
        problem=problem,
        solution=sol,
        **extra,
    )


# --------------------------------------------------------------------------- known-pose rig


def calibrate_rig_known_poses(
    object_points,
    image_points,
    T_world_tracked,
    image_sizes,
    *,
    camera_on_tracked: bool = False,
    estimate_target_offset: bool = True,
    T_tracked_target=None,
    T_world_target=None,
    camera_names=None,
    model="plumb_bob",
    fix=(),
    known_cameras: Mapping[int, tuple[Intrinsics, Distortion]] | None = None,
    robust_loss: str | None = None,
    robust_scale_px: float = 1.0,
    outlier_k_sigma: float | None = None,
    max_iterations: int = 100,
    cross_validation_groups: int = DEFAULT_CV_GROUPS,
    pose_sigma_m="auto",
    pose_sigma_rad="auto",
) -> RigCalibrationResult:
    """Calibrate N >= 2 cameras into one frame through tracked poses.

    Eye-to-hand (default): static cameras, the target on the tracked frame;
    camera k sees ``p = T_camk_world T_world_tracked_j T_tracked_target p_target``.
    Eye-in-hand (``camera_on_tracked``): the cameras ride on the tracked frame
    and the target is fixed; ``p = T_camk_tracked inv(T_world_tracked_j)
    T_world_target p_target``. The target offset is shared by all cameras, so
    each camera's observations may come at any time: the cameras need not see
    the board together (non-overlapping rigs).

    Parameters
    ----------
    object_points, image_points : list (one per camera) of lists of arrays
        Each camera's own observations: (N, 3) target points (metres) and their
        (N, 2) pixels; the lists of different cameras need not align.
    T_world_tracked : list (one per camera) of lists of (4, 4) arrays
        The tracked frame's pose at each of that camera's observations (metres).
    image_sizes : (width, height) or one per camera
    camera_on_tracked : bool
        Eye-in-hand geometry.
    estimate_target_offset : bool
        Estimate the shared target offset (``T_tracked_target``, or
        ``T_world_target`` eye-in-hand); its start is the robust average of every
        camera's own hand-eye estimate, so each camera needs tracked rotations
        about two axes. False: the offset is the given one (identity by default).
    T_tracked_target, T_world_target : (4, 4) array, optional
        The known offset, or the start value when estimated.
    camera_names, model, fix, known_cameras, robust_loss, robust_scale_px, outlier_k_sigma, max_iterations,
    cross_validation_groups
        As :func:`calibrate_rig_planar`.
    pose_sigma_m, pose_sigma_rad : None, float or "auto"
        Noise of the tracked poses, 1-sigma per axis (metres, radians), exactly
        as :func:`~camcal_ros.core.calibrate.calibrate_known_poses` (its
        variance-component loop is the one run here): every observation gets a
        correction of its tracked pose with that Gaussian prior; ``"auto"``
        (default) estimates the sigma from the data and integrates the
        covariance over its posterior; both None (or 0): exact poses. Every
        sigma reported (per camera, ``T_camk_world`` in ``std``, each
        camera-to-camera transform, formal and jackknife) then includes the
        pose noise. Each observation's pose is taken as its own measurement:
        observations of several cameras at one instant (one tracked pose) get
        independent corrections, although they share one error. That errs on
        the safe side for the camera-to-camera transform (a shared error moves
        both cameras alike): on a simulated stereo pair seeing every board
        together its sigma came out ~1.3x too large (truth within 2 sigma for
        all of 60 components, test_rig.py). Outliers (``outlier_k_sigma``) are
        rejected in a first solve with exact poses, before the pose noise is
        modelled.

    Returns
    -------
    RigCalibrationResult
        ``mode`` ``"known_poses"`` (``T_camera_world`` per camera,
        ``T_tracked_target``) or ``"camera_on_tracked"`` (``T_camera_tracked``,
        ``T_world_target``).
    """
    K, _ = _check_rig_lists(object_points, image_points, "calibrate_rig_known_poses")
    pose_sigma = (_check_pose_sigma(pose_sigma_rad, "pose_sigma_rad"), _check_pose_sigma(pose_sigma_m, "pose_sigma_m"))
    names = _names(camera_names, K)
    sizes = _image_sizes(image_sizes, K)
    models = _per_camera(model, K, "model", "plumb_bob")
    fixes = _per_camera_fix(fix, K)
    if len(T_world_tracked) != K:
        raise InvalidInputError(f"T_world_tracked has {len(T_world_tracked)} cameras, object_points {K}")
    mode = "camera_on_tracked" if camera_on_tracked else "known_poses"
    offset_name = "T_world_target" if camera_on_tracked else "T_tracked_target"
    given = T_world_target if camera_on_tracked else T_tracked_target
    other = T_tracked_target if camera_on_tracked else T_world_target
    if other is not None:
        raise ConfigurationError(f"in {mode} mode the target offset is {offset_name}")

    def single(k: int, offset, estimate: bool) -> CalibrationResult:
        m, f, initial = _known_camera_options(known_cameras, k, models[k], fixes[k])
        return calibrate_known_poses(
            object_points[k],
            image_points[k],
            T_world_tracked[k],
            sizes[k],
            model=m,
            fix=f,
            estimate_target_offset=estimate,
            camera_on_tracked=camera_on_tracked,
            robust_loss=robust_loss,
            robust_scale_px=robust_scale_px,
            outlier_k_sigma=outlier_k_sigma,
            max_iterations=max_iterations,
            # a start only: the joint solve models the pose noise
            pose_sigma_m=None,
            pose_sigma_rad=None,
            cross_validate=False,
            **{offset_name: offset},
            **initial,
        )

    # every camera on its own; one whose poses cannot fix the target offset by
    # themselves (too few, or one rotation axis) starts from the others' offset:
    # the joint solve needs only that the rig as a whole determines it
    found: dict[int, CalibrationResult] = {}
    deferred: list[tuple[int, CalibrationError]] = []
    for k in range(K):
        if len(T_world_tracked[k]) != len(object_points[k]):
            raise InvalidInputError(
                f"camera {names[k]!r}: {len(object_points[k])} observations but {len(T_world_tracked[k])} tracked poses"
            )
        try:
            found[k] = single(k, given, estimate_target_offset)
        except (DegenerateGeometryError, InsufficientDataError) as exc:
            if not estimate_target_offset:
                raise _reraise(exc, names[k]) from exc
            deferred.append((k, exc))
        except CalibrationError as exc:
            raise _reraise(exc, names[k]) from exc
    if not found:
        first, cause = deferred[0]
        raise DegenerateGeometryError(
            f"no camera's tracked poses determine the target offset {offset_name} on their own (camera "
            f"{names[first]!r}: {cause}); rotate the tracked frame about two axes in front of at least one camera, "
            "or pass the offset and estimate_target_offset=False"
        ) from cause
    B_own = [_offset(found[k], camera_on_tracked) for k in sorted(found)]
    R_B, t_B, _ = robust_average_pose(np.stack([B[:3, :3] for B in B_own]), np.stack([B[:3, 3] for B in B_own]))
    for k, _exc in deferred:
        try:
            found[k] = single(k, make_transform(R_B, t_B), False)
        except CalibrationError as exc:
            raise _reraise(exc, names[k]) from exc
    singles = [found[k] for k in range(K)]

    A_of = (lambda s: s.T_camera_tracked) if camera_on_tracked else (lambda s: s.T_camera_world)

    # pack every camera's used observations as rows
    rows = [(k, j) for k in range(K) for j in singles[k].views_used]
    N = max(len(np.asarray(object_points[k][j])) for k, j in rows)
    M = len(rows)
    obj, img = np.zeros((M, N, 3)), np.zeros((M, N, 2))
    mask = np.zeros((M, N), dtype=bool)
    X = np.zeros((M, 4, 4))
    for r, (k, j) in enumerate(rows):
        o = np.asarray(object_points[k][j], dtype=float)
        if o.shape[-1] == 2:
            o = np.column_stack([o, np.zeros(len(o))])
        obj[r], mask[r] = _pad(o.reshape(-1, 3), N, 3)
        img[r], _ = _pad(np.asarray(image_points[k][j], dtype=float).reshape(-1, 2), N, 2)
        T = np.asarray(T_world_tracked[k][j], dtype=float)
        X[r] = invert_transform(T) if camera_on_tracked else T
    camera_index = np.array([k for k, _ in rows])
    params = tuple(s.problem.bundle.camera for s in singles)
    problem = RigChainBundle(
        obj,
        img,
        mask,
        camera_index,
        X[:, :3, :3],
        X[:, :3, 3],
        params,
        names,
        estimate_B=estimate_target_offset,
        A_name="tracked" if camera_on_tracked else "world",
        B_name=offset_name,
        X_is_inverse=camera_on_tracked,
    )
    A0 = [A_of(s) for s in singles]
    state = RigChainState(
        tuple(np.concatenate([s.intrinsics.as_array(), s.distortion.as_array()]) for s in singles),
        np.stack([A[:3, :3] for A in A0]),
        np.stack([A[:3, 3] for A in A0]),
        R_B,
        t_B,
    )
    obs_index = np.array([j for _, j in rows])
    problem, sol, outliers = _solve(
        problem, state, robust_loss, robust_scale_px, max_iterations, outlier_k_sigma, obs_index
    )
    pose_fields: dict = {"pose_noise": "exact", "pose_sigma_m": 0.0, "pose_sigma_rad": 0.0}
    pixel_noise_px = None
    pose_message = ""
    if any(sigma is not None for sigma in pose_sigma):
        options = dict(_solve_options(robust_loss, robust_scale_px, None, None, max_iterations, 1e-10))
        solved, pose_fields, pixel_noise_px = _solve_pose_noise(
            problem, sol.state, list(range(M)), pose_sigma, dict(options, min_points_per_view=1)
        )
        problem, sol = solved.problem, solved.solution
        pose_message = _pose_noise_message(pose_fields)
    final = sol.state
    unc = estimate_uncertainty(problem, sol, pixel_noise_px, _pose_noise_prior(pose_fields, pixel_noise_px))

    def relative(st: RigChainState) -> list[np.ndarray]:
        A = [make_transform(st.R_A[k], st.t_A[k]) for k in range(K)]
        return [A[0] @ invert_transform(A[k]) for k in range(K)]

    T_A = [make_transform(final.R_A[k], final.t_A[k]) for k in range(K)]
    relative_std = _relative_stds(unc.covariance, T_A, [problem.A_offset(k) for k in range(K)])
    cv_std: dict = {}
    G = 0
    n_groups = min(cross_validation_groups, min(int(np.sum(camera_index == k)) for k in range(K)))
    if n_groups >= _MIN_CV_GROUPS:
        cv_std, G = _jackknife(
            problem, final, _cv_groups(camera_index, n_groups), relative, robust_loss, robust_scale_px
        )
    T_B = make_transform(final.R_B, final.t_B)
    R_Xc, t_Xc = problem.corrected_X(final.delta if problem.has_view_blocks else None)
    X_used = make_transform(R_Xc, t_Xc)  # (M, 4, 4): the tracked poses as the solve corrected them
    cameras = []
    for k in range(K):
        own = np.flatnonzero(camera_index == k)
        T_target = {int(r): T_A[k] @ X_used[r] @ T_B for r in own}
        transforms = (
            {"T_camera_tracked": T_A[k], "T_world_target": T_B}
            if camera_on_tracked
            else {"T_camera_world": T_A[k], "T_tracked_target": T_B}
        )
        cameras.append(
            _camera_result(
                problem,
                sol,
                unc,
                k,
                mode,
                sizes[k],
                obs_index,
                [T_target.get(r, np.eye(4)) for r in range(M)],
                transforms,
                outliers,
            )
        )
    extra: dict = (
        {"T_camera_tracked": tuple(T_A), "T_world_target": T_B}
        if camera_on_tracked
        else {"T_camera_world": tuple(T_A), "T_tracked_target": T_B}
    )
    extra.update(
        pose_noise=pose_fields["pose_noise"],
        pose_sigma_m=pose_fields["pose_sigma_m"],
        pose_sigma_rad=pose_fields["pose_sigma_rad"],
        variance_components=_jsonable(pose_fields.get("variance_components")),
    )
    return _rig_result(
        mode,
        names,
        tuple(cameras),
        problem,
        sol,
        unc,
        relative(final),
        relative_std,
        cv_std,
        G,
        extra_message=pose_message,
        **extra,
    )


# --------------------------------------------------------------------------- gates


def rig_gate_failures(result: RigCalibrationResult, max_baseline_std_mm: float | None) -> list[str]:
    """Every rig gate ``result`` fails, as sentences (empty: good enough).

    ``max_baseline_std_mm`` (mm; ``gates.max_baseline_std_mm``) bounds each
    baseline's 1-sigma, the larger of the formal and the cross-validated one:
    the formal sigma assumes the noise model holds, the jackknife does not (it
    sees a bad view or a non-rigid mount). None or 0 disables the gate.
    """
    failed = []
    if not result.success:
        failed.append(f"the rig solve did not converge: {result.message}")
    if not max_baseline_std_mm:
        return failed
    for k in range(1, result.n_cameras):
        stds = [s.baseline_mm for s in (result.relative_std[k], result.cross_validated_std[k]) if s is not None]
        worst = max(stds) if stds else math.inf
        if not math.isfinite(worst) or worst > max_baseline_std_mm:
            failed.append(
                f"baseline {result.camera_names[0]}->{result.camera_names[k]} uncertainty {worst:.3f} mm exceeds "
                f"gates.max_baseline_std_mm {max_baseline_std_mm:g} mm: add views both cameras see, tilted and spread "
                "over the shared field of view, and check that the captures are simultaneous"
            )
    return failed
