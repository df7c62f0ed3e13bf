"""How the node words a calibration: ``~/status`` pieces and service answers.

Pure functions over core values (no ROS calls), so that what a user reads is
rendered in one place from codes and numbers, never parsed back.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..core.observations import View
from ..core.published_transforms import FrameTransform, pose_noise_summary, transform_uncertainty
from ..core.result import CalibrationResult

__all__ = ["MAX_NAMED_VIEWS", "calibration_summary", "node_status", "rejected_text", "uncertainty_summary"]

#: Views named in a calibrate response when the solver left some out.
MAX_NAMED_VIEWS = 3


def uncertainty_summary(result: CalibrationResult | None, edges: Sequence[FrameTransform] = ()) -> dict:
    """``std`` (formal 1-sigma of every free parameter), ``std_cross_validation``
    (fx, fy, cx, cy where the solver computed it), ``transform_uncertainty`` (each edge of
    ``edges``: frames, ``T_parent_child`` and its formal and cross-validated
    1-sigma in degrees and mm, :func:`~camcal_ros.core.published_transforms.transform_uncertainty`)
    and ``pose_noise`` (the tracker/kinematics noise modelled, mm and degrees
    per axis; null in planar mode) of ``result``; {} without one."""
    if result is None:
        return {}
    return {
        "std": {k: float(v) for k, v in result.std.items()},
        "std_cross_validation": {
            k: float(v) for k, v in (result.std_cross_validation or {}).items() if k in ("fx", "fy", "cx", "cy")
        },
        "transform_uncertainty": [transform_uncertainty(edge) for edge in edges],
        "pose_noise": pose_noise_summary(result),
    }


def rejected_text(rejected: list[tuple[View, str]]) -> str:
    """``; left out N views: image at T s (reason), ...`` naming views the solver rejected ("" if none)."""
    if not rejected:
        return ""
    named = ", ".join(
        f"image at {view.stamp_ns * 1e-9:.6f} s ({reason})" for view, reason in rejected[:MAX_NAMED_VIEWS]
    )
    more = f" and {len(rejected) - MAX_NAMED_VIEWS} more" if len(rejected) > MAX_NAMED_VIEWS else ""
    return f"; left out {len(rejected)} view{'s' if len(rejected) > 1 else ''}: {named}{more}"


def calibration_summary(published: Any) -> dict | None:
    """``~/status`` ``calibration``: what is published (a :class:`~camcal_ros.ros.outputs.PublishedCalibration`)."""
    if published is None:
        return None
    from .conversions import stamp_to_ns

    intrinsics = published.calibration.intrinsics
    summary = {
        "source": published.source,
        "stamp_ns": stamp_to_ns(published.camera_info.header.stamp),
        "image_size": list(published.calibration.image_size),
        "distortion_model": published.calibration.distortion.model,
        "fx": intrinsics.fx,
        "fy": intrinsics.fy,
        "cx": intrinsics.cx,
        "cy": intrinsics.cy,
        "transforms": [f"{t.header.frame_id} -> {t.child_frame_id}" for t in published.transforms],
        "tf_problem": published.tf_problem,
    }
    if published.solve is not None:
        result = published.solve.result
        summary["rms_px"] = float(result.rms_px)
        summary.update(uncertainty_summary(result, published.edges))
    return summary


def node_status(node: Any) -> dict:
    """What ``~/status`` carries for ``node`` (a :class:`~camcal_ros.ros.node.CalibrationNode`).

    ``~/status`` JSON keys: ``session`` (the session's status: views, coverage,
    advice, warnings, its rejection reasons, ``time_jumps``), ``rejected``
    (``"image.<reason>"`` / ``"pose.<code>"`` -> messages this node refused;
    ``internal.<where>`` for a bug met by one message), ``rejected_total``,
    ``dropped_frames`` (latest-frame queue overflow), ``queued_frames``,
    ``received`` and ``lost`` (per input, see :mod:`.message_loss`; ``lost`` is
    null where it cannot be known), ``qos``, ``calibrating``, ``calibration``
    (what is published, with ``std``, ``std_cross_validation``, ``transform_uncertainty``,
    ``pose_noise`` and ``tf_problem``), ``last_calibration``
    (``success``, ``message``, ``rms_px``, ``std``, ``std_cross_validation`` of fx, fy,
    cx, cy, ``transform_uncertainty`` of every edge in mm and degrees, ``pose_noise``,
    ``rejected_views``), ``resumed``, ``journal``,
    ``warnings``, ``headline`` (one line for a person) and ``driver_camera_info``
    when ``camera_info_topic`` is set. What a message that reached the node became
    is always counted: ``rejected`` ``image.*``, ``dropped_frames``, ``queued_frames``,
    or the session's ``frames_seen``; messages lost before it are in ``lost``
    where the RMW numbers them (not on Jazzy).
    ``output_dir`` names the directory in use.
    """
    assert node.pipeline is not None and node.outputs is not None
    with node.pipeline.lock:  # no view accepted but not yet journaled is counted
        session = node.session.status()
        journal = node.pipeline.journal.info()
    counts = {put.name: put.loss.summary() for put in node.inputs.inputs}  # (received, lost)
    published = node.outputs.published
    last = node.handlers.last_calibration
    status = {
        "node": node.get_fully_qualified_name(),
        "mode": node.config.mode,
        "calibrating": node.handlers.calibrating,
        "headline": _headline(session, last, published is not None),
        "session": session,
        **node.stats.snapshot(),
        "queued_frames": node.pipeline.frames_waiting(),
        "received": {name: received for name, (received, _) in counts.items()},
        "lost": {name: lost for name, (_, lost) in counts.items()},
        "qos": node.inputs.summary(),
        "tf_static": node.outputs.tf is not None,
        "calibration": calibration_summary(published),
        "last_calibration": last,
        "time_jumps": session["time_jumps"],
        "resumed": node.resumed,
        "journal": journal,
        "output_dir": str(node.config.output_path),
    }
    info = node.driver_camera_info
    if info is not None:
        status["driver_camera_info"] = {
            "width": int(info.width),
            "height": int(info.height),
            "distortion_model": info.distortion_model,
            "fx": float(info.k[0]),
            "fy": float(info.k[4]),
            "cx": float(info.k[2]),
            "cy": float(info.k[5]),
        }
    return status


def _headline(session: dict, last_calibration: dict | None, published: bool) -> str:
    """One line for a person: the last calibration if it succeeded and nothing changed since, else the session's."""
    if last_calibration is not None and last_calibration["success"] and published:
        return f"calibrated: {last_calibration['message']}; {session['views_accepted']} views now"
    return str(session["message"])
