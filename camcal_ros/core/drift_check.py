"""Is a deployed calibration still good? A statistical drift check on new views.

The deployed calibration (intrinsics, distortion, in known-pose mode the
extrinsic, its covariance ``Sigma`` and its noise estimate ``sigma_px``) is held
fixed and scored on new views of the target. Two kinds of test, one family:

**Residuals** (``"residuals"``). The new views' reprojection residuals
``r = observed - predicted`` (stacked, ``(2N,)``) are, under "nothing changed",

    r = J d + e,   d ~ N(0, Sigma),   e ~ N(0, D)

where ``J`` is the Jacobian of the predicted pixels with respect to the
deployed parameters (the calibration's own error ``d`` propagates into every
prediction: ``J Sigma J^T``) and ``D`` is block-diagonal per view:
``sigma_px^2 I`` plus, when the tracked poses were modelled as noisy, the new
views' own tracker noise propagated the same way. In planar mode every view's
board pose is a nuisance parameter (columns ``J_p``, free). The statistic is the
generalised-least-squares residual (Rao 1973, 4a; the nuisance poses profiled out)

    X^2 = min_p (r - J_p p)^T M^-1 (r - J_p p),   M = D + J Sigma J^T,

computed without forming ``M`` (Woodbury, with ``J Sigma^(1/2)`` from central
differences one standard deviation along each principal axis of ``Sigma``).
Its degrees of freedom are ``2N`` (known poses) or ``2N - 6V`` (planar). Because
``sigma_px`` was itself estimated with ``nu`` degrees of freedom,
``(X^2 / dof)`` is compared with ``F(dof, nu)``, not ``chi2(dof) / dof``: with a
few thousand residuals on each side the difference matters. The null hypothesis
is "the new views' noise is at most ``noise_tolerance`` times ``sigma_px``": the
statistic is ``X^2 / (dof tau^2)``, and the parameter groups below use the new
views' own noise level, clipped to ``[1, tau] sigma_px``.

**Parameter groups** (``"focal"``, ``"principal_point"``, ``"distortion"``, and
in the known-pose modes ``"position"`` and ``"orientation"``). The same solver
that made the calibration re-estimates every free parameter *on the new views
alone* (starting from the deployed values, with the deployed fixed parameters,
target offset and pose noise held). New and deployed estimates are independent,
so the change ``delta_g`` of group ``g`` has covariance
``C_g = Sigma_g + Sigma_new_g`` and ``delta_g^T C_g^-1 delta_g / k_g`` is
``F(k_g, nu)`` under "nothing changed". ``Sigma_new`` is the re-estimate's
covariance for the deployed ``sigma_px`` (the new views alone may be too few to
estimate the noise). The camera's position is its centre ``-R^T t`` in the
world (eye-to-hand) or tracked (eye-in-hand) frame, millimetres; its
orientation the rotation vector ``log(R_new R_old^T)`` in the camera frame,
degrees (the solver's left perturbation, :mod:`camcal_ros.core.result`).

**False alarms.** Every test gives a p-value; the family (at most six tests) is
controlled with Holm's step-down procedure (Holm 1979) at the level ``alpha``: on an
unchanged camera the probability that *any* test reports drift is at most
``alpha`` (under the linearisation; ``bench/drift_power.py`` measures it). A
test's "sigma" is the normal-equivalent of its p-value, ``|z|`` with
``P(|Z| > |z|) = p`` (for one parameter: change over its standard deviation).

What is held and not tested: a board warp and an estimated target offset stay
at their deployed values (an estimated offset's uncertainty enters the
residual test, not a group); the skew, if free, enters the residual test only.

Verdicts: :attr:`Verdict.CONSISTENT`, :attr:`Verdict.DRIFT` (the message names
what moved and by how many sigma) and :attr:`Verdict.CANNOT_TELL` with a
:class:`CannotTell` reason code (no views, too few views, parameters not
determined by the new views).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import special, stats

from .deployed_calibration import DeployedCalibration
from .errors import CalibrationError, InvalidInputError
from .intrinsics import DISTORTION_COEFFICIENTS, Distortion, Intrinsics
from .projection import project
from .result import _jsonable
from .transforms import invert_transform, make_transform, matrix_to_rodrigues, rodrigues_to_matrix

__all__ = [
    "DEFAULT_ALPHA",
    "DEFAULT_MIN_VIEWS",
    "DEFAULT_NOISE_TOLERANCE",
    "CannotTell",
    "DeployedCalibration",
    "DriftCheckResult",
    "GroupTest",
    "Verdict",
    "check_drift",
    "check_views",
]

#: Family-wise false-alarm level: an unchanged camera is reported as drifted in
#: at most 1 check in 100.
DEFAULT_ALPHA = 0.01
#: Fewer new views than this: "cannot tell". Measured (bench/drift_power.py,
#: BENCHMARKS.md, 9x6 board, alpha 0.01): planar checks of 2 views alarm in 14 %
#: of unchanged cameras and of 3 views in 3 % (the re-estimate from so few views
#: is far from its linearisation); from 4 views on both modes hold alpha, and
#: known-pose checks already catch a 2 mm move or a 0.3 % focal change.
DEFAULT_MIN_VIEWS = 4

#: Corner noise of the new views up to this factor times the calibration's
#: ``sigma_px`` is not drift. Corner noise depends on the views (distance, tilt,
#: light, blur): with a few thousand residuals a 10 % difference is already 3-5
#: sigma of a test that assumes equal noise, and an unchanged camera would alarm.
#: A camera that moved or refocused shows systematic residuals far above it.
DEFAULT_NOISE_TOLERANCE = 1.25

#: Step (radians, metres) of the numerical pose Jacobian of planar views: small
#: against any board pose, far above double rounding at metre scale.
_POSE_STEP = 1e-6
#: Eigenvalues of a covariance below this fraction of the largest are dropped
#: (directions the calibration pinned exactly, e.g. a tied aspect).
_RANK_RTOL = 1e-12


class Verdict(str, enum.Enum):
    """Outcome of a drift check."""

    CONSISTENT = "consistent"
    DRIFT = "drift"
    CANNOT_TELL = "cannot_tell"


class CannotTell(str, enum.Enum):
    """Why a check could not decide (``DriftCheckResult.reason``)."""

    NONE = ""
    NO_VIEWS = "no_views"
    TOO_FEW_VIEWS = "too_few_views"
    NOT_DETERMINED = "not_determined"


# --------------------------------------------------------------------------- the result


@dataclass(frozen=True)
class GroupTest:
    """One test of the family.

    Attributes
    ----------
    group : str
        ``"residuals"``, ``"focal"``, ``"principal_point"``, ``"distortion"``,
        ``"position"`` or ``"orientation"``.
    names : tuple of str
        Parameters of the group (``residuals``: empty).
    change : tuple of float
        New minus deployed, in ``unit``: focal relative change per name (%),
        principal point px, distortion coefficients (unitless), position mm
        (world or tracked frame), orientation rotation vector (deg, camera
        frame); residuals: empty.
    std : tuple of float
        Standard deviation of each change under "nothing changed" (deployed
        and new uncertainty combined), same unit.
    magnitude : float
        One figure for the message: mean focal change (%), principal point shift
        (px), largest pixel displacement of the new points by the distortion
        change (px), camera displacement (mm), rotation angle (deg); residuals:
        RMS per 2-D point of the new views (px).
    unit : str
    statistic : float
        ``q / k``: the quadratic form over its degrees of freedom (``F``).
    dof : int
        ``k`` (residuals: ``2N`` or ``2N - 6V``).
    p_value, p_adjusted : float
        Under "nothing changed"; Holm-adjusted over the family.
    sigma : float
        Normal-equivalent of ``p_value`` (``|z|``).
    drifted : bool
        ``p_adjusted <= alpha``.
    """

    group: str
    names: tuple[str, ...]
    change: tuple[float, ...]
    std: tuple[float, ...]
    magnitude: float
    unit: str
    statistic: float
    dof: int
    p_value: float
    p_adjusted: float = math.nan
    sigma: float = math.nan
    drifted: bool = False

    def to_dict(self) -> dict:
        return _jsonable(
            {
                "group": self.group,
                "names": list(self.names),
                "change": list(self.change),
                "std": list(self.std),
                "magnitude": self.magnitude,
                "unit": self.unit,
                "statistic": self.statistic,
                "dof": self.dof,
                "p_value": self.p_value,
                "p_adjusted": self.p_adjusted,
                "sigma": self.sigma,
                "drifted": self.drifted,
            }
        )


@dataclass(frozen=True)
class DriftCheckResult:
    """Outcome of :func:`check_drift`.

    Attributes
    ----------
    verdict : Verdict
    message : str
        One line: "consistent ...", "recalibrate: the camera moved 4.1 mm (6.3σ)",
        or "cannot tell: ..." with what to do.
    reason : CannotTell
        Why the check could not decide (``CannotTell.NONE`` otherwise).
    alpha : float
        Family-wise false-alarm level (Holm).
    mode : str
        Mode the check ran in.
    n_views, n_points : int
        New views and 2-D points scored.
    rms_px : float
        RMS per 2-D point of the new views' residuals, deployed calibration held.
    expected_rms_px : float
        What it would be on average without drift (``sigma_px`` and the degrees
        of freedom; the calibration's own uncertainty not included).
    per_view_rms_px : (V,) array
    tests : tuple of GroupTest
        Every test run, ``residuals`` first.
    drifted : tuple of str
        Groups that drifted, largest sigma first.
    notes : tuple of str
        Tests that could not run, and why.
    estimate : dict
        The re-estimate on the new views (``CalibrationResult.to_dict()``
        without the residual tables); empty if it failed.
    """

    verdict: Verdict
    message: str
    reason: CannotTell
    alpha: float
    mode: str
    n_views: int
    n_points: int
    rms_px: float
    expected_rms_px: float
    per_view_rms_px: np.ndarray
    tests: tuple[GroupTest, ...] = ()
    drifted: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    estimate: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        arr = np.array(self.per_view_rms_px, dtype=float)
        arr.setflags(write=False)
        object.__setattr__(self, "per_view_rms_px", arr)

    @property
    def consistent(self) -> bool:
        return self.verdict is Verdict.CONSISTENT

    @property
    def level(self) -> str:
        """``"OK"`` (consistent), ``"WARN"`` (cannot tell) or ``"ERROR"`` (drift): the
        ``diagnostic_msgs/DiagnosticStatus`` level names, for ``/diagnostics``."""
        return {Verdict.CONSISTENT: "OK", Verdict.DRIFT: "ERROR"}.get(self.verdict, "WARN")

    def key_values(self) -> dict[str, str]:
        """Every figure as flat string key-values (``DiagnosticStatus.values``):
        ``verdict``, ``reason``, ``alpha``, ``n_views``, ``rms_px``, ... and per
        test ``<group>.magnitude`` / ``.unit`` / ``.sigma`` / ``.p_adjusted`` / ``.drifted``."""
        out = {
            "verdict": self.verdict.value,
            "reason": self.reason.value,
            "alpha": f"{self.alpha:g}",
            "mode": self.mode,
            "n_views": str(self.n_views),
            "n_points": str(self.n_points),
            "rms_px": f"{self.rms_px:.4g}",
            "expected_rms_px": f"{self.expected_rms_px:.4g}",
            "drifted": ",".join(self.drifted),
        }
        for t in self.tests:
            out[f"{t.group}.magnitude"] = f"{t.magnitude:.4g}"
            out[f"{t.group}.unit"] = t.unit
            out[f"{t.group}.sigma"] = f"{t.sigma:.3g}"
            out[f"{t.group}.p_adjusted"] = f"{t.p_adjusted:.3g}"
            out[f"{t.group}.drifted"] = str(t.drifted).lower()
        return out

    def test(self, group: str) -> GroupTest | None:
        """The test of ``group``, or None if it did not run."""
        return next((t for t in self.tests if t.group == group), None)

    def to_dict(self) -> dict:
        """JSON-able dict of every figure (``camcal check --report``)."""
        return _jsonable(
            {
                "verdict": self.verdict.value,
                "message": self.message,
                "reason": self.reason.value,
                "alpha": self.alpha,
                "correction": "holm",
                "mode": self.mode,
                "n_views": self.n_views,
                "n_points": self.n_points,
                "rms_px": self.rms_px,
                "expected_rms_px": self.expected_rms_px,
                "per_view_rms_px": self.per_view_rms_px,
                "tests": [t.to_dict() for t in self.tests],
                "drifted": list(self.drifted),
                "notes": list(self.notes),
                "estimate": self.estimate,
            }
        )


# --------------------------------------------------------------------------- prediction


@dataclass(frozen=True)
class _Views:
    """New views in solver form: per view (n_i, 3) target points, (n_i, 2) pixels,
    and (known poses) the tracked pose or (planar) the fitted ``T_camera_target``."""

    object_points: tuple[np.ndarray, ...]
    image_points: tuple[np.ndarray, ...]
    poses: tuple[np.ndarray, ...]

    @property
    def rows(self) -> list[slice]:
        out, start = [], 0
        for obj in self.object_points:
            out.append(slice(start, start + 2 * len(obj)))
            start += 2 * len(obj)
        return out


def _left(T: np.ndarray, w: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """``[exp([w]x) R, t + dt]``: the solver's left perturbation (core.result)."""
    if not np.any(w) and not np.any(dt):
        return T
    return make_transform(rodrigues_to_matrix(w) @ T[:3, :3], T[:3, 3] + dt)


class _Model:
    """Predicted pixels of the new views as a function of the deployed parameters."""

    def __init__(self, deployed: DeployedCalibration, views: _Views):
        self.deployed = deployed
        self.views = views
        self.dist_names = DISTORTION_COEFFICIENTS[deployed.distortion.model]

    def camera_to_target(self, view: int, ext: np.ndarray | None, offset: np.ndarray, pose=None) -> np.ndarray:
        """``T_camera_target`` of a view."""
        dep = self.deployed
        pose = self.views.poses[view] if pose is None else pose
        if dep.mode == "planar":
            return pose
        if dep.mode == "known_poses":
            return ext @ pose @ offset
        return ext @ invert_transform(pose) @ offset  # camera_on_tracked

    def predict(self, delta: Mapping[str, float] | None = None) -> np.ndarray:
        """Stacked ``(2N,)`` pixels ``(u0, v0, u1, v1, ...)``; ``delta`` perturbs named
        deployed parameters (``parameter_names`` convention, core.result)."""
        dep = self.deployed
        delta = delta or {}
        intr = dep.intrinsics
        if any(n in delta for n in ("fx", "fy", "cx", "cy", "skew")):
            intr = Intrinsics(*(getattr(intr, n) + delta.get(n, 0.0) for n in ("fx", "fy", "cx", "cy", "skew")))
        dist = dep.distortion
        if any(n in delta for n in self.dist_names):
            c = [v + delta.get(n, 0.0) for n, v in zip(self.dist_names, dist.coefficients)]
            dist = Distortion(dist.model, tuple(c))

        def moved(T, name):
            if T is None:
                return None
            w = np.array([delta.get(f"{name}.r{a}", 0.0) for a in "xyz"])
            dt = np.array([delta.get(f"{name}.t{a}", 0.0) for a in "xyz"])
            return _left(np.asarray(T), w, dt)

        ext = moved(dep.extrinsic, dep.extrinsic_name)
        offset = moved(dep.offset, dep.offset_name) if dep.offset_name else np.eye(4)
        out = []
        for i, obj in enumerate(self.views.object_points):
            T = self.camera_to_target(i, ext, offset)
            out.append(project(obj @ T[:3, :3].T + T[:3, 3], intr, dist).ravel())
        return np.concatenate(out)

    def predict_view(self, view: int, pose_delta: np.ndarray) -> np.ndarray:
        """``(2 n_view,)`` pixels of one view at the deployed parameters, its pose
        perturbed on the left by ``pose_delta`` ``(6,)`` (rotation vector, translation)."""
        dep = self.deployed
        pose = _left(self.views.poses[view], pose_delta[:3], pose_delta[3:])
        T = self.camera_to_target(view, dep.extrinsic, dep.offset, pose)
        obj = self.views.object_points[view]
        return project(obj @ T[:3, :3].T + T[:3, 3], dep.intrinsics, dep.distortion).ravel()

    def perturbable(self) -> list[int]:
        """Indices of the deployed parameters this model can perturb."""
        dep = self.deployed
        ok = {"fx", "fy", "cx", "cy", "skew", *self.dist_names}
        for name in (dep.extrinsic_name, dep.offset_name):
            if name:
                ok |= {f"{name}.{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz")}
        return [i for i, n in enumerate(dep.parameter_names) if n in ok]


