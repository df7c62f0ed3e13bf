"""Check robot poses against the images before solving: conventions, single bad poses, board scale.

A known-pose calibration fails quietly on the mistakes people make with robot
poses (a quaternion read w-first, poses inverted, translations in millimetres,
the camera mount swapped, the board's offset on the flange left out): the
solver converges somewhere and reports it. This module tests the poses against
the camera's own motion, which needs no calibration, and says which mistake
fits.

The test (hand-eye consistency, ``AX = XB``)
--------------------------------------------
Per view ``i`` the robot gives ``X_i = T_world_tracked_i`` and per-view PnP of
the target gives ``C_i = T_camera_target_i``. Eye-to-hand (``camera_mount:
static``): ``C_i = A X_i B`` with fixed unknown ``A = T_camera_world``,
``B = T_tracked_target``, so for every pair ``(i, j)``::

    C_i^-1 C_j = B^-1 (X_i^-1 X_j) B        C_i C_j^-1 = A (X_i X_j^-1) A^-1

Eye-in-hand (``tracked``): ``C_i = A X_i^-1 B`` with ``A = T_camera_tracked``,
``B = T_world_target``, and the pairs swap::

    C_i C_j^-1 = A (X_i^-1 X_j) A^-1        C_i^-1 C_j = B^-1 (X_i X_j^-1) B

Conjugate rigid motions have the same rotation angle and the same screw pitch
(translation along the rotation axis) -- the invariants of Chen's screw
formulation of hand-eye calibration (Chen 1991; Park & Martin 1994) -- so
robot and camera must agree on both, whatever ``A`` and ``B`` are. The
rotation angle is blind to inversion and mount; the pitch is not.

Conventions tried
-----------------
``invert`` (the poses are flange -> base), ``w_first`` (a quaternion written
``w x y z`` read as ``x y z w``), ``x_first`` (the reverse), ``millimetres``
(translations / 1000), and their combinations. Inverting the poses and
swapping the mount give the *same* model (``A X^-1 B``), so the data cannot tell
them apart: the message names both fixes. The best-fitting convention is
chosen by the pairwise disagreement (median over pairs of the angle and pitch
differences, each over a noise floor).

With the convention fixed, a linear robot-world hand-eye solve
(:func:`~camcal_ros.core.hand_eye.solve_robot_world_hand_eye`) plus one
scale factor gives the target offset ``B`` (compared with the configured one
when it is not estimated) and the board's metric scale: PnP translations
scale with the configured square size, robot translations are metric, so
``c t_C_i = R_A (R_X_i t_B + t_X_i) + t_A`` is linear in ``(c, t_A, t_B)``
(the hand-eye-with-unknown-scale formulation of Andreff, Horaud & Espiau
2001). The square size is ``c`` times the configured one, with a standard
deviation from the least-squares covariance. This needs PnP with
intrinsics as good as a planar calibration of the same views (planar
intrinsics do not depend on the square size).

Single bad poses
----------------
A view that disagrees with what the others agree on: per view, the rotation
and translation residual of that view under the hand-eye fit of all the
*other* views (so a bad pose cannot pull the fit towards itself); a view
above the median of all views by more than ``mad_k`` robust standard
deviations (1.4826 MAD, with a floor for noise-free data) is named. (The
per-view median of the pair differences, kept in the report, mixes each
view's error with every partner's and flags Gaussian noise's tail as
often as a bad pose.)

Results are values: :class:`PoseCheckReport` with :class:`PoseFinding`
entries, each a :class:`PoseCheckCode` and a rendered message.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from .errors import CalibrationError, InvalidInputError
from .hand_eye import solve_robot_world_hand_eye
from .transforms import matrix_to_quaternion, matrix_to_rodrigues, quaternion_to_matrix

__all__ = [
    "CONVENTION_FIXES",
    "PoseCheckCode",
    "PoseCheckReport",
    "PoseFinding",
    "apply_convention",
    "camera_poses_from_views",
    "check_poses",
    "check_poses_against_views",
]

#: The single mistakes tried, by name (combinations are tried too).
CONVENTION_FIXES = ("invert", "w_first", "x_first", "millimetres")


class PoseCheckCode(str, Enum):
    """What a finding is about; the value is a stable key."""

    TOO_FEW_VIEWS = "too_few_views"
    TOO_LITTLE_ROTATION = "too_little_rotation"
    INCONSISTENT = "inconsistent"
    CONVENTION = "convention"
    BAD_POSES = "bad_poses"
    TARGET_OFFSET_MISSING = "target_offset_missing"
    SQUARE_SIZE_MISMATCH = "square_size_mismatch"


@dataclass(frozen=True)
class PoseFinding:
    """One problem found.

    Attributes
    ----------
    code : PoseCheckCode
    message : str
        What is wrong and what to do.
    views : tuple of int
        Views concerned (indices into the inputs), for :attr:`PoseCheckCode.BAD_POSES`.
    fixes : tuple of str
        For :attr:`PoseCheckCode.CONVENTION`: the names from :data:`CONVENTION_FIXES` that fit.
    """

    code: PoseCheckCode
    message: str
    views: tuple[int, ...] = ()
    fixes: tuple[str, ...] = ()


@dataclass(frozen=True)
class PoseCheckReport:
    """What :func:`check_poses` found.

    Attributes
    ----------
    findings : tuple of PoseFinding
        Empty when the poses agree with the images.
    fixes : tuple of str
        The convention that fits best (``()``: as given).
    disagreement : dict
        Per convention tried (``"as given"``, ``"invert"``, ``"invert+millimetres"``, ...):
        ``(median angle difference deg, median pitch difference mm)`` over the pairs.
    per_view_angle_deg, per_view_pitch_mm : ndarray, shape (V,)
        Per view, the median over its pairs of the differences (fitted convention).
    held_out_rotation_deg, held_out_translation_mm : ndarray, shape (V,)
        Per view, its residual under the fit of the other views (the bad-pose test).
    square_size_m, square_size_std_m : float or None
        The board's square size estimated from the metric poses, and its 1-sigma.
    T_offset : ndarray, shape (4, 4), or None
        The target offset the hand-eye solve found (``T_tracked_target``
        eye-to-hand, ``T_world_target`` eye-in-hand).
    """

    findings: tuple[PoseFinding, ...]
    fixes: tuple[str, ...] = ()
    disagreement: dict = field(default_factory=dict)
    per_view_angle_deg: np.ndarray | None = None
    per_view_pitch_mm: np.ndarray | None = None
    held_out_rotation_deg: np.ndarray | None = None
    held_out_translation_mm: np.ndarray | None = None
    square_size_m: float | None = None
    square_size_std_m: float | None = None
    T_offset: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return not self.findings

    def codes(self) -> tuple[PoseCheckCode, ...]:
        return tuple(f.code for f in self.findings)

    def finding(self, code: PoseCheckCode) -> PoseFinding | None:
        return next((f for f in self.findings if f.code is code), None)


# --------------------------------------------------------------------------- conventions


def apply_convention(T_world_tracked, fixes) -> np.ndarray:
    """Re-read poses under a convention fix: what the poses are if that mistake was made.

    Parameters
    ----------
    T_world_tracked : array_like, shape (V, 4, 4)
        The poses as read.
    fixes : iterable of str
        Names from :data:`CONVENTION_FIXES`, applied in the order units,
        quaternion order, inversion: ``millimetres`` divides translations by
        1000; ``w_first`` takes the quaternion read as ``(x, y, z, w) = (a, b,
        c, d)`` to have been ``(w, x, y, z)``, i.e. ``(b, c, d, a)``;
        ``x_first`` the reverse; ``invert`` inverts each pose.

    Returns
    -------
    ndarray, shape (V, 4, 4)
    """
    T = np.array(T_world_tracked, dtype=float)
    fixes = tuple(fixes)
    unknown = [f for f in fixes if f not in CONVENTION_FIXES]
    if unknown:
        raise InvalidInputError(f"unknown convention fix {unknown[0]!r}; known: {', '.join(CONVENTION_FIXES)}")
    if "millimetres" in fixes:
        T[:, :3, 3] /= 1000.0
    if "w_first" in fixes or "x_first" in fixes:
        q = matrix_to_quaternion(T[:, :3, :3])  # (V, 4) as read: (a, b, c, d)
        q = np.roll(q, -1, axis=1) if "w_first" in fixes else np.roll(q, 1, axis=1)
        T[:, :3, :3] = quaternion_to_matrix(q)
    if "invert" in fixes:
        R_t = np.swapaxes(T[:, :3, :3], 1, 2)
        T[:, :3, 3] = -np.einsum("vij,vj->vi", R_t, T[:, :3, 3])
        T[:, :3, :3] = R_t
    return T


def _conventions() -> list[tuple[str, ...]]:
    """As given, each fix, and each compatible combination (never both quaternion orders)."""
    out: list[tuple[str, ...]] = [()]
    for r in range(1, 4):
        for combo in itertools.combinations(CONVENTION_FIXES, r):
            if "w_first" in combo and "x_first" in combo:
                continue
            out.append(combo)
    return out


# --------------------------------------------------------------------------- pair invariants


def _inverse(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid inverses ``[R^T, -R^T t]``."""
    out = np.zeros_like(T)
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = R_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R_t, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _screw(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation angle (rad) and pitch (m: translation along the unit rotation axis) of (P, 4, 4) motions."""
    r = matrix_to_rodrigues(M[:, :3, :3])
    angle = np.linalg.norm(r, axis=1)
    axis = r / np.maximum(angle, 1e-12)[:, None]
    return angle, np.einsum("pi,pi->p", axis, M[:, :3, 3])


@dataclass(frozen=True)
class _Pairs:
    i: np.ndarray  # (P,) first view of each pair
    j: np.ndarray  # (P,)


def _invariant_differences(X: np.ndarray, C: np.ndarray, tracked: bool, pairs: _Pairs, min_pitch_angle_rad: float):
    """Angle (rad) and pitch (m) differences between robot and camera motions, both pair relations.

    Returns (angle_diff (2P,), pitch_diff (2P,) with NaN where the rotation is
    too small for a defined axis, pair view indices (2P,), (2P,)).
    """
    Xi, Xj, Ci, Cj = X[pairs.i], X[pairs.j], C[pairs.i], C[pairs.j]
    robot_local = _inverse(Xi) @ Xj  # X_i^-1 X_j: motion in the tracked frame
    robot_world = Xi @ _inverse(Xj)  # X_i X_j^-1: motion in the world frame
    camera_target = _inverse(Ci) @ Cj  # C_i^-1 C_j
    camera_camera = Ci @ _inverse(Cj)  # C_i C_j^-1
    if tracked:
        matches = ((robot_local, camera_camera), (robot_world, camera_target))
    else:
        matches = ((robot_local, camera_target), (robot_world, camera_camera))
    angle_diff, pitch_diff = [], []
    for robot, camera in matches:
        a_r, d_r = _screw(robot)
        a_c, d_c = _screw(camera)
        angle_diff.append(np.abs(a_r - a_c))
        defined = np.minimum(a_r, a_c) >= min_pitch_angle_rad
        pitch_diff.append(np.where(defined, np.abs(d_r - d_c), np.nan))
    i2 = np.concatenate([pairs.i, pairs.i])
    j2 = np.concatenate([pairs.j, pairs.j])
    return np.concatenate(angle_diff), np.concatenate(pitch_diff), i2, j2


def _nanmedian(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else math.nan


def _per_view(values: np.ndarray, i2: np.ndarray, j2: np.ndarray, n_views: int) -> np.ndarray:
    """Per view, the median of ``values`` over the pairs it is in."""
    out = np.full(n_views, math.nan)
    for v in range(n_views):
        out[v] = _nanmedian(values[(i2 == v) | (j2 == v)])
    return out


def _robust_outliers(per_view: np.ndarray, k: float, floor: float) -> np.ndarray:
    """Indices above median + k * max(1.4826 MAD, floor)."""
    finite = np.isfinite(per_view)
    if finite.sum() < 3:
        return np.zeros(0, dtype=int)
    med = float(np.median(per_view[finite]))
    mad = 1.4826 * float(np.median(np.abs(per_view[finite] - med)))
    limit = med + k * max(mad, floor)
    return np.flatnonzero(finite & (per_view > limit))


# --------------------------------------------------------------------------- messages


def _convention_message(fixes: tuple[str, ...], mount: str, given: dict, best: dict) -> str:
    other_mount = "tracked" if mount == "static" else "static"
    parts = []
    if "millimetres" in fixes:
        parts.append("the translations look like millimetres: give them in metres (divide by 1000)")
    if "w_first" in fixes:
        parts.append("the quaternions look like w x y z read as x y z w: reorder them to x y z w (geometry_msgs order)")
    if "x_first" in fixes:
        parts.append("the quaternions look like x y z w read as w x y z: state the order as xyzw")
    if "invert" in fixes:
        direction = "flange→base" if mount == "static" else "base→flange with the camera fixed"
        parts.append(
            f"the poses look like {direction}: invert them (they must map tracked-frame points into the world "
            f"frame, T_world_tracked), or, if the camera is on the {'tracked frame' if mount == 'static' else 'stand'}, "
            f"set camera_mount: {other_mount} (the two are the same model; the images cannot tell them apart)"
        )
    return (
        "; ".join(parts)
        + f". As given, a fixed camera and target explain the views to {given['fit_rotation_deg']:.2g}° and "
        f"{given['fit_translation_mm']:.3g} mm, robot and camera motions differ by {given['pair_pitch_mm']:.3g} mm "
        f"of screw pitch (medians); with that fix {best['fit_rotation_deg']:.2g}°, "
        f"{best['fit_translation_mm']:.3g} mm and {best['pair_pitch_mm']:.3g} mm"
    )


def _label(fixes: tuple[str, ...]) -> str:
    return "+".join(fixes) if fixes else "as given"


# --------------------------------------------------------------------------- the check


def check_poses(
    T_world_tracked,
    T_camera_target,
    *,
    camera_mount: str = "static",
    square_size_m: float | None = None,
    T_target_offset=None,
    estimate_target_offset: bool = False,
    angle_floor_deg: float = 0.25,
    pitch_floor_mm: float = 2.0,
    max_angle_deg: float = 3.0,
    max_pitch_mm: float = 25.0,
    mad_k: float = 5.0,
    min_pitch_angle_deg: float = 10.0,
    offset_tolerance_mm: float = 3.0,
    offset_tolerance_deg: float = 1.0,
    scale_tolerance: float = 0.005,
    intrinsics_trusted: bool = True,
) -> PoseCheckReport:
    """Test the poses against per-view camera poses; name mistakes, bad views, scale and offset problems.

    Parameters
    ----------
    T_world_tracked : array_like, shape (V, 4, 4)
        The robot's poses as configured (maps tracked-frame points into world).
    T_camera_target : array_like, shape (V, 4, 4)
        Per-view target poses from PnP (:func:`camera_poses_from_views`),
        translations in the configured board units (metres).
    camera_mount : {"static", "tracked"}
        As configured: eye-to-hand or eye-in-hand.
    square_size_m : float, optional
        The configured square size; with it the estimated one is reported
        (:attr:`PoseCheckReport.square_size_m`) and a mismatch is a finding.
    T_target_offset : array_like, shape (4, 4), optional
        Configured target offset (eye-to-hand ``T_tracked_target``; identity
        by default). Eye-in-hand ``T_world_target`` is always estimated.
    estimate_target_offset : bool
        The offset will be estimated: do not report it missing.
    angle_floor_deg, pitch_floor_mm : float
        Noise floors of the pair differences: a convention is judged by its
        median difference over ``max(floor, best convention's median)``, and
        the bad-view test never uses a spread below ``floor / 5``.
    max_angle_deg, max_pitch_mm : float
        If even the best convention leaves larger median differences, the
        poses and images disagree for some other reason (:attr:`PoseCheckCode.INCONSISTENT`).
    mad_k : float
        Bad-view threshold in robust standard deviations.
    min_pitch_angle_deg : float
        Pairs rotating less than this have no well-defined axis: no pitch test.
    offset_tolerance_mm, offset_tolerance_deg : float
        Smallest offset from the configured one reported as missing.
    scale_tolerance : float
        Smallest relative square-size error reported (also needs 4 sigma).
    intrinsics_trusted : bool
        False when ``T_camera_target`` comes from nominal intrinsics (an
        uncalibrated driver's camera_info): conventions and bad views are still
        checked -- they survive a 15 % focal-length error (tested) -- but the
        target offset and the square size are not reported, since a wrong
        focal length biases PnP depths beyond their sigma. Run them again
        with the intrinsics of a planar calibration of the same views.

    Returns
    -------
    PoseCheckReport

    Raises
    ------
    InvalidInputError
        Shapes differ, non-finite values, an unknown mount.
    """
    X = np.asarray(T_world_tracked, dtype=float)
    C = np.asarray(T_camera_target, dtype=float)
    if X.ndim != 3 or X.shape[1:] != (4, 4) or C.shape != X.shape:
        raise InvalidInputError(
            f"T_world_tracked and T_camera_target must both have shape (V, 4, 4), got {X.shape} and {C.shape}"
        )
    if not (np.isfinite(X).all() and np.isfinite(C).all()):
        raise InvalidInputError("poses contain NaN or infinite values")
    if camera_mount not in ("static", "tracked"):
        raise InvalidInputError(f"camera_mount must be 'static' or 'tracked', got {camera_mount!r}")
    V = X.shape[0]
    if V < 3:
        return PoseCheckReport(
            (
                PoseFinding(
                    PoseCheckCode.TOO_FEW_VIEWS,
                    f"checking the poses against the images needs at least 3 views, got {V}; collect more",
                ),
            )
        )
    tracked = camera_mount == "tracked"
    i, j = np.triu_indices(V, k=1)
    pairs = _Pairs(i, j)
    min_pitch_angle = math.radians(min_pitch_angle_deg)

    # 1. which convention fits: pair invariants (angle, pitch) and a hand-eye fit (rotation, translation)
    stats: dict[tuple[str, ...], dict[str, float]] = {}
    results = {}
    for fixes in _conventions():
        Xf = apply_convention(X, fixes)
        da, dp, i2, j2 = _invariant_differences(Xf, C, tracked, pairs, min_pitch_angle)
        fit = _hand_eye_fit(Xf, C, tracked)
        stats[fixes] = {
            "pair_angle_deg": math.degrees(_nanmedian(da)),
            "pair_pitch_mm": 1e3 * _nanmedian(dp),
            "fit_rotation_deg": math.degrees(float(np.median(fit.rotation_residual_rad))) if fit else math.nan,
            "fit_translation_mm": 1e3 * float(np.median(fit.translation_residual_m)) if fit else math.nan,
        }
        results[fixes] = (da, dp, i2, j2, fit)
    disagreement = {_label(k): v for k, v in stats.items()}
    if all(math.isnan(v["pair_pitch_mm"]) for v in stats.values()):
        return PoseCheckReport(
            (
                PoseFinding(
                    PoseCheckCode.TOO_LITTLE_ROTATION,
                    f"no pair of views rotates by {min_pitch_angle_deg:g}° or more, so the poses cannot be checked "
                    "(nor the camera calibrated against them): rotate the tracked frame more between views",
                ),
            ),
            disagreement=disagreement,
        )
    # Each statistic over its noise floor, or over the best convention's value if that is larger
    # (real data are noisier than the floors), so "fits" means "as well as anything can".
    floors = {
        "pair_angle_deg": angle_floor_deg,
        "pair_pitch_mm": pitch_floor_mm,
        "fit_rotation_deg": angle_floor_deg,
        "fit_translation_mm": pitch_floor_mm,
    }
    scale_of = {
        key: max(floor, min((v[key] for v in stats.values() if not math.isnan(v[key])), default=floor))
        for key, floor in floors.items()
    }

    def score(fixes: tuple[str, ...]) -> float:
        return max(stats[fixes][key] / scale_of[key] for key in floors if not math.isnan(stats[fixes][key]))

    # as given if it fits; else the fewest fixes that fit; else the best
    fitting = [k for k in stats if score(k) <= 3.0]
    chosen = () if () in fitting else min(fitting, key=lambda k: (len(k), score(k)), default=None)
    if chosen is None:
        chosen = min(stats, key=score)
    findings: list[PoseFinding] = []
    best, given = stats[chosen], stats[()]
    if best["pair_angle_deg"] > max_angle_deg or best["pair_pitch_mm"] > max_pitch_mm:
        findings.append(
            PoseFinding(
                PoseCheckCode.INCONSISTENT,
                f"the robot poses and the images disagree: relative motions differ by {given['pair_angle_deg']:.2g}° "
                f"and {given['pair_pitch_mm']:.3g} mm (median over view pairs), and no usual convention mistake "
                "(inverted poses, quaternion order, millimetres, mount) explains it; check that the pose is of the "
                "frame the target (or camera) is fixed to, and that poses and images are synchronised",
            )
        )
        return PoseCheckReport(tuple(findings), chosen, disagreement)
    if chosen:
        findings.append(
            PoseFinding(
                PoseCheckCode.CONVENTION,
                _convention_message(chosen, camera_mount, given, best),
                fixes=chosen,
            )
        )

    # 2. single bad poses, under the fitted convention: each view against what the others agree on
    da, dp, i2, j2, fit = results[chosen]
    per_view_angle = np.degrees(_per_view(da, i2, j2, V))
    per_view_pitch = 1e3 * _per_view(dp, i2, j2, V)
    held_rotation, held_translation = _held_out_residuals(apply_convention(X, chosen), C, tracked)
    held_deg, held_mm = np.degrees(held_rotation), 1e3 * held_translation
    bad = sorted(
        set(_robust_outliers(held_deg, mad_k, angle_floor_deg / 5).tolist())
        | set(_robust_outliers(held_mm, mad_k, pitch_floor_mm / 5).tolist())
    )
    if bad:
        listed = ", ".join(f"{v} ({held_deg[v]:.2g}°, {held_mm[v]:.3g} mm)" for v in bad)
        findings.append(
            PoseFinding(
                PoseCheckCode.BAD_POSES,
                f"view{'s' if len(bad) > 1 else ''} {listed} disagree{'' if len(bad) > 1 else 's'} with the others "
                f"(median {np.nanmedian(held_deg):.2g}°, {np.nanmedian(held_mm):.3g} mm from the camera and "
                "target pose the other views agree on): the pose was taken while moving, or belongs to another "
                f"image; drop {'them' if len(bad) > 1 else 'it'}",
                views=tuple(bad),
            )
        )

    # 3. target offset and board scale from the hand-eye fit on the good views
    if bad:
        keep = np.setdiff1d(np.arange(V), bad)
        fit = _hand_eye_fit(apply_convention(X, chosen)[keep], C[keep], tracked)
    square = square_std = None
    T_offset = None
    if fit is not None and intrinsics_trusted:
        T_offset = fit.T_B
        c, c_std = fit.scale, fit.scale_std
        if square_size_m is not None:
            square, square_std = c * float(square_size_m), c_std * float(square_size_m)
            if abs(c - 1.0) > max(scale_tolerance, 4.0 * c_std):
                findings.append(
                    PoseFinding(
                        PoseCheckCode.SQUARE_SIZE_MISMATCH,
                        f"the robot's motions say the board's squares are {1e3 * square:.2f} ± {1e3 * square_std:.2f} "
                        f"mm, not the configured {1e3 * float(square_size_m):.2f} mm ({100 * (c - 1):+.1f} %): "
                        "measure the printed board and set square_size to that (a scaled print is common)",
                    )
                )
        if not tracked and not estimate_target_offset:
            configured = np.eye(4) if T_target_offset is None else np.asarray(T_target_offset, dtype=float)
            dt_mm = 1e3 * float(np.linalg.norm(T_offset[:3, 3] - configured[:3, 3]))
            dR = configured[:3, :3].T @ T_offset[:3, :3]
            dang = math.degrees(float(np.linalg.norm(matrix_to_rodrigues(_orthonormal(dR)))))
            if dt_mm > max(offset_tolerance_mm, 5e3 * fit.t_B_std_m) or dang > offset_tolerance_deg:
                t = T_offset[:3, 3]
                findings.append(
                    PoseFinding(
                        PoseCheckCode.TARGET_OFFSET_MISSING,
                        f"the target sits {dt_mm:.3g} mm and {dang:.2g}° from where the configured offset puts it on "
                        f"the tracked frame (estimated at x y z = {t[0]:.4f} {t[1]:.4f} {t[2]:.4f} m): set "
                        "estimate_target_offset: true",
                    )
                )
    return PoseCheckReport(
        tuple(findings),
        chosen,
        disagreement,
        per_view_angle,
        per_view_pitch,
        held_deg,
        held_mm,
        square,
        square_std,
        T_offset,
    )


def _orthonormal(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


@dataclass(frozen=True)
class _HandEyeFit:
    """``C_i = A X_i B`` (eye-in-hand: ``A X_i^-1 B``) fitted linearly, with one scale ``c`` on the PnP translations."""

    T_B: np.ndarray  # (4, 4) the target offset
    R_A: np.ndarray  # (3, 3)
    t_A: np.ndarray  # (3,)
    scale: float  # c: metric / PnP translations
    scale_std: float
    t_B_std_m: float
    rotation_residual_rad: np.ndarray  # (V,) angle of R_C_i^T R_A R_X_i R_B
    translation_residual_m: np.ndarray  # (V,) |c t_C_i - (R_A (R_X_i t_B + t_X_i) + t_A)|


def _hand_eye_fit(X: np.ndarray, C: np.ndarray, tracked: bool) -> _HandEyeFit | None:
    """Linear robot-world hand-eye solve plus scale, or None when the rotations are degenerate.

    Rotations by :func:`~camcal_ros.core.hand_eye.solve_robot_world_hand_eye`
    (Shah 2013); then ``c t_C_i - R_A R_X_i t_B - t_A = R_A t_X_i``, linear in
    ``(c, t_B, t_A)``, by least squares (Andreff et al. 2001 for the scale).
    """
    Xm = _inverse(X) if tracked else X
    try:
        R_A, _, R_B, _ = solve_robot_world_hand_eye(C[:, :3, :3], C[:, :3, 3], Xm[:, :3, :3], Xm[:, :3, 3])
    except CalibrationError:
        return None
    V = len(X)
    J = np.zeros((3 * V, 7))
    J[:, 0] = C[:, :3, 3].reshape(-1)
    J[:, 1:4] = -np.matmul(R_A[None], Xm[:, :3, :3]).reshape(3 * V, 3)
    J[:, 4:7] = -np.tile(np.eye(3), (V, 1))
    rhs = (Xm[:, :3, 3] @ R_A.T).reshape(-1)
    solution, *_ = np.linalg.lstsq(J, rhs, rcond=None)
    residual = (J @ solution - rhs).reshape(V, 3)
    dof = max(1, 3 * V - 7)
    try:
        covariance = np.linalg.inv(J.T @ J) * float(np.sum(residual**2)) / dof
    except np.linalg.LinAlgError:
        return None
    T_B = np.eye(4)
    T_B[:3, :3] = R_B
    T_B[:3, 3] = solution[1:4]
    R_fit = np.matmul(np.matmul(R_A[None], Xm[:, :3, :3]), R_B[None])  # (V, 3, 3)
    R_err = np.matmul(np.swapaxes(C[:, :3, :3], 1, 2), R_fit)
    return _HandEyeFit(
        T_B=T_B,
        R_A=R_A,
        t_A=solution[4:7],
        scale=float(solution[0]),
        scale_std=float(np.sqrt(max(covariance[0, 0], 0.0))),
        t_B_std_m=float(np.sqrt(max(np.trace(covariance[1:4, 1:4]) / 3.0, 0.0))),
        rotation_residual_rad=np.linalg.norm(matrix_to_rodrigues(_orthonormal_stack(R_err)), axis=1),
        translation_residual_m=np.linalg.norm(residual, axis=1),
    )


def _held_out_residuals(X: np.ndarray, C: np.ndarray, tracked: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per view, its rotation (rad) and translation (m) residual under a fit of all *other* views.

    What the other views agree on, tested on this one: a bad pose cannot pull
    the fit towards itself. NaN where the other views are degenerate.
    """
    V = len(X)
    rotation = np.full(V, math.nan)
    translation = np.full(V, math.nan)
    Xm = _inverse(X) if tracked else X
    for v in range(V):
        others = np.arange(V) != v
        fit = _hand_eye_fit(X[others], C[others], tracked)
        if fit is None:
            continue
        R_B, t_B = fit.T_B[:3, :3], fit.T_B[:3, 3]
        R_fit = fit.R_A @ Xm[v, :3, :3] @ R_B
        rotation[v] = float(np.linalg.norm(matrix_to_rodrigues(_orthonormal(C[v, :3, :3].T @ R_fit))))
        t_fit = fit.R_A @ (Xm[v, :3, :3] @ t_B + Xm[v, :3, 3]) + fit.t_A
        translation[v] = float(np.linalg.norm(fit.scale * C[v, :3, 3] - t_fit))
    return rotation, translation


def _orthonormal_stack(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return np.matmul(U, Vt)


def check_poses_against_views(
    T_world_tracked,
    object_points,
    image_points,
    image_size,
    *,
    intrinsics=None,
    distortion=None,
    **check_options,
) -> PoseCheckReport:
    """:func:`check_poses` from detections: what the node and the CLI call before a known-pose solve.

    Parameters
    ----------
    T_world_tracked : array_like, shape (V, 4, 4)
        The poses of the views, as configured.
    object_points, image_points : lists of (N_i, 3) and (N_i, 2) arrays
        The detections of the same views (metres in the configured board; pixels).
    image_size : (width, height)
    intrinsics, distortion : optional
        Without them a planar calibration of the same views (plumb_bob, k3
        fixed; independent of the square size and of the poses) gives the
        intrinsics and the per-view poses; with them the per-view poses come
        from :func:`camera_poses_from_views` (pass ``intrinsics_trusted=False``
        for nominal ones).
    **check_options
        Passed to :func:`check_poses` (``camera_mount``, ``square_size_m``, ...).

    Raises
    ------
    CalibrationError
        The planar calibration failed (too few or degenerate views).
    """
    if intrinsics is None:
        from .calibrate import calibrate_planar

        result = calibrate_planar(object_points, image_points, image_size, model="plumb_bob", fix=("k3",))
        T_camera_target = np.array(result.T_camera_target)
    else:
        if distortion is None:
            from .intrinsics import Distortion

            distortion = Distortion("none")
        T_camera_target = camera_poses_from_views(object_points, image_points, intrinsics, distortion)
    return check_poses(T_world_tracked, T_camera_target, **check_options)


# --------------------------------------------------------------------------- per-view PnP


def camera_poses_from_views(object_points, image_points, intrinsics, distortion) -> np.ndarray:
    """Per-view ``T_camera_target`` by ``cv2.solvePnP`` with the current intrinsics.

    Parameters
    ----------
    object_points : list of (N_i, 3) arrays
        Target points per view, metres (the configured board).
    image_points : list of (N_i, 2) arrays
        Their pixels ``(u, v)``.
    intrinsics : Intrinsics
    distortion : Distortion
        ``plumb_bob``/``rational_polynomial``/``none`` (OpenCV's model), or
        ``equidistant`` (points undistorted with ``cv2.fisheye`` first).

    Returns
    -------
    ndarray, shape (V, 4, 4)
        Planar targets: IPPE (exact for planes), refined by Levenberg-Marquardt.
    """
    import cv2

    K = np.asarray(intrinsics.K, dtype=float)
    coefficients = np.asarray(distortion.coefficients, dtype=float)
    out = np.zeros((len(object_points), 4, 4))
    for v, (obj, img) in enumerate(zip(object_points, image_points)):
        obj = np.ascontiguousarray(obj, dtype=np.float64).reshape(-1, 3)
        img = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 1, 2)
        if len(obj) < 4 or len(obj) != len(img):
            raise InvalidInputError(f"view {v}: needs at least 4 matching object and image points, got {len(obj)}")
        if distortion.model == "equidistant":
            img = cv2.fisheye.undistortPoints(img, K, coefficients, P=K)
            dist = np.zeros(5)
        else:
            dist = coefficients if coefficients.size else np.zeros(5)
        planar = np.ptp(obj[:, 2]) < 1e-9
        flags = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_ITERATIVE
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=flags)
        if not ok:
            raise InvalidInputError(f"view {v}: solvePnP found no pose; the detection or intrinsics are wrong")
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
        R, _ = cv2.Rodrigues(rvec)
        out[v, :3, :3] = R
        out[v, :3, 3] = tvec.ravel()
        out[v, 3, 3] = 1.0
    return out
