"""What a rig node publishes: per camera ``~/<name>/camera_info`` (latched), the rig on ``/tf_static``, ``~/status``.

Transforms (``T_a_b`` maps points of b into a; a TF edge ``a -> b`` is ``T_a_b``):

* every other camera's optical frame under camera 0's: ``cam0 -> camk`` is
  ``T_cam0_camk`` (the rig frame is camera 0's optical frame);
* known-pose mode, static cameras: also ``world -> cam0`` (``inv(T_cam0_world)``),
  so every camera hangs in the world through camera 0 (a TF frame has one
  parent: ``world -> camk`` directly would compete with ``cam0 -> camk``;
  the tree gives the same ``T_world_camk``);
* known-pose mode, cameras on the tracked frame: ``tracked -> cam0``
  (``inv(T_cam0_tracked)``, the URDF joint).

Two cameras of one image size publish a rectified stereo pair (``R_i``,
``P_i`` with ``P_1[0, 3] = -f' B``, as ``camcal calibrate-images LEFT RIGHT``
writes), which ``stereo_image_proc`` consumes.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import String

from ..core.transforms import invert_transform
from . import conversions as conv
from .qos import LATCHED_QOS, STATUS_QOS
from .tf_publisher import StaticTransformPublisher, tf_message_type

__all__ = ["PublishedRig", "RigOutputs", "rig_transforms"]


@dataclass(frozen=True)
class PublishedRig:
    """The rig calibration in force: its solve, per camera calibration and CameraInfo, the TF edges."""

    solve: Any  # RigSolve
    calibrations: tuple  # CameraCalibration per camera
    camera_infos: tuple[CameraInfo, ...]
    transforms: tuple[TransformStamped, ...]
    row_rms_px: float | None


def rig_transforms(result: Any, optical_frames: list[str], world_frame: str, tracked_frame: str, stamp: Any):
    """The TF edges of a rig (module notes), as TransformStamped."""
    edges = [
        conv.matrix_to_transform_stamped(T, optical_frames[0], optical_frames[k], stamp)
        for k, T in enumerate(result.T_cam0_camk)
        if k > 0
    ]
    if result.T_camera_world is not None:
        T_world_cam0 = invert_transform(result.T_camera_world[0])
        edges.insert(0, conv.matrix_to_transform_stamped(T_world_cam0, world_frame, optical_frames[0], stamp))
    if result.T_camera_tracked is not None:
        T_tracked_cam0 = invert_transform(result.T_camera_tracked[0])
        edges.insert(0, conv.matrix_to_transform_stamped(T_tracked_cam0, tracked_frame, optical_frames[0], stamp))
    return edges


class RigOutputs:
    """Publishers of a rig node (they take the node, as tf2_ros's broadcasters do).

    Parameters
    ----------
    node : rclpy.node.Node
    camera_names : sequence of str
        ``~/<name>/camera_info`` per camera.
    """

    def __init__(self, node: Any, camera_names: tuple[str, ...]) -> None:
        self._node = node
        self._names = tuple(camera_names)
        self._camera_info_pubs = [
            node.create_publisher(CameraInfo, f"~/{name}/camera_info", LATCHED_QOS) for name in camera_names
        ]
        self._status_pub = node.create_publisher(String, "~/status", STATUS_QOS)
        self.tf = StaticTransformPublisher(node) if tf_message_type() is not None else None
        self._lock = threading.Lock()
        self._published: PublishedRig | None = None

    @property
    def published(self) -> PublishedRig | None:
        with self._lock:
            return self._published

    def publish(
        self,
        solve: Any,
        calibrations: list,
        optical_frames: list[str],
        world_frame: str,
        tracked_frame: str,
        row_rms_px: float | None,
    ) -> PublishedRig:
        """Publish every camera's CameraInfo (frame: its optical frame) and the rig's TF edges."""
        stamp = self._node.get_clock().now().to_msg()
        infos = tuple(conv.calibration_to_camera_info(c, f, stamp) for c, f in zip(calibrations, optical_frames))
        edges = tuple(rig_transforms(solve.result, optical_frames, world_frame, tracked_frame, stamp))
        published = PublishedRig(solve, tuple(calibrations), infos, edges, row_rms_px)
        for publisher, info in zip(self._camera_info_pubs, infos):
            publisher.publish(info)
        if self.tf is not None and edges:
            self.tf.send(edges)
        with self._lock:
            self._published = published
        return published

    def publish_status(self, status: dict) -> None:
        self._status_pub.publish(String(data=json.dumps(status, default=_jsonable)))


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return str(value)
