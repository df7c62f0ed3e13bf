"""QoS profiles of the calibration node, spelled out where they matter.

Latched outputs (``~/camera_info``, ``~/extrinsic``, ``/tf_static``) are
TRANSIENT_LOCAL with depth 1, so a subscriber that starts after the calibration
still receives it, exactly as ``camera_info_manager`` drivers and tf2_ros's
static broadcaster behave. Sensor inputs are BEST_EFFORT: such a subscription
matches both reliable and best-effort publishers, and a calibration is better
served by the freshest frame than by a queue of late ones.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Latched outputs: a late joiner gets the last calibration.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: ``/tf_static`` as tf2_ros's ``StaticBroadcasterQoS``: reliable, transient local, depth 1.
STATIC_TF_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Periodic, volatile outputs (``~/status``, ``~/coverage``).
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


#: The driver's camera_info, read for status only: best effort and volatile match
#: every publisher (sensor-data, default or latched QoS alike).
CAMERA_INFO_INPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)


def image_qos(reliability: str, depth: int = 5) -> QoSProfile:
    """QoS of the image subscription.

    Parameters
    ----------
    reliability : {"best_effort", "reliable"}
        ``best_effort`` (the default of the node) matches every publisher;
        ``reliable`` matches only reliable publishers but never loses a frame
        on the wire (useful when replaying a recording at full speed).
    depth : int
        History depth; the node keeps only the latest frame anyway.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=_reliability(reliability),
        durability=DurabilityPolicy.VOLATILE,
    )


def pose_qos(reliability: str, depth: int = 100) -> QoSProfile:
    """QoS of the tracker-pose subscription (deep: poses arrive faster than images)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=_reliability(reliability),
        durability=DurabilityPolicy.VOLATILE,
    )


def _reliability(name: str) -> ReliabilityPolicy:
    try:
        return {"best_effort": ReliabilityPolicy.BEST_EFFORT, "reliable": ReliabilityPolicy.RELIABLE}[name]
    except KeyError:
        raise ValueError(f"unknown QoS reliability {name!r}; use 'best_effort' or 'reliable'") from None
