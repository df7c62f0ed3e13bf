"""The transforms a calibration publishes, their uncertainty in mm and degrees, and the URDF joint.

One place decides which frames a calibration puts on ``/tf_static`` (the node)
and in ``report.json`` (the node's ``~/save`` and ``camcal calibrate``), so
live and offline name the same edges with the same numbers. No ROS import.

Glossary
--------
``T_parent_child``
    Maps ``child`` points into ``parent`` (the ``TransformStamped`` convention).
published edges
    Eye-to-hand (``camera_mount: static``): ``world -> optical``
    (``T_world_camera = inv(T_camera_world)``) and, when estimated and asked
    for, ``tracked -> target`` (``T_tracked_target``). Eye-in-hand
    (``tracked``): ``tracked -> optical`` (``inv(T_camera_tracked)``, the URDF
    joint) and ``world -> target`` (``T_world_target``). The camera's edge is
    always first.
``tf_child_frame``
    A robot's URDF usually holds ``camera_link -> camera_optical_frame``; the
    camera edge is then re-hung on ``camera_link``:
    ``T_parent_link = T_parent_optical @ inv(T_link_optical)`` with
    ``T_link_optical`` taken from ``/tf_static`` (exact: it is the URDF's), so
    the composition ``T_parent_link @ T_link_optical`` is the calibrated
    ``T_parent_optical`` and no frame gets a second parent.

Uncertainty
-----------
The solver's covariance of a transform ``T_a_b`` (names ``T_a_b.rx .. .tz``)
is of a left perturbation ``R <- exp([w]x) R``, ``t <- t + dt`` (radians about
the axes of ``a``, metres; :mod:`camcal_ros.core.result`). A published edge is
``T_parent_child`` = that transform, or its inverse, times a constant on the
right; to first order (perturbation algebra of SE(3), e.g. Barfoot, "State
Estimation for Robotics", 2017, section 7.1.8):

* inverse ``T_b_a = inv(T_a_b)``: ``w' = -R_ba w``,
  ``dt' = -R_ba [t_ab]x w - R_ba dt`` (``w'`` about the axes of ``b``);
* right factor ``T_p_l = T_p_c @ T_c_l``: ``w' = w``,
  ``dt' = dt - [R_pc t_cl]x w``.

So every published edge carries a 6x6 covariance of ``(w, dt)`` in its parent
frame, reported as per-axis 1-sigma in degrees and millimetres and their
root-sum-squares (``rotation_deg``, ``translation_mm``). ``formal`` is from the
pixel (and modelled pose) noise; ``cross_validated`` rescales it to the
jackknife's per-parameter spread (``std_cross_validation``): the jackknife
gives standard deviations, not correlations, so the formal correlation matrix
is kept and its diagonal replaced (``D_cv C D_cv``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .tf_buffer import TfBuffer
from .transforms import invert_transform

__all__ = [
    "FrameTransform",
    "attach_to_child_frame",
    "calibrated_transforms",
    "pose_noise_summary",
    "static_lookup",
    "transform_uncertainty",
    "urdf_joint",
]

_AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class FrameTransform:
    """One published edge ``parent -> child`` with its uncertainty.

    Attributes
    ----------
    parent, child : str
        TF frame names.
    T_parent_child : (4, 4) array
        Maps ``child`` points into ``parent``; metres.
    source : str
        The result's transform it comes from (``T_camera_world``, ...).
    covariance, covariance_cross_validated : (6, 6) array or None
        Of the left perturbation ``(w, dt)`` of ``T_parent_child``: radians about
        the parent's axes, metres in the parent frame. None when the solve has
        no covariance of ``source`` (or no cross-validation).
    """

    parent: str
    child: str
    T_parent_child: np.ndarray
    source: str
    covariance: np.ndarray | None = None
    covariance_cross_validated: np.ndarray | None = None


def _source_covariances(result, name: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Formal and cross-validated (6, 6) covariance of ``name``'s perturbation, in (rx..tz) order."""
    names = list(getattr(result, "parameter_names", ()) or ())
    wanted = [f"{name}.{axis}" for axis in _AXES]
    if not all(w in names for w in wanted):
        return None, None
    index = [names.index(w) for w in wanted]
    covariance = np.asarray(result.covariance, dtype=float)[np.ix_(index, index)]
    if not np.all(np.isfinite(covariance)):
        return None, None
    std_cv = getattr(result, "std_cross_validation", None) or {}
    cv_values = np.array([float(std_cv.get(w, math.nan)) for w in wanted])
    if not np.all(np.isfinite(cv_values)):
        return covariance, None
    formal = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        correlation = covariance / np.outer(formal, formal)
    correlation = np.where(np.isfinite(correlation), correlation, 0.0)
    np.fill_diagonal(correlation, 1.0)
    return covariance, correlation * np.outer(cv_values, cv_values)