def _sqrt_psd(cov: np.ndarray) -> np.ndarray:
    """``L`` with ``L L^T = cov`` (columns: principal axes scaled by their std)."""
    if cov.size == 0:
        return np.zeros((cov.shape[0], 0))
    lam, U = np.linalg.eigh(cov)
    keep = lam > _RANK_RTOL * max(float(lam.max()), 0.0)
    return U[:, keep] * np.sqrt(lam[keep])


def _directional(model: _Model, names: Sequence[str], L: np.ndarray) -> np.ndarray:
    """``J L`` by central differences one step of ``L``'s columns (``(2N, k)``)."""
    cols = []
    for k in range(L.shape[1]):
        step = dict(zip(names, L[:, k]))
        minus = {n: -v for n, v in step.items()}
        cols.append(0.5 * (model.predict(step) - model.predict(minus)))
    return np.column_stack(cols) if cols else np.zeros((sum(2 * len(o) for o in model.views.object_points), 0))


def _pose_columns(model: _Model, view: int, steps: np.ndarray) -> np.ndarray:
    """``J_pose diag(steps)`` of one view by central differences, ``(2 n_view, 6)``."""
    cols = []
    for k in range(6):
        d = np.zeros(6)
        d[k] = steps[k]
        cols.append(0.5 * (model.predict_view(view, d) - model.predict_view(view, -d)))
    return np.column_stack(cols)


