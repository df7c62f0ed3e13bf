"""The node's input subscriptions, with adaptive reliability, and the publishers they cannot hear.

``image_reliability`` / ``pose_reliability`` ``auto`` (the default) subscribe as
``ros2 bag record`` does: once a publisher is seen, RELIABLE if every publisher
offers reliable, else BEST_EFFORT; re-checked every :data:`QOS_CHECK_PERIOD_S`
(rosbag2 polls every 0.1 s too; a graph query, microseconds) so that
publishers appearing, leaving or changing later are followed. ``best_effort``
/ ``reliable`` subscribe at once with that policy; a best-effort publisher a
reliable subscription cannot match is reported.

The same check names a publisher of the wrong type on an input topic (a
TransformStamped on the PoseStamped topic, CompressedImage on the raw one):
DDS never matches it, so nothing would show it but this.

Everything here runs on the spinning thread (construction, and the check's
timer in an inline callback group); :meth:`InputSubscriptions.summary` may be
read from any thread.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.errors import ConfigurationError
from .message_loss import MessageLossCounter
from .qos import reliability_for_offers

__all__ = [
    "QOS_CHECK_PERIOD_S",
    "Input",
    "InputSubscriptions",
    "guarded_input",
    "make_inputs",
    "make_rig_inputs",
    "type_name",
]

#: ``auto`` QoS: how often the publishers of an input are looked at.
QOS_CHECK_PERIOD_S = 0.1


def type_name(msg_type: type) -> str:
    """``sensor_msgs/msg/Image`` for the message class ``Image`` (what the ROS graph reports)."""
    package = msg_type.__module__.split(".")[0]
    return f"{package}/msg/{msg_type.__name__}"


def _publisher_name(info: Any) -> str:
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


@dataclasses.dataclass
class Input:
    """One input subscription; with ``requested == "auto"`` its reliability follows the publishers."""

    name: str  # "image" or "pose": the key in ~/status "qos"
    msg_type: type
    topic: str  # as configured (create_subscription and the graph queries resolve it alike)
    requested: str  # auto | best_effort | reliable
    make_qos: Callable[[str], Any]  # reliability -> QoSProfile
    callback: Callable[..., None]
    callback_group: Any
    loss: MessageLossCounter  # across re-subscriptions
    hint: str = ""  # what to set when a publisher of another type is found
    subscription: Any = None
    reliability: str = ""  # in force; "" while auto waits for a first publisher
    reason: str = ""
    resolved_topic: str = ""  # fully qualified, for logs and ~/status
    unmatched: set = dataclasses.field(default_factory=set)  # best-effort publishers a reliable one misses
    wrong_type: set = dataclasses.field(default_factory=set)  # (publisher, type) already reported

    def summary(self) -> dict:
        return {
            "topic": self.resolved_topic,
            "requested": self.requested,
            "reliability": self.reliability or "waiting for a publisher",
            "reason": self.reason,
        }


class InputSubscriptions:
    """Creates and re-creates the node's input subscriptions.

    Parameters
    ----------
    node : rclpy.node.Node
    inputs : list of Input
    warn : callable
        ``warn(text)``: log and keep for ``~/status``.
    check_group : callback group
        Of the periodic publisher check (an inline group: it only queries the graph).
    """

    def __init__(self, node: Node, inputs: list[Input], warn: Callable[[str], None], check_group: Any) -> None:
        self._node = node
        self._inputs = inputs
        self._warn = warn
        self._lock = threading.Lock()  # guards the fields summary() reads
        for put in inputs:
            put.resolved_topic = node.resolve_topic_name(put.topic)
            if put.requested != "auto":
                self._subscribe(put, put.requested, "as set")
            self._follow_publishers(put)
            if put.subscription is None:
                node.get_logger().info(
                    f"{put.name} QoS on {put.resolved_topic}: auto, subscribing once a "
                    "publisher is seen (reliable if every publisher is, else best effort)"
                )
        self.timer = node.create_timer(
            QOS_CHECK_PERIOD_S, self.check, callback_group=check_group, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    @property
    def inputs(self) -> list[Input]:
        return list(self._inputs)

    def summary(self) -> dict:
        """``{"image": {...}, "pose": {...}}``: topic, requested and chosen reliability, why."""
        with self._lock:
            return {put.name: put.summary() for put in self._inputs}

    def check(self) -> None:
        """Timer: follow the publishers of every input."""
        for put in self._inputs:
            self._follow_publishers(put)

    def _subscribe(self, put: Input, reliability: str, reason: str) -> None:
        """(Re)create ``put``'s subscription with ``reliability`` and say so."""
        previous = put.subscription
        # No QoS-event handlers: each is a waitable that rclpy's executor adds to, and
        # checks in, every wait, in Python; at these message rates that overhead tipped
        # the node into saturation (bench/node_throughput.py). Incompatible publishers
        # are found by the publisher check instead.
        subscription = self._node.create_subscription(
            put.msg_type,
            put.topic,
            put.callback,
            put.make_qos(reliability),
            callback_group=put.callback_group,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False),
        )
        with self._lock:
            put.subscription, put.reliability, put.reason = subscription, reliability, reason
        if previous is not None:
            # after the new one exists: a publisher sees a matched reader throughout
            self._node.destroy_subscription(previous)
        self._node.get_logger().info(f"{put.name} QoS on {put.resolved_topic}: {reliability} ({reason})")

    def _follow_publishers(self, put: Input) -> None:
        """``auto``: subscribe, or re-subscribe, with what every publisher of the right type offers."""
        everyone = self._node.get_publishers_info_by_topic(put.topic)
        expected = type_name(put.msg_type)
        offers = [info for info in everyone if info.topic_type == expected]
        self._report_wrong_type(put, [info for info in everyone if info.topic_type != expected], expected)
        if put.requested != "auto":
            self._report_unmatched(put, offers)
            return
        reliability = _reliability_for(offers)
        if reliability is None or reliability == put.reliability:
            return  # no publisher (yet, or any more): keep what is there
        if reliability == "reliable":
            reason = (
                "auto: the publisher offers reliable"
                if len(offers) == 1
                else f"auto: all {len(offers)} publishers offer reliable"
            )
        else:
            weaker = [info for info in offers if info.qos_profile.reliability != ReliabilityPolicy.RELIABLE]
            names = ", ".join(sorted({_publisher_name(info) for info in weaker}))
            reason = (
                f"auto: {len(weaker)} of {len(offers)} publishers offer best effort ({names}); "
                "a reliable subscription would not match them"
            )
        self._subscribe(put, reliability, reason)

    def _report_wrong_type(self, put: Input, wrong: list, expected: str) -> None:
        """Warn once per publisher and type: DDS never matches it, so nothing else would show it."""
        for info in wrong:
            key = (_publisher_name(info), info.topic_type)
            if key in put.wrong_type:
                continue
            put.wrong_type.add(key)
            self._warn(
                f"publisher {key[0]} of type {info.topic_type} on topic {put.resolved_topic}, expected {expected}: "
                f"none of its messages reach the node{put.hint}"
            )

    def _report_unmatched(self, put: Input, offers: list) -> None:
        """Warn (once per set of such publishers) about publishers a reliable subscription cannot match."""
        unmatched = set()
        if put.reliability == "reliable":
            unmatched = {
                _publisher_name(info) for info in offers if info.qos_profile.reliability != ReliabilityPolicy.RELIABLE
            }
        if unmatched == put.unmatched:
            return
        put.unmatched = unmatched
        if unmatched:
            self._warn(
                f"{', '.join(sorted(unmatched))} publish{'es' if len(unmatched) == 1 else ''} {put.resolved_topic} "
                f"best effort, which the reliable {put.name} subscription cannot match: nothing from "
                f"{'it' if len(unmatched) == 1 else 'them'} reaches the node; set {put.name}_reliability: auto "
                "(or best_effort)"
            )


