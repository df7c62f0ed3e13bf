"""Publish static transforms on ``/tf_static`` without tf2_ros.

tf2_ros is not installable from PyPI, so this is the part of its
``StaticTransformBroadcaster`` the node needs: it *takes* a node, keeps one
transform per child frame, and republishes the whole set on every change,
because ``/tf_static`` is latched with depth 1 and a late joiner only ever
sees the last message a publisher sent.

``tf2_msgs`` itself is optional here (it is built by
``scripts/build_tf2_msgs.sh`` in a pip-only environment and always present on a
real ROS install): :func:`tf_message_type` returns ``None`` when it is missing
and the node then publishes ``~/extrinsic`` only.

:class:`StaticTreeListener` is the other direction, for ``tf_child_frame``:
the node reads the robot's ``/tf_static`` (the URDF's ``camera_link ->
camera_optical_frame``) into a core :class:`~camcal_ros.core.tf_buffer.TfBuffer`
to hang the calibrated transform on ``camera_link``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from geometry_msgs.msg import TransformStamped
from rclpy.node import Node

from ..core.tf_buffer import TfBuffer
from .qos import STATIC_TF_QOS

TF_STATIC_TOPIC = "/tf_static"


def tf_message_type() -> type | None:
    """``tf2_msgs.msg.TFMessage`` if it is importable, else ``None``."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


class StaticTransformPublisher:
    """Latched publisher of static transforms, one per child frame.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the publisher.
    topic : str
        Normally ``/tf_static``; tests may use another name.

    Raises
    ------
    ImportError
        If ``tf2_msgs`` is not importable (check :func:`tf_message_type` first).
    """

    def __init__(self, node: Node, topic: str = TF_STATIC_TOPIC) -> None:
        message_type = tf_message_type()
        if message_type is None:
            raise ImportError("tf2_msgs is not installed; run scripts/build_tf2_msgs.sh VENV_DIR")
        self._node = node
        self._message_type = message_type
        self._publisher: Any = node.create_publisher(message_type, topic, STATIC_TF_QOS)
        self._by_child: dict[str, TransformStamped] = {}

    def send(self, transforms: Iterable[TransformStamped]) -> None:
        """Add or replace transforms (keyed by ``child_frame_id``) and publish them all."""
        for transform in transforms:
            self._by_child[transform.child_frame_id] = transform
        self._publisher.publish(self._message_type(transforms=list(self._by_child.values())))

    @property
    def transforms(self) -> list[TransformStamped]:
        """The transforms published last, one per child frame."""
        return list(self._by_child.values())


class StaticTreeListener:
    """``/tf_static`` subscribed as tf2_ros's listener does, each message into a :class:`TfBuffer`.

    Parameters
    ----------
    node : rclpy.node.Node
    buffer : TfBuffer
        Filled with every static edge received (latched: a late joiner gets them).
    callback_group : optional
        Of the subscription (the node gives an inline group: an insertion is microseconds).
    """

    def __init__(self, node: Node, buffer: TfBuffer, callback_group: Any = None) -> None:
        from .inputs import TF_STATIC_INPUT_QOS

        message_type = tf_message_type()
        if message_type is None:
            raise ImportError("tf2_msgs is not installed; run scripts/build_tf2_msgs.sh VENV_DIR")
        self.buffer = buffer
        self._logger = node.get_logger()
        self.subscription = node.create_subscription(
            message_type, TF_STATIC_TOPIC, self._on_message, TF_STATIC_INPUT_QOS, callback_group=callback_group
        )

    def _on_message(self, message: Any) -> None:
        try:
            problems = [p for p in self.buffer.add_tf_message(message, static=True) if not p.accepted]
        except Exception as exc:  # a malformed message costs that message, never the node
            self._logger.warning(f"/tf_static: message ignored: {exc}", throttle_duration_sec=5.0)
            return
        for problem in problems:
            self._logger.warning(f"/tf_static: {problem.message}", throttle_duration_sec=5.0)