def _inverse_jacobian(T_a_b: np.ndarray) -> np.ndarray:
    """(6, 6) Jacobian of ``inv(T_a_b)``'s perturbation with respect to ``T_a_b``'s (module docstring)."""
    R_ba = T_a_b[:3, :3].T
    J = np.zeros((6, 6))
    J[:3, :3] = -R_ba
    J[3:, :3] = -R_ba @ _skew(T_a_b[:3, 3])
    J[3:, 3:] = -R_ba
    return J


def _right_factor_jacobian(T_p_c: np.ndarray, T_c_l: np.ndarray) -> np.ndarray:
    """(6, 6) Jacobian of ``T_p_c @ T_c_l``'s perturbation with respect to ``T_p_c``'s (constant ``T_c_l``)."""
    J = np.eye(6)
    J[3:, :3] = -_skew(T_p_c[:3, :3] @ T_c_l[:3, 3])
    return J


def _propagate(J: np.ndarray, *covariances: np.ndarray | None) -> tuple[np.ndarray | None, ...]:
    return tuple(None if c is None else J @ c @ J.T for c in covariances)


def _edge(result, source: str, invert: bool, parent: str, child: str) -> FrameTransform | None:
    T = getattr(result, source, None)
    if T is None:
        return None
    T = np.asarray(T, dtype=float)
    covariance, covariance_cv = _source_covariances(result, source)
    if invert:
        covariance, covariance_cv = _propagate(_inverse_jacobian(T), covariance, covariance_cv)
        T = invert_transform(T)
    return FrameTransform(parent, child, T, source, covariance, covariance_cv)


def calibrated_transforms(
    result,
    *,
    world_frame: str,
    tracked_frame: str,
    optical_frame: str,
    target_frame: str,
    include_target_offset: bool,
) -> tuple[FrameTransform, ...]:
    """The edges ``result`` publishes (module docstring), the camera's first; () in planar mode.

    Parameters
    ----------
    result : CalibrationResult
    world_frame, tracked_frame, optical_frame, target_frame : str
        TF names.
    include_target_offset : bool
        Eye-to-hand: also ``tracked -> target`` when estimated (``estimate_target_offset``).
    """
    edges: list[FrameTransform | None] = []
    if getattr(result, "T_camera_world", None) is not None:
        edges.append(_edge(result, "T_camera_world", True, world_frame, optical_frame))
        if include_target_offset:
            edges.append(_edge(result, "T_tracked_target", False, tracked_frame, target_frame))
    if getattr(result, "T_camera_tracked", None) is not None:
        edges.append(_edge(result, "T_camera_tracked", True, tracked_frame, optical_frame))
        edges.append(_edge(result, "T_world_target", False, world_frame, target_frame))
    return tuple(e for e in edges if e is not None)


def attach_to_child_frame(edge: FrameTransform, child_frame: str, T_child_optical: np.ndarray) -> FrameTransform:
    """``edge`` (``parent -> optical``) re-hung on ``child_frame``: ``parent -> child_frame``.

    Parameters
    ----------
    edge : FrameTransform
        ``T_parent_optical``.
    child_frame : str
        E.g. ``camera_link``.
    T_child_optical : (4, 4) array
        The URDF's ``child_frame -> optical`` (from ``/tf_static``), taken as exact.
    """
    T_optical_child = invert_transform(np.asarray(T_child_optical, dtype=float))
    J = _right_factor_jacobian(edge.T_parent_child, T_optical_child)
    covariance, covariance_cv = _propagate(J, edge.covariance, edge.covariance_cross_validated)
    return FrameTransform(
        edge.parent, child_frame, edge.T_parent_child @ T_optical_child, edge.source, covariance, covariance_cv
    )


def static_lookup(buffer: TfBuffer, parent: str, child: str) -> tuple[np.ndarray | None, str]:
    """``(T_parent_child, "")`` through ``/tf_static`` edges of ``buffer`` only, else ``(None, why)``.

    The transform is composed into a static calibration, so a chain through a
    moving joint (an edge from ``/tf``) is refused, not sampled at some stamp.
    The node and ``camcal calibrate`` both apply this rule.
    """
    chain = buffer.chain(parent, child)
    if not chain:
        return None, f"no {parent} -> {child} on /tf_static"
    static = {(e.parent, e.child) for e in buffer.edges() if e.static}
    moving = [f"{p} -> {c}" for p, c in chain if (p, c) not in static]
    if moving:
        return None, f"{parent} -> {child} passes {', '.join(moving)} on /tf, not /tf_static (a moving joint)"
    found = buffer.lookup(parent, child, 0, 0.0, final=True)
    if not found.ok or found.T_world_tracked is None:
        return None, found.message or f"no {parent} -> {child} on /tf_static"
    return found.T_world_tracked, ""