def _residual_test(model: _Model, r: np.ndarray, planar: bool) -> tuple[float, int]:
    """The GLS residual statistic ``X^2`` and its degrees of freedom (module docstring)."""
    dep = model.deployed
    idx = model.perturbable()
    names = [dep.parameter_names[i] for i in idx]
    C = _directional(model, names, _sqrt_psd(dep.covariance[np.ix_(idx, idx)]))  # J Sigma^(1/2), (2N, k)
    s2 = dep.sigma_px**2
    rows = model.views.rows
    pose_sd = np.r_[np.full(3, dep.pose_sigma_rad), np.full(3, dep.pose_sigma_m)]
    noisy_poses = not planar and bool(np.any(pose_sd > 0))
    # D^-1 per view: s^-2 I, or by Woodbury with the tracker noise's columns T_v (D_v = s^2 I + T_v T_v^T)
    tracker = [_pose_columns(model, v, pose_sd) for v in range(len(rows))] if noisy_poses else []

    def d_inv(X: np.ndarray) -> np.ndarray:
        if not noisy_poses:
            return X / s2
        out = np.empty_like(X)
        for v, sl in enumerate(rows):
            Tv = tracker[v]
            small = s2 * np.eye(Tv.shape[1]) + Tv.T @ Tv
            out[sl] = (X[sl] - Tv @ np.linalg.solve(small, Tv.T @ X[sl])) / s2
        return out

    Dr = d_inv(r)
    DC = d_inv(C)
    K = np.eye(C.shape[1]) + C.T @ DC
    Wr = Dr - DC @ np.linalg.solve(K, C.T @ Dr)
    chi2 = float(r @ Wr)
    dof = r.size
    if planar:
        # profile out every view's pose: X^2 -= b^T A^-1 b with A = J_p^T W J_p, b = J_p^T W r
        Jp = [_pose_columns(model, v, np.full(6, _POSE_STEP)) / _POSE_STEP for v in range(len(rows))]
        n = 6 * len(rows)
        A = np.zeros((n, n))
        JG = np.zeros((n, C.shape[1]))
        b = np.zeros(n)
        for v, sl in enumerate(rows):
            block = slice(6 * v, 6 * v + 6)
            A[block, block] = Jp[v].T @ Jp[v] / s2  # planar views: pixel noise only
            JG[block] = Jp[v].T @ DC[sl]
            b[block] = Jp[v].T @ Wr[sl]
        A -= JG @ np.linalg.solve(K, JG.T)
        chi2 -= float(b @ np.linalg.lstsq(A, b, rcond=None)[0])
        dof -= n
    return max(chi2, 0.0), dof


