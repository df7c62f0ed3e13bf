"""The calibration report: one versioned JSON schema, one producer, one one-line summary.

Every writer of ``report.json`` calls :func:`build_report` (``camcal
calibrate-images``, ``camcal calibrate BAG``, and the node's ``/save``), and
``camcal report`` reads it (:func:`check_version`, :mod:`.data`).

Schema, ``report_version`` 1
----------------------------
Everything :meth:`CalibrationResult.to_dict` holds (intrinsics, distortion,
``std``, ``std_cross_validation``, residuals with ``residual_view`` /
``residual_point``, ``per_view_rms_px``, ``model_diagnostics``,
``projection_uncertainty``, ...), plus:

``report_version`` (int), ``producer`` (``"camcal_ros <version>"``)
    What wrote it; a reader refuses versions it does not know.
``fx, fy, cx, cy, skew``
    Flat copies of the intrinsics (pixels).
``image_points`` (N, 2)
    The observed pixel of every residual row (present when the views are given).
``views``
    ``observations``: per solver input view (the index of ``views_used`` and
    ``residual_view``): ``index``, ``name`` (an image file name, or ""),
    ``stamp_ns`` (or None), ``image_points``, ``ids``, ``T_world_tracked`` (or
    None), ``used``, ``rms_px``, ``rejected_reason``; and whatever the producer
    adds (``rejected`` images with reasons, frame counts).
``source``
    Where the data came from: ``{"kind": "images", "directory": ...}``,
    ``{"kind": "recording", ...}`` or ``{"kind": "node", ...}``.
``config``
    The options the calibration ran with (optional).
``ground_truth``, ``truth_comparison``
    Synthetic data only (:func:`camcal_ros.report.truth.compare_with_truth`).
``published_transforms``
    Known poses: every edge the calibration publishes on ``/tf_static``, named
    as published (``parent``, ``child``, ``source``, ``T_parent_child`` 4x4)
    with ``uncertainty`` ``formal`` and ``cross_validated`` (1-sigma per axis
    ``rotation_deg_xyz``, ``translation_mm_xyz`` in the parent frame and their
    root-sum-squares ``rotation_deg``, ``translation_mm``; null when not
    computed), :mod:`camcal_ros.core.published_transforms`. [] in planar mode.
``calibrated_joint``
    The camera's edge as a fixed URDF joint: ``name``, ``parent``, ``child``,
    ``xyz`` (m), ``rpy`` (rad, URDF's fixed-axis roll-pitch-yaw) and
    ``xacro`` (a snippet to paste); null in planar mode.
``pose_noise_estimate``
    The tracker/kinematics noise modelled (``pose_noise``, ``sigma_mm``,
    ``sigma_deg`` per axis, 95 % intervals when estimated); null in planar mode.

Additive fields (``published_transforms``, ``calibrated_joint``,
``pose_noise_estimate``) keep ``report_version`` 1: a reader of version 1
ignores keys it does not know, and a report without them reads as before.

Non-finite floats are written as ``null`` (JSON has no NaN/inf); a ``null``
std of a parameter listed in ``std_undetermined`` means infinite.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from ..core.errors import FileFormatError
from ..core.result import jsonable

__all__ = [
    "REPORT_VERSION",
    "SUPPORTED_VERSIONS",
    "build_report",
    "check_version",
    "dumps",
    "jsonable",
    "summary_line",
    "format_std",
]

#: The version :func:`build_report` writes.
REPORT_VERSION = 1
#: Versions :func:`check_version` accepts (0: reports written before versioning,
#: the plain ``CalibrationResult.to_dict()`` shape, which version 1 extends).
SUPPORTED_VERSIONS = (0, 1)


def _producer() -> str:
    try:
        from importlib.metadata import version

        return f"camcal_ros {version('camcal_ros')}"
    except Exception:  # not installed (a source checkout): still say who wrote it
        return "camcal_ros"


def build_report(
    result,
    *,
    views: Sequence[Any] | None = None,
    view_names: Sequence[str] | None = None,
    source: dict | None = None,
    config: dict | None = None,
    extra_views: dict | None = None,
    truth: dict | None = None,
    comparison: dict | None = None,
    edges: Sequence[Any] | None = None,
) -> dict:
    """The report document (JSON-able dict) of a calibration; the module docstring lists the keys.

    Parameters
    ----------
    result : CalibrationResult
    views : sequence, optional
        The solver's input views, in its order (``views_used`` and
        ``residual_view`` index them): objects with ``image_points`` (N, 2) and
        optionally ``ids``, ``stamp_ns``, ``T_world_tracked``
        (:class:`camcal_ros.core.session.View`, :class:`camcal_ros.core.detection.Detection`).
        Without them the report has no ``image_points`` (``camcal report`` then
        draws no coverage map).
    view_names : sequence of str, optional
        A name per view (image file names), same order.
    source, config : dict, optional
        Where the data came from, and the options used (module docstring).
    extra_views : dict, optional
        Merged into ``views`` (e.g. ``rejected`` images, frame counts).
    truth, comparison : dict, optional
        Ground truth of a synthetic recording and :func:`compare_with_truth` of it.
    edges : sequence of FrameTransform, optional
        The published edges, named as published (the node's frames,
        ``tf_child_frame`` applied); default: :func:`calibrated_transforms`
        of ``result`` with the default frame names.

    Node: ``build_report(result, views=solve.views,
    source={"kind": "node", "node": name, "image_topic": ...}, config=...)``.
    """
    import numpy as np

    report = result.to_dict()
    report = {"report_version": REPORT_VERSION, "producer": _producer(), **report}
    report.update({name: getattr(result.intrinsics, name) for name in ("fx", "fy", "cx", "cy", "skew")})
    observations = []
    if views is not None:
        if view_names is not None and len(view_names) != len(views):
            raise ValueError(f"view_names has {len(view_names)} entries but there are {len(views)} views")
        points = [np.asarray(v.image_points, dtype=float).reshape(-1, 2) for v in views]
        report["image_points"] = [
            points[int(v)][int(p)].tolist() for v, p in zip(result.residual_view, result.residual_point)
        ]
        rms = dict(zip(result.views_used, np.asarray(result.per_view_rms_px).tolist()))
        rejected_in_solve = dict(result.views_rejected)
        for i, v in enumerate(views):
            ids = getattr(v, "ids", None)
            pose = getattr(v, "T_world_tracked", None)
            observations.append(
                {
                    "index": i,
                    "name": "" if view_names is None else str(view_names[i]),
                    "stamp_ns": getattr(v, "stamp_ns", None),
                    "image_points": points[i],
                    "ids": None if ids is None else np.asarray(ids),
                    "T_world_tracked": None if pose is None else np.asarray(pose),
                    "used": i in rms,
                    "rms_px": rms.get(i),
                    "rejected_reason": rejected_in_solve.get(i, ""),
                }
            )
    report["views"] = {"observations": observations, **(extra_views or {})}
    report["source"] = dict(source or {})
    if config is not None:
        report["config"] = config
    if truth is not None:
        report["ground_truth"] = truth
        report["truth_comparison"] = comparison
    report.update(transform_fields(result, edges))
    return jsonable(report, strict=False)


def transform_fields(result, edges: Sequence[Any] | None = None) -> dict:
    """``published_transforms``, ``calibrated_joint`` and ``pose_noise_estimate`` of ``result`` (module docstring)."""
    from ..core.published_transforms import calibrated_transforms, pose_noise_summary, transform_uncertainty, urdf_joint

    if edges is None:
        edges = calibrated_transforms(
            result,
            world_frame="world",
            tracked_frame="tracked",
            optical_frame="camera_optical_frame",
            target_frame="calibration_target",
            include_target_offset=True,
        )
    return {
        "published_transforms": [transform_uncertainty(e) for e in edges],
        "calibrated_joint": urdf_joint(edges[0]) if edges else None,
        "pose_noise_estimate": pose_noise_summary(result),
    }


def dumps(document: Any, indent: int | None = 1) -> str:
    """The one JSON encoding of reports and status documents (numpy values, tuples,
    sets; non-finite floats as ``null``; anything else by ``str``), newline-terminated."""
    return json.dumps(jsonable(document, strict=False), indent=indent, allow_nan=False) + "\n"


def check_version(document: dict, source: str = "<report>") -> int:
    """The report's ``report_version`` (0 when absent: written before versioning).

    Raises
    ------
    FileFormatError
        For a version this camcal_ros does not know, naming both.
    """
    version = document.get("report_version", 0)
    if isinstance(version, bool) or not isinstance(version, int) or version not in SUPPORTED_VERSIONS:
        newest = max(SUPPORTED_VERSIONS)
        hint = (
            "update camcal_ros to read it"
            if isinstance(version, int) and not isinstance(version, bool) and version > newest
            else "it was not written by camcal_ros"
        )
        raise FileFormatError(
            f"{source}: report_version {version!r} is not one this camcal_ros reads "
            f"({', '.join(str(v) for v in SUPPORTED_VERSIONS)}): {hint}"
        )
    return version


def format_std(value: float | None, digits: int = 3) -> str:
    """A std as text: ``-`` when missing, ``inf`` when undetermined."""
    if value is None:
        return "-"
    if math.isinf(value):
        return "inf"
    if math.isnan(value):
        return "nan"
    return f"{value:.{digits}g}"


def _get(source: Any, name: str, default: Any = None) -> Any:
    if isinstance(source, dict):
        return source.get(name, default)
    return getattr(source, name, default)


def summary_line(result: Any) -> str:
    """One line of a calibration: RMS, fx fy cx cy with formal and cross-validated
    1-sigma, views used and whether the solver converged.

    ``result`` is a :class:`CalibrationResult` or a report document (dict).
    The node (``/calibrate`` answers, logs), the CLIs and ``camcal report`` print this.
    """
    intrinsics = _get(result, "intrinsics")
    std = _get(result, "std") or {}
    std_cv = _get(result, "std_cross_validation") or {}
    undetermined = set(_get(result, "std_undetermined") or ())
    parts = []
    for name in ("fx", "fy", "cx", "cy"):
        value = _get(intrinsics, name)
        if name in undetermined:
            parts.append(f"{name} {value:.2f} ± inf")
        elif name not in std:
            parts.append(f"{name} {value:.2f} (fixed)")
        else:
            text = f"{name} {value:.2f} ± {format_std(std[name], 2)}"
            if std_cv.get(name) is not None:
                text += f" (cv {format_std(std_cv[name], 2)})"
            parts.append(text)
    views = len(_get(result, "views_used") or ())
    rms = _get(result, "rms_px")
    rms_text = "-" if rms is None else f"{float(rms):.3f}"
    status = "converged" if _get(result, "success", True) else f"NOT converged ({_get(result, 'status', '?')})"
    return f"RMS {rms_text} px, " + ", ".join(parts) + f" px, {views} views used, {status}"
