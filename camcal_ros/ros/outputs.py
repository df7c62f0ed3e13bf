"""What the node publishes: the calibration, ``~/coverage`` and ``~/status``, and the thread that sends the last two.

``~/camera_info`` (latched CameraInfo), ``~/extrinsic`` (latched
TransformStamped world -> optical frame) and ``/tf_static`` carry the
published calibration (:meth:`Outputs.publish_calibration`, called by the
calibrate service or at start for a stored calibration). ``~/coverage``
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
from ..core.result import jsonable
from ..core.session import SessionSolve
from ..core.transforms import invert_transform
from . import conversions as conv
from .frame_names import FrameNames
from .qos import LATCHED_QOS, STATUS_QOS
from .tf_publisher import StaticTransformPublisher, tf_message_type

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
    transforms: tuple = ()  # TransformStamped published on ~/extrinsic and /tf_static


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
    target_frame : str
        TF name of the target (child of the tracked body).
    """

    def __init__(
        self,
        node: Node,
        frames: FrameNames,
        status: Callable[[], dict],
        coverage: Callable[[], Any],
        publish_target_offset: bool,
        target_frame: str,
    ) -> None:
        self._node = node
        self._frames = frames
        self._status = status
        self._coverage = coverage
        self._publish_target_offset = publish_target_offset
        self._target_frame = target_frame
        self._camera_info_pub = node.create_publisher(CameraInfo, "~/camera_info", LATCHED_QOS)
        self._extrinsic_pub = node.create_publisher(TransformStamped, "~/extrinsic", LATCHED_QOS)
        self._status_pub = node.create_publisher(String, "~/status", STATUS_QOS)
        self._coverage_pub = node.create_publisher(Image, "~/coverage", LATCHED_QOS)
        self.tf: StaticTransformPublisher | None = None
        if tf_message_type() is not None:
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
        """Publish ``calibration`` (and its extrinsics) on ``~/camera_info``, ``~/extrinsic``, ``/tf_static``."""
        stamp = self._node.get_clock().now().to_msg()
        optical, world = self._frames.optical, self._frames.world
        camera_info = conv.calibration_to_camera_info(calibration, optical, stamp)
        transforms: list[TransformStamped] = []
        result = solve.result if solve is not None else None
        if result is not None and result.T_camera_world is not None:
            T_world_camera = invert_transform(result.T_camera_world)
            transforms.append(conv.matrix_to_transform_stamped(T_world_camera, world, optical, stamp))
        if result is not None and result.T_tracked_target is not None and self._publish_target_offset:
            transforms.append(
                conv.matrix_to_transform_stamped(
                    result.T_tracked_target, self._frames.tracked, self._target_frame, stamp
                )
            )
        if result is not None and result.T_camera_tracked is not None:
            # eye-in-hand: tracked -> optical (what a URDF joint holds), and where the target is in the world
            T_tracked_camera = invert_transform(result.T_camera_tracked)
            transforms.append(conv.matrix_to_transform_stamped(T_tracked_camera, self._frames.tracked, optical, stamp))
            if result.T_world_target is not None:
                T = result.T_world_target
                transforms.append(conv.matrix_to_transform_stamped(T, world, self._target_frame, stamp))
        published = PublishedCalibration(calibration, camera_info, solve, source, tuple(transforms))
        self._camera_info_pub.publish(camera_info)
        if transforms:
            self._extrinsic_pub.publish(transforms[0])
            if self.tf is not None:
                self.tf.send(transforms)
        with self._lock:
            self._published = published
        return published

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