# --------------------------------------------------------------------------- statistics


def _log_p_value(q: float, k: int, nu: int) -> float:
    """Log of the upper tail of ``q / k`` under ``F(k, nu)`` (``chi2(k)`` when ``nu`` is 0)."""
    if k <= 0:
        return 0.0
    if nu > 0:
        return float(stats.f.logsf(q / k, k, nu))
    return float(stats.chi2.logsf(q, k))


def _sigma_of_log_p(log_p: float, q: float) -> float:
    """``|z|`` with ``P(|Z| > |z|) = p`` from ``log p`` (exact far below double's
    smallest ``p``); ``sqrt(q)`` where even the log underflows."""
    if not math.isfinite(log_p):
        return math.sqrt(max(q, 0.0))
    return float(-special.ndtri_exp(min(log_p, 0.0) - math.log(2.0)))


def _quadratic(delta: np.ndarray, C: np.ndarray) -> tuple[float, int]:
    """``delta^T C^+ delta`` and the rank of ``C``."""
    lam, U = np.linalg.eigh(0.5 * (C + C.T))
    keep = lam > _RANK_RTOL * max(float(lam.max(initial=0.0)), 0.0)
    z = U[:, keep].T @ delta
    return float(np.sum(z**2 / lam[keep])), int(keep.sum())


