"""The node's camera-rig mode (``image_topics`` set): N cameras calibrated jointly.

:class:`RigRuntime` is what :class:`~camcal_ros.ros.node.CalibrationNode`
composes instead of its one-camera parts when ``image_topics`` lists two or
more topics. It takes the node (as tf2_ros's broadcasters do) and wires:

Subscribes
    each of ``image_topics`` (sensor_msgs/Image, or CompressedImage with
    ``image_transport: compressed``), and in known_pose mode ``pose_topic``
    (PoseStamped or TransformStamped; ``pose_type: tf`` is refused for rigs).
Publishes
    ``~/<camera_name>/camera_info`` (sensor_msgs/CameraInfo, latched) per
    camera, the rig's transforms on ``/tf_static`` (:mod:`.rig_outputs`), and
    ``~/status`` (std_msgs/String JSON: per camera counts and advice, the
    pairing's stamp spread and refused views, per-pair advice, the calibration).
Services (std_srvs/Trigger)
    ``~/calibrate`` (the joint solve; a failed gate keeps the previous rig
    published), ``~/reset``, ``~/save`` (``<name>.yaml`` per camera and
    ``rig_report.json`` inside ``output_dir``), ``~/commit`` (each camera's
    ``set_camera_info_services`` entry, default ``/<name>/set_camera_info``).

Threads: the spinning thread enqueues (inputs), the rig pipeline thread feeds
the session (:mod:`.rig_pipeline`), pool threads run services and the status
timer. Not in rig mode (yet): ``~/check``, ``~/coverage``, the journal and
``resume``, ``pose_type: tf``.
"""

from __future__ import annotations

import json
import threading
from typing import Any

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from sensor_msgs.srv import SetCameraInfo
from std_srvs.srv import Trigger

from ..core.errors import CalibrationError, ConfigurationError
from ..core.rig_session import RigSession, camera_name_from_topic
from . import conversions as conv
from .executor import InlineCallbackGroup
from .inputs import InputSubscriptions, make_rig_inputs
from .message_loss import MESSAGE_INFO_SUPPORTED
from .pipeline import PoseInput
from .rig_outputs import RigOutputs
from .rig_pipeline import RigPipeline

__all__ = ["RigRuntime", "rig_cameras"]

#: File names ~/save writes inside output_dir (besides <camera_name>.yaml per camera).
RIG_REPORT_FILE = "rig_report.json"


def rig_cameras(options: Any) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """``(names, image_topics, set_camera_info services)`` of the rig the parameters describe.

    Raises
    ------
    ConfigurationError
        Fewer than two topics, or name / service lists of another length, naming the parameters.
    """
    topics = tuple(options.image_topics)
    names = tuple(options.camera_names) or tuple(camera_name_from_topic(t) for t in topics)
    services = tuple(options.set_camera_info_services) or tuple(f"/{n}/set_camera_info" for n in names)
    problems = []
    if len(topics) < 2:
        problems.append(f"image_topics: a rig needs at least two topics, got {list(topics)} (or use image_topic)")
    if len(names) != len(topics):
        problems.append(f"camera_names: {len(names)} names for {len(topics)} image_topics")
    if len(services) != len(names):
        problems.append(f"set_camera_info_services: {len(services)} services for {len(names)} cameras")
    if problems:
        raise ConfigurationError("camera rig: " + "; ".join(problems))
    return names, topics, services


