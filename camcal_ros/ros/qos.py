"""QoS profiles of the calibration node, spelled out where they matter.

Latched outputs (``~/camera_info``, ``~/extrinsic``, ``/tf_static``) are
TRANSIENT_LOCAL with depth 1, so a subscriber that starts after the calibration
still receives it, exactly as ``camera_info_manager`` drivers and tf2_ros's
static broadcaster behave.

Sensor inputs (images, poses) take their reliability from their publishers by
default (``auto``), as ``ros2 bag record`` does: RELIABLE when every publisher
offers reliable, BEST_EFFORT otherwise (a best-effort subscription is the only
one that matches a best-effort publisher). Reliable matters for large samples:
over UDP a best-effort 1280x720 image (0.9 MB, ~15 fragments) is lost when any
fragment is, and a burst of them overflows the kernel's default socket buffer,
so about 90 % of a 30 Hz 720p stream never arrives (BENCHMARKS.md, node
section), and small samples sharing the socket (poses) go with them.

History depths are sized so that DDS never is where frames are dropped: the
callbacks only enqueue, and the node's latest-frame queue (``queue_size``)
decides what is dropped, oldest first, and counts it.
"""

from __future__ import annotations

from collections.abc import Iterable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Values of the ``image_reliability`` / ``pose_reliability`` parameters.
RELIABILITY_CHOICES: tuple[str, ...] = ("auto", "best_effort", "reliable")

#: Image history depth (at least ``queue_size``): the image callback only enqueues, so
#: this covers executor stalls (0.3 s at 30 Hz); older frames are dropped by the node's
#: queue, where they are counted, not here.
IMAGE_HISTORY_DEPTH = 10

#: Pose history depth: 2 s of a 250 Hz tracker, so a stall of the pose callback
#: (a first solve, a loaded machine) loses none.
POSE_HISTORY_DEPTH = 500

#: Latched outputs: a late joiner gets the last calibration.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: ``/tf_static`` as tf2_ros's ``StaticBroadcasterQoS``: reliable, transient local, depth 1,
#: which is the latched profile (one name each, so that either can change alone).
STATIC_TF_QOS = LATCHED_QOS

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


def image_qos(reliability: str, depth: int = IMAGE_HISTORY_DEPTH) -> QoSProfile:
    """QoS of the image subscription.

    Parameters
    ----------
    reliability : {"best_effort", "reliable"}
        ``reliable`` never loses a frame on the wire but matches only reliable
        publishers; ``best_effort`` matches every publisher. ``"auto"`` is
        resolved first (:func:`reliability_for_offers`).
    depth : int
        KEEP_LAST history depth, see :data:`IMAGE_HISTORY_DEPTH`.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=_reliability(reliability),
        durability=DurabilityPolicy.VOLATILE,
    )


def pose_qos(reliability: str, depth: int = POSE_HISTORY_DEPTH) -> QoSProfile:
    """QoS of the tracker-pose subscription (deep: poses arrive faster than images)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=_reliability(reliability),
        durability=DurabilityPolicy.VOLATILE,
    )


def reliability_for_offers(offered: Iterable[ReliabilityPolicy]) -> str | None:
    """The reliability ``auto`` subscribes with, given the publishers' offered reliabilities.

    rosbag2's rule: ``"reliable"`` if every publisher offers RELIABLE (no sample
    lost on the wire), ``"best_effort"`` if any offers less (the only request
    that matches it), ``None`` without publishers (nothing to decide yet).
    """
    offered = list(offered)
    if not offered:
        return None
    return "reliable" if all(r == ReliabilityPolicy.RELIABLE for r in offered) else "best_effort"


def _reliability(name: str) -> ReliabilityPolicy:
    try:
        return {"best_effort": ReliabilityPolicy.BEST_EFFORT, "reliable": ReliabilityPolicy.RELIABLE}[name]
    except KeyError:
        hint = " ('auto' is resolved from the publishers first)" if name == "auto" else ""
        raise ValueError(f"unknown QoS reliability {name!r}; use 'best_effort' or 'reliable'{hint}") from None