def _holm(tests: list[GroupTest], alpha: float) -> list[GroupTest]:
    """Holm's step-down adjusted p-values (Holm 1979) and the decisions at ``alpha``."""
    order = sorted(range(len(tests)), key=lambda i: tests[i].p_value)
    m = len(tests)
    adjusted = [1.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * tests[i].p_value))
        adjusted[i] = running
    return [replace(t, p_adjusted=adjusted[i], drifted=adjusted[i] <= alpha) for i, t in enumerate(tests)]


def _scored(test: GroupTest, nu: int) -> GroupTest:
    """``test`` with its p-value and sigma from ``statistic`` and ``dof``."""
    q = test.statistic * test.dof
    log_p = _log_p_value(q, test.dof, nu)
    return replace(test, p_value=math.exp(log_p), sigma=_sigma_of_log_p(log_p, q))


# --------------------------------------------------------------------------- re-estimate


def _reestimate(deployed: DeployedCalibration, views: _Views, object_points, image_points, tracked):
    """The calibration solver on the new views alone, from the deployed values."""
    from .calibrate import calibrate_known_poses, calibrate_planar

    camera_names = ("fx", "fy", "cx", "cy", "skew", *DISTORTION_COEFFICIENTS[deployed.distortion.model])
    free = set(deployed.parameter_names)
    fix = [n for n in camera_names if n not in free and n != "skew"]
    common: dict[str, Any] = {
        "model": deployed.distortion.model,
        "fix": tuple(fix),
        "estimate_skew": "skew" in free,
        "initial_intrinsics": deployed.intrinsics,
        "initial_distortion": deployed.distortion,
    }
    if deployed.mode == "planar":
        return calibrate_planar(object_points, image_points, deployed.image_size, **common)
    noise: dict[str, Any] = {}
    if deployed.pose_sigma_m > 0 or deployed.pose_sigma_rad > 0:
        noise = {"pose_sigma_m": deployed.pose_sigma_m, "pose_sigma_rad": deployed.pose_sigma_rad}
    if deployed.mode == "known_poses":
        return calibrate_known_poses(
            object_points,
            image_points,
            tracked,
            deployed.image_size,
            T_tracked_target=deployed.offset,
            **noise,
            **common,
        )
    return calibrate_known_poses(
        object_points,
        image_points,
        tracked,
        deployed.image_size,
        camera_on_tracked=True,
        T_world_target=deployed.offset,
        **noise,
        **common,
    )


def _block(names: Sequence[str], cov: np.ndarray, wanted: Sequence[str]) -> np.ndarray:
    idx = [list(names).index(n) for n in wanted]
    return np.asarray(cov)[np.ix_(idx, idx)]


def _change_test(group: str, names, delta: np.ndarray, C: np.ndarray, magnitude: float, unit: str, scale=1.0):
    """A :class:`GroupTest` of ``delta`` (solver units) with covariance ``C``;
    ``scale`` converts both to the reported unit (per name or one factor)."""
    q, k = _quadratic(delta, C)
    std = np.sqrt(np.diag(C))
    return GroupTest(
        group, tuple(names), tuple(scale * delta), tuple(scale * std), magnitude, unit, q / max(k, 1), k, 0.0
    )