class RigRuntime:
    """The rig mode of a node (module notes): session, inputs, pipeline, outputs, services, status.

    Parameters
    ----------
    node : CalibrationNode
        Its parameters are declared (``config``, ``options``) and its ``stats`` made.
    """

    def __init__(self, node: Any, config: Any, options: Any, stats: Any) -> None:
        self._node = node
        self._config = config
        self._options = options
        self._stats = stats
        self.names, self.topics, services = rig_cameras(options)
        if config.resume:
            raise ConfigurationError("camera rig: resume is not supported for rigs yet; set resume: false")
        if options.camera_info_topic:
            stats.warn("camera rig: camera_info_topic is not read in rig mode")
        self.rig = RigSession(config, self.names, self.topics)
        self.outputs = RigOutputs(node, self.names)
        # ~/status follows on its timer (a rig's status pairs every camera's frames: not per frame)
        self.pipeline = RigPipeline(self.rig, stats, None, config.queue_size, options.status_period_s)
        group = ReentrantCallbackGroup()
        self._clients = [node.create_client(SetCameraInfo, s, callback_group=group) for s in services]
        self._calibrate_lock = threading.Lock()
        self.last_calibration: dict | None = None
        self.pipeline.start()
        inputs = make_rig_inputs(
            config, options, self.names, self.topics, self._on_image, self._on_pose, stats.internal_error,
            message_info=MESSAGE_INFO_SUPPORTED,
        )  # fmt: skip
        self.inputs = InputSubscriptions(node, inputs, stats.warn, InlineCallbackGroup())
        for name, handler, callback_group in (
            ("calibrate", self.calibrate, ReentrantCallbackGroup()),
            ("reset", self.reset, reset_save := MutuallyExclusiveCallbackGroup()),
            ("save", self.save, reset_save),
            ("commit", self.commit, MutuallyExclusiveCallbackGroup()),
        ):
            node.create_service(Trigger, f"~/{name}", self._guarded(handler, name), callback_group=callback_group)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        node.create_timer(options.status_period_s, self.publish_status, MutuallyExclusiveCallbackGroup(), clock=steady)
        node.get_logger().info(
            f"calibrating a rig of {', '.join(self.names)} in {config.mode} mode from {', '.join(self.topics)}; "
            f"call {node.resolve_service_name('~/calibrate')} when ~/status shows enough views"
        )

    # -- inputs (spinning thread) ---------------------------------------------------------

    def _on_image(self, camera: str, msg: Any) -> None:
        self.pipeline.put_frame(camera, msg, conv.stamp_to_ns(msg.header.stamp))

    def _on_pose(self, msg: Any) -> None:
        try:
            pose = PoseInput.from_message(msg)
        except conv.RejectedMessage as exc:
            self._stats.reject("pose", exc.reason, str(exc))
            return
        self.pipeline.put_pose(pose)

    # -- services (pool threads) ----------------------------------------------------------

    def _guarded(self, handler: Any, name: str) -> Any:
        def guarded(request: Any, response: Any) -> Any:
            try:
                response.success, response.message = handler()
            except Exception as exc:
                response.success = False
                response.message = f"{self._stats.internal_error(name, exc)} (please report it)"
            (self._node.get_logger().info if response.success else self._node.get_logger().warning)(
                f"{name}: {response.message}"
            )
            return response

        return guarded

    def optical_frames(self) -> list[str]:
        """Each camera's optical frame: its images' header frame, else ``<name>_optical_frame``."""
        return [self.pipeline.frame_id(n) or f"{n}_optical_frame" for n in self.names]

    def calibrate(self) -> tuple[bool, str]:
        from ..commands.calibrate_rig import rig_calibrations

        if not self._calibrate_lock.acquire(blocking=False):
            return False, "a calibration is already running"
        try:
            try:
                solved = self.rig.solve()
            except CalibrationError as exc:
                self.last_calibration = {"success": False, "message": str(exc)}
                return False, str(exc)
            result = solved.result
            failed = self.rig.check_gates(result)
            summary = _rig_summary(result)
            if failed:
                message = "rig rejected by gates (previous calibration stays published): " + "; ".join(failed)
                self.last_calibration = {"success": False, "message": message, **summary}
                return False, message
            planar = not self.rig.known_pose
            alpha = float(self._node.get_parameter("rectify_alpha").value)
            calibrations, _rect, row_rms, notes = rig_calibrations(
                result, solved.image_sizes, alpha, solved.object_points if planar else None, solved.image_points
            )
            world = self._config.world_frame or "world"
            tracked = self._options.tracked_frame or "tracked"
            self.outputs.publish(solved, calibrations, self.optical_frames(), world, tracked, row_rms)
            baselines = ", ".join(f"{t['name']} {t['baseline_mm']:.2f} mm" for t in summary["transforms"])
            message = f"published {len(self.names)} cameras; {baselines}; RMS {result.rms_px:.3f} px"
            self.last_calibration = {"success": True, "message": message, "notes": notes, **summary}
            return True, message
        finally:
            self._calibrate_lock.release()
            self.publish_status()

    def reset(self) -> tuple[bool, str]:
        self.pipeline.reset()
        self._stats.reset_counts()
        return True, "every camera's views dropped"

    def save(self) -> tuple[bool, str]:
        from ..core.camera_yaml import write_camera_yaml
        from ..core.fileio import atomic_write

        published = self.outputs.published
        if published is None:
            return (
                False,
                f"nothing to save: no rig calibration yet (call {self._node.resolve_service_name('~/calibrate')})",
            )
        directory = self._config.output_path
        directory.mkdir(parents=True, exist_ok=True)
        written = [write_camera_yaml(directory / f"{c.camera_name}.yaml", c) for c in published.calibrations]
        report = published.solve.result.to_dict()
        report["pairing"] = published.solve.pairing.summary(self.names)
        report["rectified_row_rms_px"] = published.row_rms_px
        report["status"] = self.status()
        path = directory / RIG_REPORT_FILE
        atomic_write(path, json.dumps(report, indent=1, default=str) + "\n")
        return True, "wrote " + ", ".join(str(p) for p in [*written, path])

    def commit(self) -> tuple[bool, str]:
        published = self.outputs.published
        if published is None:
            return False, "nothing to commit: no rig calibration yet"
        timeout_s = float(self._node.get_parameter("commit_timeout_s").value)
        outcomes, ok = [], True
        for name, client, info in zip(self.names, self._clients, published.camera_infos):
            if not client.wait_for_service(timeout_sec=timeout_s):
                outcomes.append(f"{name}: no service {client.srv_name} after {timeout_s:g} s")
                ok = False
                continue
            future = client.call_async(SetCameraInfo.Request(camera_info=info))
            answered = threading.Event()
            future.add_done_callback(lambda _f, e=answered: e.set())
            if not answered.wait(timeout_s):
                client.remove_pending_request(future)
                outcomes.append(f"{name}: {client.srv_name} did not answer within {timeout_s:g} s")
                ok = False
                continue
            answer = future.result()
            if answer is None or not answer.success:
                outcomes.append(f"{name}: refused: {answer.status_message if answer is not None else 'no response'}")
                ok = False
            else:
                outcomes.append(f"{name}: committed to {client.srv_name}")
        return ok, ("; ".join(outcomes) if ok else "commit failed: " + "; ".join(outcomes))

    # -- status ---------------------------------------------------------------------------

    def status(self) -> dict:
        """What ``~/status`` carries in rig mode: the rig session's status (per camera, pairing,
        advice) plus the node's counts, the inputs' QoS and the last calibration."""
        status = self.rig.status()  # the sessions lock themselves; the pipeline is never held up
        status.update(self._stats.snapshot())
        counts = self.pipeline.counts()
        status["received"] = counts["received"]
        status["queued_frames"] = self.pipeline.frames_waiting()
        status["qos"] = self.inputs.summary()
        status["calibration"] = self.last_calibration
        status["published"] = self.outputs.published is not None
        return status

    def publish_status(self) -> None:
        try:
            self.outputs.publish_status(self.status())
        except Exception as exc:  # a status that fails must not stop the timer
            self._stats.internal_error("rig_status", exc)

    def stop(self) -> None:
        self.pipeline.stop()


def _rig_summary(result: Any) -> dict:
    """Per camera intrinsics with formal sigma, and every camera-to-camera transform with its sigmas."""
    cameras = {}
    for name, camera in zip(result.camera_names, result.cameras):
        i = camera.intrinsics
        cameras[name] = {
            "fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy, "rms_px": camera.rms_px,
            "std": {k: float(v) for k, v in camera.std.items() if k in ("fx", "fy", "cx", "cy")},
        }  # fmt: skip
    transforms = [
        {
            "name": t.name,
            "baseline_mm": 1e3 * float((t.T_parent_child[:3, 3] ** 2).sum() ** 0.5),
            "translation_mm": [1e3 * float(v) for v in t.T_parent_child[:3, 3]],
            "std_baseline_mm": t.std.baseline_mm,
            "std_rotation_deg": t.std.angle_deg,
            "cv_std_baseline_mm": None if t.cross_validated_std is None else t.cross_validated_std.baseline_mm,
        }
        for t in result.transforms
    ]
    return {"cameras": cameras, "transforms": transforms, "rms_px": result.rms_px}