def _sigmas(covariance: np.ndarray | None) -> dict | None:
    if covariance is None:
        return None
    std = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    return {
        "rotation_deg_xyz": np.degrees(std[:3]).tolist(),
        "translation_mm_xyz": (std[3:] * 1e3).tolist(),
        "rotation_deg": float(np.degrees(math.sqrt(float(np.sum(std[:3] ** 2))))),
        "translation_mm": float(1e3 * math.sqrt(float(np.sum(std[3:] ** 2)))),
    }


def transform_uncertainty(edge: FrameTransform) -> dict:
    """``edge`` as a JSON-able dict: frames, ``T_parent_child``, and 1-sigma in degrees and millimetres.

    ``uncertainty`` holds ``formal`` and ``cross_validated`` (None when not
    computed), each with per-axis ``rotation_deg_xyz`` / ``translation_mm_xyz``
    (about / along the parent's axes) and their root-sum-squares
    ``rotation_deg`` / ``translation_mm``.
    """
    return {
        "parent": edge.parent,
        "child": edge.child,
        "source": edge.source,
        "T_parent_child": edge.T_parent_child.tolist(),
        "uncertainty": {
            "formal": _sigmas(edge.covariance),
            "cross_validated": _sigmas(edge.covariance_cross_validated),
        },
    }


def pose_noise_summary(result) -> dict | None:
    """The tracker/kinematics noise the solve modelled: ``pose_noise`` mode, ``sigma_mm`` and ``sigma_deg``
    per axis (estimated with ``auto``, with 95 % intervals when the solver gives them); None in planar mode."""
    mode = getattr(result, "pose_noise", "")
    if not mode:
        return None
    sigma_m, sigma_rad = result.pose_sigma_m, result.pose_sigma_rad
    out = {
        "pose_noise": mode,
        "estimated": mode == "auto",
        "sigma_mm": None if sigma_m is None else float(sigma_m) * 1e3,
        "sigma_deg": None if sigma_rad is None else math.degrees(float(sigma_rad)),
    }
    components = getattr(result, "variance_components", None) or {}
    interval_m, interval_rad = components.get("pose_sigma_m_interval"), components.get("pose_sigma_rad_interval")
    if interval_m is not None:
        out["sigma_mm_interval_95"] = [float(v) * 1e3 for v in interval_m]
    if interval_rad is not None:
        out["sigma_deg_interval_95"] = [math.degrees(float(v)) for v in interval_rad]
    if components.get("at_ceiling"):
        out["at_ceiling"] = True
    return out


def _joint_name(parent: str, child: str) -> str:
    return "".join(c if c.isalnum() or c == "_" else "_" for c in f"{parent}_to_{child}_calibrated")


def urdf_joint(edge: FrameTransform) -> dict:
    """The fixed URDF joint holding ``edge``: ``name``, ``parent``, ``child``, ``xyz`` (m), ``rpy`` (rad), ``xacro``.

    ``rpy`` is URDF's fixed-axis roll, pitch, yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
    ``xacro`` is a snippet to paste into the robot's description (it replaces
    the nominal joint of ``child``, which must not keep another parent).
    """
    from scipy.spatial.transform import Rotation

    T = edge.T_parent_child
    xyz = [float(v) for v in T[:3, 3]]
    # extrinsic x-y-z angles: R = Rz(yaw) @ Ry(pitch) @ Rx(roll), URDF's convention
    rpy = [float(v) for v in Rotation.from_matrix(T[:3, :3]).as_euler("xyz")]
    name = _joint_name(edge.parent, edge.child)
    xacro = (
        '<?xml version="1.0"?>\n'
        "<!-- calibrated by camcal_ros: replaces the nominal joint of "
        f"{edge.child} (a tf frame has one parent) -->\n"
        '<robot xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        f'  <joint name="{name}" type="fixed">\n'
        f'    <parent link="{edge.parent}"/>\n'
        f'    <child link="{edge.child}"/>\n'
        f'    <origin xyz="{xyz[0]:.9g} {xyz[1]:.9g} {xyz[2]:.9g}" rpy="{rpy[0]:.9g} {rpy[1]:.9g} {rpy[2]:.9g}"/>\n'
        "  </joint>\n"
        "</robot>\n"
    )
    return {"name": name, "parent": edge.parent, "child": edge.child, "xyz": xyz, "rpy": rpy, "xacro": xacro}
