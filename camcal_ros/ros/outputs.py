"""What the node publishes: the calibration, ``~/coverage`` and ``~/status``, and the thread that sends the last two.

``~/camera_info`` (latched CameraInfo), ``~/extrinsic`` (latched
TransformStamped world -> optical frame) and ``/tf_static`` carry the
published calibration (:meth:`Outputs.publish_calibration`, called by the
calibrate service or at start for a stored calibration). Which edges go out is
:func:`camcal_ros.core.published_transforms.calibrated_transforms`'s choice;
``publish_tf: false`` keeps them off ``/tf_static`` (``~/extrinsic`` still
carries the camera's), and ``tf_child_frame`` (e.g. ``camera_link``) re-hangs
the camera's edge on that frame with the URDF's ``camera_link -> optical``
from ``/tf_static`` (read from the session's TF tree with ``pose_type: tf``,
else by a :class:`~.tf_publisher.StaticTreeListener` of its own), so the
robot's tree keeps its edge and no frame gets two parents. ``~/extrinsic``
always carries the calibrated optical frame's edge, which needs no URDF. ``~/coverage``
(latched rgb8 Image) and ``~/status`` (JSON String, about 1 Hz and on change)
are sent by the output thread: whoever has news (the pipeline after a
decision, the status timer, a service) calls :meth:`Outputs.request`, which
only sets a flag; requests that arrive while it publishes are coalesced, so
no caller ever waits for a render or a publish.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String

from ..core.camera_yaml import CameraCalibration
from ..core.errors import CalibrationError
from ..core.published_transforms import FrameTransform, attach_to_child_frame, calibrated_transforms, static_lookup
from ..core.result import jsonable
from ..core.session import SessionSolve
from ..core.tf_buffer import TfBuffer
from . import conversions as conv
from .frame_names import FrameNames
from .qos import LATCHED_QOS, STATUS_QOS
from .tf_publisher import StaticTransformPublisher, StaticTreeListener, tf_message_type

__all__ = ["Outputs", "PublishedCalibration"]

#: ``~/status`` is published on change at most this often (and periodically anyway).
STATUS_MIN_INTERVAL_S = 0.1


@dataclass(frozen=True)
class PublishedCalibration:
    """What the node currently publishes (and saves, and commits)."""

    calibration: CameraCalibration
    camera_info: CameraInfo
    solve: SessionSolve | None = None  # None for a calibration loaded from calibration_url
    source: str = ""
    transforms: tuple = ()  # TransformStamped published on /tf_static (the camera's first)
    edges: tuple[FrameTransform, ...] = ()  # as on /tf_static (as calibrated with a tf_problem), with uncertainty
    tf_problem: str = ""  # why the camera's edge is not on /tf_static (tf_child_frame without its URDF edge)


class Outputs:
    """The node's publishers, and its output thread.

    Parameters
    ----------
    node : rclpy.node.Node
    frames : FrameNames
    status : callable
        ``status() -> dict``: what ``~/status`` carries.
    coverage : callable
        ``coverage() -> (H, W, 3) uint8 array or None``: the ``~/coverage`` picture.
    publish_target_offset : bool
        Also publish ``T_tracked_target`` (``estimate_target_offset``).
    options : NodeOptions
        ``target_frame`` (TF name of the target), ``publish_tf``, ``tf_child_frame``.
    tf_tree : TfBuffer, optional
        The session's TF tree (``pose_type: tf``); without it and with
        ``tf_child_frame`` set, ``/tf_static`` is subscribed here (with
        ``publish_tf: false`` too: ``report.json``'s joint then names
        ``tf_child_frame``, ready to paste into the URDF).
    """

    def __init__(
        self,
        node: Node,
        frames: FrameNames,
        status: Callable[[], dict],
        coverage: Callable[[], Any],
        publish_target_offset: bool,
        options: Any,
        tf_tree: TfBuffer | None = None,
    ) -> None:
        self._node = node
        self._frames = frames
        self._status = status
        self._coverage = coverage
        self._publish_target_offset = publish_target_offset
        self._target_frame = options.target_frame
        self._publish_tf = bool(options.publish_tf)
        self._tf_child_frame = str(options.tf_child_frame)
        self._tf_tree = tf_tree
        if self._tf_child_frame and tf_tree is None and tf_message_type() is not None:
            # also with publish_tf false: the report's URDF joint is then the one to paste
            from .executor import InlineCallbackGroup

            self._tf_tree = StaticTreeListener(node, TfBuffer(), InlineCallbackGroup()).buffer
        self._camera_info_pub = node.create_publisher(CameraInfo, "~/camera_info", LATCHED_QOS)
        self._extrinsic_pub = node.create_publisher(TransformStamped, "~/extrinsic", LATCHED_QOS)
        self._status_pub = node.create_publisher(String, "~/status", STATUS_QOS)
        self._coverage_pub = node.create_publisher(Image, "~/coverage", LATCHED_QOS)
        self.tf: StaticTransformPublisher | None = None
        if not self._publish_tf:
            node.get_logger().info("publish_tf is false: the calibration goes to ~/extrinsic only, not /tf_static")
        elif tf_message_type() is not None:
            self.tf = StaticTransformPublisher(node)
        else:
            node.get_logger().warning(
                "tf2_msgs is not installed: the extrinsic is published on ~/extrinsic only, not /tf_static"
            )
        self._published: PublishedCalibration | None = None
        self._lock = threading.Lock()  # guards _published and the request flags
        self._wake = threading.Condition(self._lock)
        self._coverage_due = False
        self._status_due = False
        self._status_forced = False
        self._closed = False
        self._last_status = 0.0
        self._thread = threading.Thread(target=self._run, name="camcal-output", daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def published(self) -> PublishedCalibration | None:
        with self._lock:
            return self._published

    # -- calibration (service threads) ---------------------------------------------------

    def publish_calibration(
        self, calibration: CameraCalibration, solve: SessionSolve | None, source: str
    ) -> PublishedCalibration:
        """Publish ``calibration`` (and its extrinsics) on ``~/camera_info``, ``~/extrinsic``, ``/tf_static``.

        ``tf_problem`` of the answer is not empty when the camera's edge could
        not go on ``/tf_static`` (``tf_child_frame`` set, its URDF edge unknown):
        everything else is published and the calibration is kept.
        """
        stamp = self._node.get_clock().now().to_msg()
        camera_info = conv.calibration_to_camera_info(calibration, self._frames.optical, stamp)
        calibrated = self.calibrated_edges(solve.result if solve is not None else None)
        edges, tf_problem = self._as_tf_tree_wants(calibrated)
        extrinsic = [conv.matrix_to_transform_stamped(e.T_parent_child, e.parent, e.child, stamp) for e in calibrated]
        transforms = tuple(conv.matrix_to_transform_stamped(e.T_parent_child, e.parent, e.child, stamp) for e in edges)
        published = PublishedCalibration(
            calibration, camera_info, solve, source, transforms if self.tf is not None else (),
            calibrated if tf_problem else edges, tf_problem,
        )  # fmt: skip
        self._camera_info_pub.publish(camera_info)
        if extrinsic:
            self._extrinsic_pub.publish(extrinsic[0])
        if transforms and self.tf is not None:
            self.tf.send(transforms)
        with self._lock:
            self._published = published
        return published

    def calibrated_edges(self, result: Any) -> tuple[FrameTransform, ...]:
        """The edges ``result`` calibrates, named with the node's frames (the camera's ends in the optical frame)."""
        if result is None:
            return ()
        return calibrated_transforms(
            result,
            world_frame=self._frames.world,
            tracked_frame=self._frames.tracked,
            optical_frame=self._frames.optical,
            target_frame=self._target_frame,
            include_target_offset=self._publish_target_offset,
        )

    def reported_edges(self, result: Any) -> tuple[FrameTransform, ...]:
        """The edges of ``result`` for ``~/status`` and ``report.json``: as ``/tf_static`` carries them
        (``tf_child_frame`` applied), or as calibrated when the camera's cannot be re-hung."""
        calibrated = self.calibrated_edges(result)
        edges, problem = self._as_tf_tree_wants(calibrated)
        return calibrated if problem else edges

    def _as_tf_tree_wants(self, edges: tuple[FrameTransform, ...]) -> tuple[tuple[FrameTransform, ...], str]:
        """``edges`` with the camera's re-hung on ``tf_child_frame``; without its URDF edge, the camera's
        left out and the problem named."""
        if not edges or not self._tf_child_frame:
            return edges, ""
        camera, optical, link = edges[0], edges[0].child, self._tf_child_frame
        why = "tf2_msgs is not installed"
        if self._tf_tree is not None:
            T_link_optical, why = static_lookup(self._tf_tree, link, optical)
            if T_link_optical is not None:
                return (attach_to_child_frame(camera, link, T_link_optical), *edges[1:]), ""
        problem = (
            f"tf_child_frame {link}: {why}; publish the URDF (robot_state_publisher) or clear tf_child_frame "
            f"(the calibration is kept and on ~/extrinsic as {camera.parent} -> {optical}; "
            f"calibrate again once {link} -> {optical} is on /tf_static)"
        )
        return edges[1:], problem

    # -- coverage and status (any thread asks, the output thread publishes) ---------------

    def request(self, coverage: bool = False, status: bool = True, force: bool = False) -> None:
        """Ask the output thread to publish ``~/coverage`` and/or ``~/status`` (never waits)."""
        with self._wake:
            self._coverage_due |= coverage
            self._status_due |= status
            self._status_forced |= force
            self._wake.notify()

    def _run(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._coverage_due or self._status_due or self._closed)
                if self._closed and not (self._coverage_due or self._status_due):
                    return
                coverage, status, forced = self._coverage_due, self._status_due, self._status_forced
                self._coverage_due = self._status_due = self._status_forced = False
            try:
                if coverage:
                    self._send_coverage()
                if status:
                    self._send_status(forced)
            except Exception as exc:  # a bug must not end the thread: the next request retries
                self._node.get_logger().error(f"publishing ~/coverage or ~/status failed: {exc!r}")

    def _send_coverage(self) -> None:
        try:
            coverage_rgb = self._coverage()
        except CalibrationError as exc:
            self._node.get_logger().warning(f"could not render ~/coverage: {exc}", throttle_duration_sec=5.0)
            return
        if coverage_rgb is None:
            return
        stamp = self._node.get_clock().now().to_msg()
        self._coverage_pub.publish(
            conv.numpy_to_image(coverage_rgb, "rgb8", frame_id=self._frames.optical, stamp=stamp)
        )

    def _send_status(self, forced: bool) -> None:
        now = time.monotonic()
        if not forced and now - self._last_status < STATUS_MIN_INTERVAL_S:
            return  # the periodic status follows within status_period_s
        self._last_status = now
        # the package's one JSON encoding (numpy values; NaN and inf as null, valid JSON)
        document = json.dumps(jsonable(self._status(), strict=False), allow_nan=False)
        self._status_pub.publish(String(data=document))

    def stop(self, timeout_s: float = 30.0) -> None:
        """Publish what was requested, then end the thread."""
        with self._wake:
            self._closed = True
            self._wake.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)