def _group_tests(deployed: DeployedCalibration, model: _Model, estimate, tau: float) -> list[GroupTest]:
    """Change of every parameter group between the deployed and the new estimate.

    The new estimate's covariance is taken at the new views' own noise level,
    clipped to ``[1, tau]`` times the deployed ``sigma_px`` (module docstring).
    """
    names_old = deployed.parameter_names
    names_new = tuple(estimate.parameter_names)
    if estimate.sigma_px > 0:
        ratio = min(max(estimate.sigma_px / deployed.sigma_px, 1.0), tau) if deployed.sigma_px > 0 else 1.0
        cov_new = estimate.covariance_for_noise(deployed.sigma_px * ratio)
    else:
        cov_new = estimate.covariance
    common = [n for n in names_old if n in names_new]
    tests: list[GroupTest] = []

    def combined(wanted: Sequence[str]) -> np.ndarray:
        return _block(names_old, deployed.covariance, wanted) + _block(names_new, cov_new, wanted)

    old_i, new_i = deployed.intrinsics, estimate.intrinsics
    focal = [n for n in ("fx", "fy") if n in common]
    if focal:
        base = np.array([getattr(old_i, n) for n in focal])
        delta = np.array([getattr(new_i, n) for n in focal]) - base
        mean_pct = float(np.mean(100.0 * delta / base))
        tests.append(_change_test("focal", focal, delta, combined(focal), mean_pct, "%", 100.0 / base))
    pp = [n for n in ("cx", "cy") if n in common]
    if pp:
        delta = np.array([getattr(new_i, n) - getattr(old_i, n) for n in pp])
        tests.append(_change_test("principal_point", pp, delta, combined(pp), float(np.linalg.norm(delta)), "px"))
    dist_names = [n for n in model.dist_names if n in common]
    if dist_names:
        old_c = dict(zip(model.dist_names, deployed.distortion.coefficients))
        new_c = dict(zip(model.dist_names, estimate.distortion.coefficients))
        delta = np.array([new_c[n] - old_c[n] for n in dist_names])
        # what the change does where the new views put points: the largest pixel shift
        moved = model.predict(dict(zip(dist_names, delta))) - model.predict()
        shift = float(np.max(np.hypot(moved[0::2], moved[1::2]))) if moved.size else 0.0
        tests.append(_change_test("distortion", dist_names, delta, combined(dist_names), shift, "px"))
    ext_name = deployed.extrinsic_name
    pose_names = [f"{ext_name}.{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz")]
    if ext_name and all(n in names_old and n in names_new for n in pose_names):
        T_old = np.asarray(deployed.extrinsic)
        T_new = np.asarray(getattr(estimate, ext_name))
        C6 = combined(pose_names)
        R, t = T_old[:3, :3], T_old[:3, 3]
        # centre c = -R^T t; under the left perturbation dc = -R^T [t]x w - R^T dt
        t_cross = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        Jc = np.hstack([-R.T @ t_cross, -R.T])
        dc = -T_new[:3, :3].T @ T_new[:3, 3] + R.T @ t
        tests.append(_change_test("position", "xyz", dc, Jc @ C6 @ Jc.T, float(1e3 * np.linalg.norm(dc)), "mm", 1e3))
        w = matrix_to_rodrigues(T_new[:3, :3] @ R.T)
        angle = float(np.degrees(np.linalg.norm(w)))
        tests.append(_change_test("orientation", ("rx", "ry", "rz"), w, C6[:3, :3], angle, "deg", math.degrees(1.0)))
    nu = deployed.degrees_of_freedom
    return [_scored(t, nu) for t in tests]


# --------------------------------------------------------------------------- messages


def _suspect(test: GroupTest) -> str:
    """``"orientation 0.28 deg (2.4σ)"``."""
    return f"{test.group.replace('_', ' ')} {test.magnitude:.3g} {test.unit} ({test.sigma:.1f}σ)"


def _phrase(test: GroupTest) -> str:
    s = f"{test.sigma:.1f}σ"
    if test.group == "position":
        return f"the camera moved {test.magnitude:.1f} mm ({s})"
    if test.group == "orientation":
        return f"the camera turned {test.magnitude:.2f}° ({s})"
    if test.group == "focal":
        return f"the focal length changed {test.magnitude:+.2f} % ({s})"
    if test.group == "principal_point":
        return f"the principal point moved {test.magnitude:.1f} px ({s})"
    if test.group == "distortion":
        return f"the lens distortion changed, up to {test.magnitude:.2f} px ({s})"
    return f"the new views do not fit the calibration (RMS {test.magnitude:.2f} px, {s})"


def _cannot_tell(reason: CannotTell, message: str, alpha: float, mode: str, **figures) -> DriftCheckResult:
    base: dict[str, Any] = {
        "n_views": 0,
        "n_points": 0,
        "rms_px": math.nan,
        "expected_rms_px": math.nan,
        "per_view_rms_px": (),
    }
    base.update(figures)
    return DriftCheckResult(Verdict.CANNOT_TELL, f"cannot tell: {message}", reason, alpha, mode, **base)


# --------------------------------------------------------------------------- the check


