"""The outcome of a calibration, as one frozen value.

Conventions
-----------
Residuals are ``projected - observed`` pixels, one row per observed 2-D point
that took part in the final solve. ``rms_px`` is per 2-D point (OpenCV's
``calibrateCamera`` convention), ``sqrt(mean(du^2 + dv^2))``; mrcal's figure is
per measured coordinate, ``rms_px_per_coordinate = rms_px / sqrt(2)``.

Uncertainty: ``covariance = sigma^2 (J^T J)^-1`` restricted to the shared
parameters named in ``parameter_names`` (intrinsics, distortion, board warp,
hand-eye transforms), with the per-view target poses marginalised out
(Schur complement), and ``sigma^2 = SSR / (2 N - P)`` estimated from the
residuals (``P`` counts every free parameter, poses included). Poses of
transforms are perturbed on the left: ``R <- exp([w]x) R``, ``t <- t + dt``,
so ``<name>.rx, .ry, .rz`` are radians about the axes of the transform's
*destination* frame and ``<name>.tx, .ty, .tz`` metres.

Known poses with noise: when the tracked poses are modelled as noisy
(``pose_noise`` ``"fixed"`` or ``"auto"``), every view also has a correction of
its tracked pose with a Gaussian prior of ``pose_sigma_rad`` / ``pose_sigma_m``
per axis; the covariance then holds the pose noise too (the corrections are
marginalised like planar poses), ``sigma_px`` is the image group's variance
component and ``degrees_of_freedom`` counts the 6V prior pseudo-observations
(``2N - P_shared``). See :mod:`camcal_ros.core.bundle` for the correction's
frames. With ``"auto"`` the estimated sigmas are not plugged in as if exact:
the covariance (and ``std``, ``pose_std``) is integrated over their posterior
(:func:`camcal_ros.core.uncertainty.pose_noise_posterior`), which widens it
where few views leave them uncertain and vanishes with many.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .intrinsics import Distortion, Intrinsics


def _frozen(array) -> np.ndarray | None:
    if array is None:
        return None
    out = np.array(array, dtype=float)
    out.setflags(write=False)
    return out


def jsonable(value, strict: bool = True):
    """``value`` as JSON-able Python values: the one encoder of the package.

    numpy arrays and scalars become lists and numbers, tuples and sets lists,
    non-finite floats ``None`` (JSON has no NaN or inf), dict keys strings.
    Anything else raises ``TypeError`` (``strict``) or becomes ``str(value)``
    (status documents with enums and paths).
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist(), strict)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v, strict) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [jsonable(v, strict) for v in value]
    if strict:
        raise TypeError(f"cannot serialise {type(value).__name__}")
    return str(value)


