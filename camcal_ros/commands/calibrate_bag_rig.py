"""``camcal calibrate BAG --image-topics /left/image_raw,/right/image_raw``: a camera rig from a recording.

The images of every listed topic (and the tracked poses in known-pose mode)
are fed, in log-time order, into one
:class:`~camcal_ros.core.rig_session.RigSession` (the same the node drives
with ``image_topics``), with the node's parameters: frames of different
cameras are one rig view when their stamps agree within
``rig_sync_tolerance_s``. Output: ``OUT/<camera_name>.yaml`` per camera
(``--output-dir``; two cameras of one size are a rectified stereo pair as
``camcal calibrate-images LEFT RIGHT`` writes them), ``--report`` a JSON with
every camera, every camera-to-camera transform and its sigmas, the pairing
(stamp spread, refused views), per-camera and per-pair advice and, for
``camcal synth --rig`` recordings, the errors against the truth. A failed gate
(each camera's, and ``gates.max_baseline_std_mm``) exits 1 and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RigFeedSummary", "camera_names_for", "compare_rig_with_truth", "feed_rig_recording", "run_rig_bag"]


def split_topics(value: Any) -> list[str]:
    """``"/a/image_raw, /b/image_raw"`` or a list -> the topics (empty entries dropped)."""
    items = value.split(",") if isinstance(value, str) else list(value or [])
    return [str(t).strip() for t in items if str(t).strip()]


def camera_names_for(topics: list[str], given: Any = None) -> list[str]:
    """The cameras' names: ``given`` (comma-separated or a list) or each topic's namespace.

    Raises
    ------
    ConfigurationError
        A count that differs from the topics', or names that are not unique.
    """
    from ..core.errors import ConfigurationError
    from ..core.rig_session import camera_name_from_topic

    names = split_topics(given) if given else [camera_name_from_topic(t) for t in topics]
    if len(names) != len(topics):
        raise ConfigurationError(f"{len(names)} camera names ({', '.join(names)}) for {len(topics)} image topics")
    if len(set(names)) != len(names) or not all(names):
        raise ConfigurationError(
            f"the cameras' names {names} (from the topics' namespaces) are not unique: pass --camera-names a,b"
        )
    return names


@dataclass
class RigFeedSummary:
    """What :func:`feed_rig_recording` did: per camera images read and accepted, rejection reasons."""

    image_topics: dict[str, str]  # camera -> topic read
    pose_topic: str
    images: Counter = field(default_factory=Counter)
    accepted: Counter = field(default_factory=Counter)
    rejected: dict[str, Counter] = field(default_factory=dict)
    poses: int = 0
    damage: Any = None


def _resolve(topics: dict, wanted: list[str], image_transport: str) -> list[str]:
    from ..core.errors import InsufficientDataError
    from .calibrate_bag import IMAGE_TYPES, _type_topics

    out = []
    candidates = ", ".join(_type_topics(topics, IMAGE_TYPES)) or "none"
    for topic in wanted:
        compressed = topic.rstrip("/") + "/compressed"
        if image_transport == "compressed" or (topic not in topics and compressed in topics):
            topic = compressed
        if topic not in topics or topics[topic].type_name not in IMAGE_TYPES:
            raise InsufficientDataError(
                f"the recording has no image topic {topic}; image topics in it: {candidates} (fix --image-topics)"
            )
        out.append(topic)
    return out


def feed_rig_recording(rig, reader, image_topics: list[str], pose_topic: str = "") -> RigFeedSummary:
    """Feed the recording's images (one topic per camera, in camera order) and poses to ``rig``.

    As :func:`~camcal_ros.commands.calibrate_bag.feed_recording` per message:
    header stamps, images converted to grey as the node converts them, poses to
    :meth:`RigSession.add_pose`; at the end every pending frame is decided.
    """
    from ..core.errors import CalibrationError
    from .calibrate_bag import IMAGE_UNREADABLE, _stamp_ns, image_for_detection, recorded_pose

    topics = reader.topics()
    camera_of = dict(zip(image_topics, rig.camera_names))
    summary = RigFeedSummary(dict(zip(rig.camera_names, image_topics)), pose_topic)
    summary.rejected = {n: Counter() for n in rig.camera_names}

    def decided(camera: str, decision) -> None:
        if decision.pending:
            return
        if decision.accepted:
            summary.accepted[camera] += 1
        else:
            summary.rejected[camera][decision.reason] += 1

    def damaged(error) -> None:
        summary.damage = error

    wanted = list(image_topics) + ([pose_topic] if pose_topic else [])
    for recorded in reader.messages(wanted, on_damage=damaged):
        message = recorded.message
        camera = camera_of.get(recorded.topic)
        if camera is not None:
            summary.images[camera] += 1
            try:
                stamp_ns = _stamp_ns(message)
                gray = image_for_detection(message, topics[recorded.topic].type_name)
            except (CalibrationError, KeyError, AttributeError, TypeError, ValueError):
                summary.rejected[camera][IMAGE_UNREADABLE] += 1
                continue
            decided(camera, rig.add_image(camera, gray, stamp_ns))
        else:
            summary.poses += 1
            pose = recorded_pose(message)
            if pose is not None:
                rig.add_pose(*pose)
        for camera_name, late in rig.poll():
            decided(camera_name, late)
    for camera_name, late in rig.flush():
        decided(camera_name, late)
    return summary


def compare_rig_with_truth(result, truth: dict) -> dict | None:
    """Errors of every camera's intrinsics and of every ``T_cam0_camk`` against a ``camcal synth --rig`` truth.

    Returns None when ``truth`` is not a rig's or names other cameras. Per
    camera: ``fx fy cx cy`` error (px) and in formal sigmas; per camera k > 0:
    ``T_cam0_camk`` translation error (mm, per axis, in formal and
    cross-validated sigmas) and rotation error (deg, rotation vector of
    ``R_est R_true^T``, per axis in sigmas).
    """
    from ..core.transforms import matrix_to_rodrigues

    if not truth or truth.get("camera_names") != list(result.camera_names):
        return None
    out: dict[str, Any] = {"cameras": {}, "transforms": {}}
    for k, (name, camera, true) in enumerate(zip(result.camera_names, result.cameras, truth["cameras"])):
        row = {}
        for key in ("fx", "fy", "cx", "cy"):
            error = float(getattr(camera.intrinsics, key)) - float(true[key])
            std = camera.std.get(key)
            row[key] = {"error": error, "std": std, "error_sigma": error / std if std else None}
        out["cameras"][name] = row
        if k == 0:
            continue
        T, T_true = result.T_cam0_camk[k], np.asarray(true["T_cam0_camk"])
        dt_mm = 1e3 * (T[:3, 3] - T_true[:3, 3])
        w_deg = np.degrees(matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T))
        formal, cv = result.relative_std[k], result.cross_validated_std[k]
        out["transforms"][f"T_{result.camera_names[0]}_{name}"] = {
            "translation_error_mm": dt_mm.tolist(),
            "rotation_error_deg": w_deg.tolist(),
            "translation_error_sigma": (dt_mm / np.asarray(formal.translation_mm)).tolist(),
            "rotation_error_sigma": (w_deg / np.asarray(formal.rotation_deg)).tolist(),
            "translation_error_sigma_cv": None if cv is None else (dt_mm / np.asarray(cv.translation_mm)).tolist(),
            "baseline_error_mm": float(np.linalg.norm(T[:3, 3]) - np.linalg.norm(T_true[:3, 3])) * 1e3,
        }
    return out


def _comparison_text(comparison: dict) -> str:
    lines = []
    for name, t in comparison["transforms"].items():
        dt, z = t["translation_error_mm"], t["translation_error_sigma"]
        lines.append(
            f"{name} error vs truth: ({dt[0]:+.3f}, {dt[1]:+.3f}, {dt[2]:+.3f}) mm = "
            f"({z[0]:+.2f}, {z[1]:+.2f}, {z[2]:+.2f}) σ, rotation "
            f"{float(np.linalg.norm(t['rotation_error_deg'])):.4f} deg"
        )
    return "\n".join(lines)


def run_rig_bag(args: argparse.Namespace, config, node_params: dict, image_topics: list[str]) -> int:
    """``camcal calibrate BAG --image-topics ...`` (``args`` of ``camcal calibrate``)."""
    from ..bag.reader import BagReader, RecordingError
    from ..core.camera_yaml import write_camera_yaml
    from ..core.errors import CalibrationError, ConfigurationError, InsufficientDataError
    from ..core.fileio import atomic_write
    from ..core.result import jsonable
    from ..core.rig_session import RigSession
    from .calibrate_bag import POSE_TYPES
    from .calibrate_rig import Pairing, rig_calibrations, stereo_report, summarize_rig

    output_dir = getattr(args, "output_dir", None)
    if output_dir is None:
        raise ConfigurationError("a rig writes one YAML per camera: pass --output-dir OUT (not --output)")
    if config.mode == "known_pose" and str(node_params.get("pose_type", "")) == "tf":
        raise ConfigurationError("camera rigs read poses from a pose topic; pose_type tf is not supported for rigs yet")
    names = camera_names_for(image_topics, getattr(args, "camera_names", None) or node_params.get("camera_names"))
    reader = BagReader(args.bag)
    topics = reader.topics()
    read_topics = _resolve(topics, image_topics, str(node_params.get("image_transport", "raw")))
    pose_topic = ""
    if config.mode == "known_pose":
        pose_topic = config.pose_topic
        if pose_topic not in topics or topics[pose_topic].type_name not in POSE_TYPES:
            raise InsufficientDataError(
                f"known_pose mode needs the tracked pose on {pose_topic}, which the recording does not have "
                "(pass --pose-topic, or --mode planar)"
            )
    try:
        truth = reader.ground_truth()
    except RecordingError as exc:
        print(f"camcal calibrate: warning: ground truth unreadable, comparison skipped: {exc}", file=sys.stderr)
        truth = None
    rig = RigSession(config, names, image_topics)
    print(
        f"camcal calibrate: {args.bag}: rig of {', '.join(names)} ({config.mode} mode, "
        f"rig_sync_tolerance_s {config.rig_sync_tolerance_s:g})",
        file=sys.stderr,
    )
    summary = feed_rig_recording(rig, reader, read_topics, pose_topic)
    if summary.damage is not None:
        print(f"warning: recording damaged, calibrating on what survives before it: {summary.damage}", file=sys.stderr)
    status = rig.status()
    try:
        solved = rig.solve()
    except CalibrationError as exc:
        counts = "; ".join(
            f"{n}: {summary.images[n]} frames, {summary.accepted[n]} accepted, rejected "
            + (", ".join(f"{r} {c}" for r, c in summary.rejected[n].most_common()) or "none")
            for n in names
        )
        raise type(exc)(f"{exc} ({counts})") from exc
    result = solved.result
    alpha = float(node_params.get("rectify_alpha", 0.0))
    planar = not rig.known_pose
    calibrations, rectification, row_rms, notes = rig_calibrations(
        result, solved.image_sizes, alpha, solved.object_points if planar else None, solved.image_points
    )
    spread = (
        f"stamp spread median {1e3 * (solved.pairing.spread_median_s or 0.0):.3f} ms, max "
        f"{1e3 * (solved.pairing.spread_max_s or 0.0):.3f} ms; {solved.pairing.refused} views refused"
    )
    if planar:
        rule = f"stamps within rig_sync_tolerance_s {config.rig_sync_tolerance_s:g} s; {spread}"
    else:
        rule = f"not needed in known-pose mode (each view has its pose); {spread}"
    pairing_note = Pairing("stamps", [() for _ in solved.pairing.views], rule)
    print(summarize_rig(result, pairing_note, [], row_rms))
    for note in notes:
        print(note)
    for name in names:
        print(
            f"{name}: {summary.images[name]} frames on {summary.image_topics[name]}, {summary.accepted[name]} views"
            + (
                "; rejected " + ", ".join(f"{r} {c}" for r, c in summary.rejected[name].most_common())
                if summary.rejected[name]
                else ""
            )
        )
    for advice in status["advice"]:
        print(f"advice: {advice}")
    comparison = compare_rig_with_truth(result, truth) if truth else None
    if comparison:
        print(_comparison_text(comparison))
    failed = rig.check_gates(result)
    if failed:
        raise CalibrationError(
            "rig rejected by gate" + ("s" if len(failed) > 1 else "") + ": " + "; ".join(failed) + ". Nothing written"
        )
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    written = [write_camera_yaml(output_dir / f"{c.camera_name}.yaml", c) for c in calibrations]
    if args.report:
        report = result.to_dict()
        report["kind"] = "rig"
        report["source"] = {
            "kind": "recording",
            "path": str(reader.path),
            "image_topics": summary.image_topics,
            "pose_topic": pose_topic,
            "images": dict(summary.images),
            "accepted": dict(summary.accepted),
            "rejected": {n: dict(c) for n, c in summary.rejected.items()},
            "poses": summary.poses,
            "damaged": summary.damage is not None,
        }
        report["pairing"] = solved.pairing.summary(names)
        report["rig_status"] = status
        report["gates"] = {"max_baseline_std_mm": config.gates.max_baseline_std_mm, "failed": failed}
        report["notes"] = notes
        if rectification is not None:
            report["stereo"] = stereo_report(rectification, names, row_rms)
        if comparison is not None:
            report["comparison"] = comparison
        report["config"] = config.to_params()
        atomic_write(args.report, json.dumps(jsonable(report, strict=False), indent=1, allow_nan=False) + "\n")
    print("wrote " + ", ".join(str(p) for p in written) + (f" and {args.report}" if args.report else ""))
    return 0