def _check_views(object_points, image_points, tracked, mode: str):
    if len(object_points) != len(image_points):
        raise InvalidInputError(
            f"object_points has {len(object_points)} views but image_points {len(image_points)}; pass one of each per view"
        )
    obj, img = [], []
    for i, (o, p) in enumerate(zip(object_points, image_points)):
        o, p = np.asarray(o, dtype=float), np.asarray(p, dtype=float)
        if o.ndim != 2 or o.shape[1] != 3 or p.shape != (len(o), 2):
            raise InvalidInputError(
                f"view {i}: object_points must be (N, 3) and image_points (N, 2), got {o.shape} and {p.shape}"
            )
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(p))):
            raise InvalidInputError(f"view {i}: points must be finite")
        obj.append(o)
        img.append(p)
    poses: list[np.ndarray] = []
    if mode != "planar":
        if tracked is None or len(tracked) != len(obj):
            raise InvalidInputError(
                f"{mode} mode needs one T_world_tracked per view ({len(obj)} views, "
                f"{0 if tracked is None else len(tracked)} poses); check intrinsics only with mode='planar'"
            )
        for i, T in enumerate(tracked):
            T = np.asarray(T, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise InvalidInputError(f"view {i}: T_world_tracked must be a finite (4, 4) transform")
            poses.append(T)
    return obj, img, poses


def check_drift(
    deployed: DeployedCalibration,
    object_points: Sequence[Any],
    image_points: Sequence[Any],
    T_world_tracked: Sequence[Any] | None = None,
    *,
    alpha: float = DEFAULT_ALPHA,
    min_views: int = DEFAULT_MIN_VIEWS,
    mode: str | None = None,
    noise_tolerance: float = DEFAULT_NOISE_TOLERANCE,
) -> DriftCheckResult:
    """Score new views against a deployed calibration (module docstring).

    Parameters
    ----------
    deployed : DeployedCalibration
        The calibration in use (:meth:`DeployedCalibration.from_result`, or
        ``from_report`` of a camera YAML and its report).
    object_points : list of (N_i, 3) arrays
        Target points of each new view, target frame, metres.
    image_points : list of (N_i, 2) arrays
        Their detected pixels ``(u, v)``.
    T_world_tracked : list of (4, 4) arrays, optional
        Known-pose modes: the tracked frame's pose per view (maps tracked-frame
        points into the world frame).
    alpha : float
        Family-wise false-alarm level in (0, 1): an unchanged camera is
        reported as drifted with probability at most ``alpha``.
    min_views : int
        Fewer views: "cannot tell" (:data:`DEFAULT_MIN_VIEWS`).
    mode : str, optional
        ``"planar"`` checks only the intrinsics of a known-pose calibration
        (the extrinsic marginalised); default the calibration's mode.
    noise_tolerance : float
        ``tau >= 1``: new views whose corner noise is up to ``tau`` times the
        calibration's ``sigma_px`` are consistent (:data:`DEFAULT_NOISE_TOLERANCE`;
        1 is the strict test).

    Returns
    -------
    DriftCheckResult

    Raises
    ------
    InvalidInputError
        Mismatched or non-finite views, poses missing in a known-pose mode, a
        bad ``alpha`` or ``noise_tolerance``, a known-pose mode asked of a planar calibration.
    """
    if not (0.0 < float(alpha) < 1.0):
        raise InvalidInputError(f"alpha must be a false-alarm probability in (0, 1), got {alpha!r}")
    if not (math.isfinite(float(noise_tolerance)) and float(noise_tolerance) >= 1.0):
        raise InvalidInputError(
            f"noise_tolerance must be a factor >= 1 on the calibration's corner noise, got {noise_tolerance!r}"
        )
    tau = float(noise_tolerance)
    alpha = float(alpha)
    if mode is not None and mode != deployed.mode:
        if mode != "planar":
            raise InvalidInputError(
                f"a {deployed.mode} calibration can be checked in its own mode or in 'planar' mode, not {mode!r}"
            )
        deployed = deployed.intrinsics_only()
    mode = deployed.mode
    obj, img, tracked = _check_views(object_points, image_points, T_world_tracked, mode)
    n_views = len(obj)
    n_points = int(sum(len(o) for o in obj))
    if n_views == 0:
        return _cannot_tell(CannotTell.NO_VIEWS, "no views of the target; show the target to the camera", alpha, mode)
    if n_views < max(1, int(min_views)):
        return _cannot_tell(
            CannotTell.TOO_FEW_VIEWS,
            f"{n_views} view{'s' if n_views != 1 else ''} of the target, the check needs at least {min_views}; "
            "collect more views at different poses",
            alpha,
            mode,
            n_views=n_views,
            n_points=n_points,
        )
    notes: list[str] = []
    planar = mode == "planar"
    if planar:
        # board poses at the deployed intrinsics: the solver with every camera parameter held
        from .calibrate import calibrate_planar

        held = ("fx", "fy", "cx", "cy", "distortion")
        try:
            fit = calibrate_planar(
                obj,
                img,
                deployed.image_size,
                model=deployed.distortion.model,
                fix=held,
                initial_intrinsics=deployed.intrinsics,
                initial_distortion=deployed.distortion,
            )
        except CalibrationError as exc:
            return _cannot_tell(
                CannotTell.NOT_DETERMINED,
                f"the board poses of the new views cannot be found ({exc})",
                alpha,
                mode,
                n_views=n_views,
                n_points=n_points,
            )
        used = list(fit.views_used)
        if len(used) < n_views:
            notes.append(f"{n_views - len(used)} view(s) left out by the pose fit: {list(fit.views_rejected)}")
        obj = [obj[i] for i in used]
        img = [img[i] for i in used]
        tracked_or_pose = [np.asarray(T) for T in fit.T_camera_target]
    else:
        tracked_or_pose = tracked
    views = _Views(tuple(obj), tuple(img), tuple(tracked_or_pose))
    model = _Model(deployed, views)
    observed = np.concatenate([p.ravel() for p in img])
    r = observed - model.predict()
    if not np.all(np.isfinite(r)):
        return _cannot_tell(
            CannotTell.NOT_DETERMINED,
            "target points fall behind the deployed camera: the poses do not belong to this calibration "
            "(wrong frames or extrinsic?)",
            alpha,
            mode,
            n_views=n_views,
            n_points=n_points,
        )
    per_view = np.array([math.sqrt(np.mean(r[sl] ** 2) * 2) for sl in views.rows])
    rms = math.sqrt(float(np.mean(r**2)) * 2)
    chi2, dof = _residual_test(model, r, planar)
    n_used = int(sum(len(o) for o in obj))
    expected = deployed.sigma_px * math.sqrt(max(dof, 0) / max(n_used, 1))
    residual = _scored(
        GroupTest("residuals", (), (), (), rms, "px", chi2 / max(dof, 1) / tau**2, dof, math.nan),
        deployed.degrees_of_freedom,
    )
    tests = [residual]
    estimate: dict = {}
    try:
        new = _reestimate(deployed, views, obj, img, tracked_or_pose if not planar else None)
        tests += _group_tests(deployed, model, new, tau)
        estimate = {k: v for k, v in new.to_dict().items() if k not in ("residuals", "residual_view", "residual_point")}
    except (CalibrationError, np.linalg.LinAlgError, ValueError) as exc:
        notes.append(f"parameters not re-estimated on the new views: {exc}")
    tests = _holm(tests, alpha)
    drifted = sorted((t for t in tests if t.drifted), key=lambda t: -t.sigma)
    figures: dict[str, Any] = {
        "n_views": len(obj),
        "n_points": n_used,
        "rms_px": rms,
        "expected_rms_px": expected,
        "per_view_rms_px": per_view,
        "tests": tuple(tests),
        "notes": tuple(notes),
        "estimate": estimate,
    }
    if drifted:
        named = [t for t in drifted if t.group != "residuals"]
        if named:
            message = "recalibrate: " + "; ".join(_phrase(t) for t in named)
        else:
            # No group alone is significant: correlated groups share the change (a
            # camera turned about its centre looks like a moved principal point).
            # Say which changed most, without claiming either.
            message = "recalibrate: " + _phrase(drifted[0])
            suspects = sorted((t for t in tests if t.group != "residuals"), key=lambda t: -t.sigma)[:2]
            if suspects:
                message += "; largest changes: " + ", ".join(_suspect(t) for t in suspects)
        return DriftCheckResult(
            Verdict.DRIFT, message, CannotTell.NONE, alpha, mode, drifted=tuple(t.group for t in drifted), **figures
        )
    if len(tests) == 1:
        return DriftCheckResult(
            Verdict.CANNOT_TELL,
            "cannot tell: the residuals fit, but the new views do not determine the parameters ("
            + "; ".join(notes)
            + "); collect views at more varied poses",
            CannotTell.NOT_DETERMINED,
            alpha,
            mode,
            **figures,
        )
    worst = max(tests, key=lambda t: t.sigma)
    message = (
        f"consistent: {len(obj)} views, RMS {rms:.2f} px (expected {expected:.2f} px); largest change "
        f"{worst.group} at {worst.sigma:.1f}σ (family false-alarm level {alpha:g})"
    )
    return DriftCheckResult(Verdict.CONSISTENT, message, CannotTell.NONE, alpha, mode, **figures)


def check_views(
    deployed: DeployedCalibration,
    views: Sequence[Any],
    *,
    alpha: float = DEFAULT_ALPHA,
    min_views: int = DEFAULT_MIN_VIEWS,
    mode: str | None = None,
    noise_tolerance: float = DEFAULT_NOISE_TOLERANCE,
) -> DriftCheckResult:
    """:func:`check_drift` of a session's views (what the node's ``~/check`` scores).

    Parameters
    ----------
    deployed : DeployedCalibration
        E.g. ``DeployedCalibration.from_result(published_result)``.
    views : sequence of View
        :attr:`CalibrationSession.observations` ``.views`` (anything with
        ``object_points``, ``image_points``, ``image_size`` and, for the
        known-pose modes, ``T_world_tracked``). Views at another image size than
        the calibration's, and in a known-pose mode views without a pose, are
        left out; the result's ``notes`` say how many.
    alpha, min_views, mode, noise_tolerance
        As :func:`check_drift`.
    """
    size = tuple(deployed.image_size)
    known = (mode or deployed.mode) != "planar"
    kept = [v for v in views if tuple(v.image_size) == size and (not known or v.T_world_tracked is not None)]
    result = check_drift(
        deployed,
        [v.object_points for v in kept],
        [v.image_points for v in kept],
        [v.T_world_tracked for v in kept] if known else None,
        alpha=alpha,
        min_views=min_views,
        mode=mode,
        noise_tolerance=noise_tolerance,
    )
    if len(kept) < len(views):
        note = (
            f"{len(views) - len(kept)} of {len(views)} views left out (another image size than "
            f"{size[0]}x{size[1]}{', or no tracked pose' if known else ''})"
        )
        result = replace(result, notes=(*result.notes, note))
    return result