_jsonable = jsonable  # the old private name


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A solved calibration.

    Attributes
    ----------
    intrinsics : Intrinsics
        Pixels.
    distortion : Distortion
    image_size : (int, int)
        ``(width, height)`` in pixels.
    mode : str
        ``"planar"`` (target poses unknown), ``"known_poses"`` (tracked target,
        static camera: eye-to-hand) or ``"camera_on_tracked"`` (camera on the
        tracked frame, static target: eye-in-hand).
    rms_px : float
        Per 2-D point RMS reprojection error of the inliers, pixels.
    per_view_rms_px : (V,) array
        Per-view RMS (per 2-D point) over ``views_used``, in that order.
    residuals : (N, 2) array
        ``projected - observed`` pixels of every inlier point.
    residual_view : (N,) int array
        Input view index of each residual row.
    residual_point : (N,) int array
        Index of the point within its input view.
    parameter_names : tuple of str
        Names of the shared free parameters, the order of ``covariance``.
    covariance : (P, P) array
        ``sigma^2 (J^T J)^-1`` of those parameters, poses marginalised out.
    std : dict
        Standard deviation of each name in ``parameter_names`` (same units):
        the formal one, from the pixel noise (and pose noise) alone; ``inf``
        for a parameter the data do not determine (``std_undetermined``).
    std_cross_validation : dict
        Cross-validated standard deviation of the same names
        (:mod:`camcal_ros.core.cross_validation`: the grouped leave-views-out
        jackknife), which also sees what varies between views beyond pixel
        noise (board warp, model misfit, corner bias); empty when not computed
        (``cross_validation["reason"]`` says why), NaN where it failed.
    cross_validation : dict
        How it was computed: ``method``, ``groups``, ``views``, ``failed``, ``reason``.
    std_undetermined : tuple of str
        Parameters in the null space of the information matrix (singular):
        their std is ``inf``; fix them or add views that constrain them.
    model_diagnostics : dict
        Model-error check (:func:`camcal_ros.core.residual_diagnostics.diagnose_solution`):
        residuals binned over the image (``image``) and the board (``board``)
        with the chi-square test of their mean structure, the ``radial``
        profile, likelihood-ratio ``tests`` of board warp and of the next richer
        lens model, and ``advice`` (sentences, also in ``message``); empty when
        not computed.
    projection_uncertainty : dict
        :func:`camcal_ros.core.projection_uncertainty.projection_uncertainty_grid`:
        ``std_px`` (rows, columns) worst-direction 1-sigma reprojection
        uncertainty at pixel centres ``u`` (columns,), ``v`` (rows,) for a point
        ``distance_m`` in front of the camera (the median target depth), and
        ``what`` it includes; empty when not computed.
    pose_std : dict
        Summary of the per-view pose uncertainty: ``"rotation_rad"`` and
        ``"translation_m"`` (V,) lists (root of the trace of each 3x3 block),
        and their medians; planar: of the target poses; known poses with noise:
        of the corrected tracked poses; empty when the poses are taken as exact.
    sigma_px : float
        Estimated noise per measured coordinate, ``sqrt(SSR / (2N - P))``
        (known poses with noise: ``SSR / redundancy`` of the image residuals).
    n_points, n_parameters, degrees_of_freedom : int
        Inlier 2-D points, free parameters (poses and pose corrections
        included), ``2N - P`` (plus 6V prior pseudo-observations with pose noise).
    T_camera_world : (4, 4) array or None
        Known-pose mode: maps world points into the camera frame.
    T_tracked_target : (4, 4) array or None
        Known-pose mode: the target in the tracked frame (given or estimated).
    T_camera_tracked, T_world_target : (4, 4) array or None
        ``camera_on_tracked`` mode.
    T_camera_target : list of (4, 4) arrays
        Per used view (``views_used`` order): estimated in planar mode, implied by
        the known poses otherwise.
    board_warp : (2,) array or None
        mrcal-style board flex (metres), ``z += c_x (1 - x^2) + c_y (1 - y^2)``
        over the board extent normalised to ``[-1, 1]``; None if not estimated.
    pose_noise : str
        Known-pose modes: ``"exact"`` (the tracked poses are taken as exact),
        ``"fixed"`` (noise of the stated sigmas) or ``"auto"`` (sigmas estimated
        from the data); ``""`` in planar mode.
    pose_sigma_m, pose_sigma_rad : float or None
        1-sigma per axis of the tracked poses' translation (metres, world frame)
        and rotation (radians, about the tracked frame's origin) used in the
        solve: stated, or estimated with ``"auto"``; 0 with ``"exact"``, None in
        planar mode.
    pose_corrections : (V, 6) array or None
        Estimated correction of each used view's tracked pose (``views_used``
        order): rotation vector (rad, world axes, about the tracked frame's
        origin) and translation (m, world frame), taking the measured
        ``T_world_tracked`` to the estimate ``[exp([w]x) R, t + tau]``.
    variance_components : dict
        With pose noise: ``sigma_px``, ``pose_sigma_rad``, ``pose_sigma_m`` (the
        latest estimates), the ``redundancy_*`` of the image, rotation and
        translation groups, ``iterations`` and ``converged`` of the variance-
        component iteration; empty otherwise. With ``"auto"`` also
        ``pose_sigma_rad_interval`` / ``pose_sigma_m_interval`` (2.5 % and
        97.5 % posterior quantiles of each estimated sigma, rad / m),
        ``std_inflation`` (the largest ratio of a reported std to the one with
        the estimates plugged in) and ``posterior_evaluations``.
    iterations : int
        Levenberg-Marquardt iterations of the final solve (summed over outlier rounds).
    status : str
        Why the solver stopped: ``"cost"``, ``"step"``, ``"gradient"`` (converged)
        or ``"max_iterations"``.
    success : bool
    message : str
    views_used : tuple of int
        Input indices of the views in the solve.
    views_rejected : tuple of (int, str)
        Input index and reason of each dropped view.
    outliers : tuple of (int, int, float)
        ``(view, point, residual_px)`` of each rejected corner.
    robust_loss : str or None
        ``"huber"``, ``"cauchy"`` or None (plain least squares).
    robust_scale_px : float or None
    problem : object
        The solved problem (inputs and solution state), kept so uncertainty can
        be recomputed; not serialised, not compared.
    """

    intrinsics: Intrinsics
    distortion: Distortion
    image_size: tuple[int, int]
    mode: str
    rms_px: float
    per_view_rms_px: np.ndarray
    residuals: np.ndarray
    residual_view: np.ndarray
    residual_point: np.ndarray
    parameter_names: tuple[str, ...]
    covariance: np.ndarray
    std: dict
    pose_std: dict
    sigma_px: float
    n_points: int
    n_parameters: int
    degrees_of_freedom: int
    T_camera_target: list
    T_camera_world: np.ndarray | None = None
    T_tracked_target: np.ndarray | None = None
    T_camera_tracked: np.ndarray | None = None
    T_world_target: np.ndarray | None = None
    board_warp: np.ndarray | None = None
    pose_noise: str = ""
    pose_sigma_m: float | None = None
    pose_sigma_rad: float | None = None
    pose_corrections: np.ndarray | None = None
    variance_components: dict = field(default_factory=dict)
    iterations: int = 0
    status: str = ""
    success: bool = True
    message: str = ""
    views_used: tuple[int, ...] = ()
    views_rejected: tuple[tuple[int, str], ...] = ()
    outliers: tuple[tuple[int, int, float], ...] = ()
    robust_loss: str | None = None
    robust_scale_px: float | None = None
    std_cross_validation: dict = field(default_factory=dict)
    cross_validation: dict = field(default_factory=dict)
    std_undetermined: tuple[str, ...] = ()
    model_diagnostics: dict = field(default_factory=dict)
    projection_uncertainty: dict = field(default_factory=dict)
    problem: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in (
            "per_view_rms_px",
            "residuals",
            "covariance",
            "T_camera_world",
            "T_tracked_target",
            "T_camera_tracked",
            "T_world_target",
            "board_warp",
            "pose_corrections",
        ):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        for name in ("residual_view", "residual_point"):
            arr = np.array(getattr(self, name), dtype=int)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "T_camera_target", [_frozen(T) for T in self.T_camera_target])
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def rms_px_per_coordinate(self) -> float:
        """RMS per measured coordinate (mrcal's convention): ``rms_px / sqrt(2)``."""
        return self.rms_px / math.sqrt(2.0)

    @property
    def rejected(self) -> tuple[tuple[int, int, float], ...]:
        """Alias of :attr:`outliers`."""
        return self.outliers

    @property
    def std_for_gates(self) -> dict:
        """Per name, the larger of the formal and the cross-validated std: what a
        quality gate on an uncertainty should judge (the formal one alone is
        1.3-12x too small on real images)."""
        out = dict(self.std)
        for name, value in self.std_cross_validation.items():
            if name in out and value > out[name]:  # NaN (a failed jackknife) keeps the formal one
                out[name] = value
        return out

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return self.intrinsics.K

    def covariance_for_noise(self, observed_pixel_noise_px: float) -> np.ndarray:
        """Covariance for a stated per-coordinate pixel noise instead of the estimate.

        ``covariance`` uses ``sigma_px`` estimated from the residuals; with a known
        detector noise (pixels, per coordinate) the covariance scales by
        ``(noise / sigma_px)^2``. With pose noise modelled the pose part scales
        alike (the prior weights stay those of the solve); to assume another
        pose noise, calibrate again with ``pose_sigma_m`` / ``pose_sigma_rad``.
        With ``"auto"`` this scales the integrated covariance as a whole;
        ``problem.uncertainty(noise)`` integrates again for that noise (the
        spread of the estimate over the pose sigmas does not scale with it).
        """
        if self.sigma_px <= 0:
            raise ValueError("sigma_px is zero (a perfect fit); the covariance cannot be rescaled")
        return self.covariance * (float(observed_pixel_noise_px) / self.sigma_px) ** 2

    def to_dict(self) -> dict:
        """JSON-able dict of every value (the CLI's JSON report).

        Arrays become nested lists, non-finite floats become None; the
        ``problem`` is left out.
        """
        out = {
            "mode": self.mode,
            "image_size": list(self.image_size),
            "intrinsics": {
                "fx": self.intrinsics.fx,
                "fy": self.intrinsics.fy,
                "cx": self.intrinsics.cx,
                "cy": self.intrinsics.cy,
                "skew": self.intrinsics.skew,
            },
            "K": self.intrinsics.K,
            "distortion": {
                "model": self.distortion.model,
                "coefficients": list(self.distortion.coefficients),
                "names": list(self.distortion.names),
            },
            "rms_px": self.rms_px,
            "rms_px_per_coordinate": self.rms_px_per_coordinate,
            "per_view_rms_px": self.per_view_rms_px,
            "residuals": self.residuals,
            "residual_view": self.residual_view,
            "residual_point": self.residual_point,
            "parameter_names": list(self.parameter_names),
            "covariance": self.covariance,
            "std": dict(self.std),
            "std_cross_validation": dict(self.std_cross_validation),
            "cross_validation": dict(self.cross_validation),
            "std_undetermined": list(self.std_undetermined),
            "model_diagnostics": dict(self.model_diagnostics),
            "projection_uncertainty": dict(self.projection_uncertainty),
            "pose_std": dict(self.pose_std),
            "sigma_px": self.sigma_px,
            "n_points": self.n_points,
            "n_parameters": self.n_parameters,
            "degrees_of_freedom": self.degrees_of_freedom,
            "T_camera_world": self.T_camera_world,
            "T_tracked_target": self.T_tracked_target,
            "T_camera_tracked": self.T_camera_tracked,
            "T_world_target": self.T_world_target,
            "T_camera_target": list(self.T_camera_target),
            "board_warp": self.board_warp,
            "pose_noise": self.pose_noise,
            "pose_sigma_m": self.pose_sigma_m,
            "pose_sigma_rad": self.pose_sigma_rad,
            "pose_corrections": self.pose_corrections,
            "variance_components": dict(self.variance_components),
            "iterations": self.iterations,
            "status": self.status,
            "success": self.success,
            "message": self.message,
            "views_used": list(self.views_used),
            "views_rejected": [list(v) for v in self.views_rejected],
            "outliers": [list(o) for o in self.outliers],
            "robust_loss": self.robust_loss,
            "robust_scale_px": self.robust_scale_px,
        }
        return jsonable(out)