def _reliability_for(offers: list) -> str | None:
    return reliability_for_offers(info.qos_profile.reliability for info in offers)


def guarded_input(callback: Callable[[Any], None], loss: MessageLossCounter, on_error: Callable, message_info: bool):
    """``callback(msg)`` guarded (a bug costs one message, never the node) and counted in ``loss``.

    rclpy (Iron and later) passes a MessageInfo when the callback takes two
    parameters, so the wrapper has two then (``message_info``), one otherwise.
    """
    where = callback.__name__.lstrip("_")

    def run(msg: Any, info: Any) -> None:
        try:
            loss.count(info)
            callback(msg)
        except Exception as exc:
            on_error(where, exc)

    if message_info:
        return run
    return lambda msg: run(msg, None)


def make_inputs(
    config: Any,
    options: Any,
    on_image: Callable,
    on_pose: Callable,
    on_error: Callable,
    message_info: bool,
    on_tf: Callable[[Any, bool], None] | None = None,
) -> list[Input]:
    """The image input, and in known_pose mode the pose input, as the parameters say.

    Each has an inline callback group of its own: a pose never waits for an image
    callback, nor an image for a pose, and neither is handed to a pool thread.
    With ``pose_type: tf`` the pose inputs are ``/tf`` (``pose_reliability``,
    :data:`TF_DEPTH` deep) and ``/tf_static`` (:data:`TF_STATIC_INPUT_QOS`), whose
    callbacks hand each TFMessage to ``on_tf(message, static)`` as it is.
    """
    from sensor_msgs.msg import CompressedImage, Image

    from .executor import InlineCallbackGroup
    from .qos import IMAGE_HISTORY_DEPTH, image_qos

    image_depth = max(IMAGE_HISTORY_DEPTH, config.queue_size)  # the node's queue drops (and counts), not DDS
    compressed = options.image_transport == "compressed"
    image_loss = MessageLossCounter()
    inputs = [
        Input(
            "image",
            CompressedImage if compressed else Image,
            config.image_topic.rstrip("/") + "/compressed" if compressed else config.image_topic,
            options.image_reliability,
            lambda reliability: image_qos(reliability, image_depth),
            guarded_input(on_image, image_loss, on_error, message_info),
            InlineCallbackGroup(),
            image_loss,
            hint=" (set image_transport: raw or compressed to match)",
        )
    ]
    if config.mode == "known_pose" and options.pose_type == "tf":
        if on_tf is None:
            raise ValueError("pose_type tf needs on_tf")
        inputs.extend(_tf_inputs(on_tf, on_error, message_info, options.pose_reliability))
    elif config.mode == "known_pose":
        inputs.append(_pose_input(config, options, on_pose, on_error, message_info))
    return inputs


def _pose_input(config: Any, options: Any, on_pose: Callable, on_error: Callable, message_info: bool) -> Input:
    """The PoseStamped (or TransformStamped, ``pose_type``) input on ``pose_topic``."""
    from geometry_msgs.msg import PoseStamped, TransformStamped

    from .executor import InlineCallbackGroup
    from .qos import pose_qos

    transform = options.pose_type == "TransformStamped"
    pose_loss = MessageLossCounter()
    return Input(
        "pose",
        TransformStamped if transform else PoseStamped,
        config.pose_topic,
        options.pose_reliability,
        pose_qos,
        guarded_input(on_pose, pose_loss, on_error, message_info),
        InlineCallbackGroup(),
        pose_loss,
        hint=" (set pose_type: PoseStamped or TransformStamped to match)",
    )


def make_rig_inputs(
    config: Any,
    options: Any,
    camera_names: tuple[str, ...],
    image_topics: tuple[str, ...],
    on_image: Callable[[str, Any], None],
    on_pose: Callable,
    on_error: Callable,
    message_info: bool,
) -> list[Input]:
    """A camera rig's inputs: one image input per camera (``image:<name>``, each in its own inline
    callback group, ``on_image(name, msg)``), and in known_pose mode the pose input (as
    :func:`make_inputs`; ``pose_type: tf`` is not supported for rigs)."""
    from sensor_msgs.msg import CompressedImage, Image

    from .executor import InlineCallbackGroup
    from .qos import IMAGE_HISTORY_DEPTH, image_qos

    if config.mode == "known_pose" and options.pose_type == "tf":
        raise ConfigurationError("camera rigs read poses from pose_topic: pose_type tf is not supported for rigs yet")
    image_depth = max(IMAGE_HISTORY_DEPTH, config.queue_size)
    compressed = options.image_transport == "compressed"
    inputs = []
    for name, topic in zip(camera_names, image_topics):
        loss = MessageLossCounter()

        def on_camera_image(msg: Any, camera: str = name) -> None:
            on_image(camera, msg)

        inputs.append(
            Input(
                f"image:{name}",
                CompressedImage if compressed else Image,
                topic.rstrip("/") + "/compressed" if compressed else topic,
                options.image_reliability,
                lambda reliability: image_qos(reliability, image_depth),
                guarded_input(on_camera_image, loss, on_error, message_info),
                InlineCallbackGroup(),
                loss,
                hint=" (set image_transport: raw or compressed to match)",
            )
        )
    if config.mode == "known_pose":
        inputs.append(_pose_input(config, options, on_pose, on_error, message_info))
    return inputs


#: ``/tf`` history depth: 2 s of a 250 Hz tree (tf2_ros's listener keeps 100).
TF_DEPTH = 500
#: ``/tf_static`` as tf2_ros's listener subscribes it: reliable, transient local, 100 deep
#: (one latched message per publisher; depth 1 could lose one of two arriving together).
TF_STATIC_INPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def _tf_inputs(on_tf: Callable[[Any, bool], None], on_error: Callable, message_info: bool, reliability: str):
    """The ``/tf`` and ``/tf_static`` inputs of ``pose_type: tf`` (tf2_msgs loaded as the TF publisher does)."""
    from .executor import InlineCallbackGroup
    from .qos import pose_qos
    from .tf_publisher import TF_STATIC_TOPIC, tf_message_type

    message_type = tf_message_type()
    if message_type is None:
        raise ConfigurationError("pose_type: tf needs tf2_msgs (scripts/build_tf2_msgs.sh VENV_DIR)")

    def on_dynamic(msg: Any) -> None:
        on_tf(msg, False)

    def on_static(msg: Any) -> None:
        on_tf(msg, True)

    out = []
    for name, topic, requested, make_qos, callback in (
        ("tf", "/tf", reliability, lambda r: pose_qos(r, TF_DEPTH), on_dynamic),
        ("tf_static", TF_STATIC_TOPIC, "reliable", lambda _r: TF_STATIC_INPUT_QOS, on_static),
    ):
        loss = MessageLossCounter()
        put = Input(
            name, message_type, topic, requested, make_qos, guarded_input(callback, loss, on_error, message_info),
            InlineCallbackGroup(), loss, hint=" (tf2_msgs/msg/TFMessage)",
        )  # fmt: skip
        out.append(put)
    return out
