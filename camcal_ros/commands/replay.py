"""``camcal replay BAG.mcap``: publish a recording's topics to ROS 2 with their recorded timing.

What ``ros2 bag play`` does, for the topics and QoS a calibration needs, with
what PyPI's ROS 2 offers (``rosbag2_py`` is not on PyPI): messages are
published as the recorded CDR bytes (``Publisher.publish(bytes)``; nothing is
deserialised), each at ``start + (log_time - first_log_time) / rate`` on the
monotonic clock. Header stamps are left as recorded, so a node sees the
recording's acquisition times; with ``--loop`` they jump back at every restart
(the calibration node treats that as a new pass).

QoS per topic follows the recording's ``offered_qos_profiles`` as rosbag2's
player adapts it (reliable only if every recorded publisher was, transient
local if every one was), except that ``/tf_static`` and
``sensor_msgs/msg/CameraInfo`` are always latched (transient local, depth 1):
a node started after the replay still gets them, and a latched publisher
matches volatile subscribers too.

rclpy is imported only when a replay runs, so the rest of the CLI works without
ROS. :func:`replay_bag` / :class:`BagPlayer` run the same loop in-process on a
caller's node (tests, notebooks).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: History depth of non-latched publishers (rosbag2 records depth 0, "unknown").
#: rosbag2's player uses 10; small messages (poses at hundreds of Hz when replayed
#: fast) get more, because a reliable KEEP_LAST writer overwrites samples not yet
#: acknowledged by a subscriber that falls behind for a moment.
IMAGE_DEPTH = 10
DEFAULT_DEPTH = 100
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
#: Types published latched whatever was recorded.
LATCHED_TYPES = ("sensor_msgs/msg/CameraInfo",)
LATCHED_TOPICS = ("/tf_static",)


@dataclass(frozen=True)
class TopicQos:
    """The QoS a replayed topic is published with (plain values; see :func:`topic_qos`)."""

    reliable: bool
    transient_local: bool
    depth: int


def topic_qos(topic: str, type_name: str, offered_qos_profiles: str) -> TopicQos:
    """QoS to publish ``topic`` with, from its recorded ``offered_qos_profiles``.

    rosbag2's adaptation: reliable only if every recorded publisher offered
    reliable, transient local only if every one did; unreadable or absent
    profiles give reliable, volatile. ``/tf_static`` and CameraInfo are latched
    (transient local, depth 1) regardless.
    """
    from ..bag.writer import parse_offered_qos
    from ..core.errors import InvalidInputError

    try:
        profiles = parse_offered_qos(offered_qos_profiles)
    except InvalidInputError:
        profiles = []
    reliable = all(p.get("reliability") in ("reliable", None) for p in profiles) if profiles else True
    transient = bool(profiles) and all(p.get("durability") == "transient_local" for p in profiles)
    base = IMAGE_DEPTH if type_name in IMAGE_TYPES else DEFAULT_DEPTH
    depth = max([int(p.get("depth") or 0) for p in profiles] + [base])
    if topic in LATCHED_TOPICS or type_name in LATCHED_TYPES:
        return TopicQos(reliable=True, transient_local=True, depth=1)
    if transient:
        return TopicQos(reliable=reliable, transient_local=True, depth=1)
    return TopicQos(reliable=reliable, transient_local=False, depth=depth)


def _rclpy_qos(qos: TopicQos):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=qos.depth,
        reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.transient_local else DurabilityPolicy.VOLATILE,
    )


def message_class(type_name: str):
    """The installed rclpy class of ``pkg/msg/Type``, or None if that package is not installed."""
    from ..bag.schemas import normalize_type_name
    from ..core.errors import ConfigurationError

    try:
        package, _, name = normalize_type_name(type_name).split("/")
    except ConfigurationError:
        return None
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        return None


@dataclass(frozen=True)
class Published:
    """One published message, as :class:`BagPlayer` reports it to ``on_publish``.

    Attributes
    ----------
    topic : str
    log_time_ns : int
        Recorded log time.
    scheduled_s, published_s : float
        When it was due and when it was published (``time.monotonic()``).
    loop : int
        Pass through the recording, from 0.
    """

    topic: str
    log_time_ns: int
    scheduled_s: float
    published_s: float
    loop: int


@dataclass
class ReplayStats:
    """What a replay did.

    Attributes
    ----------
    messages : int
        Messages published.
    per_topic : Counter
    loops : int
        Passes started.
    started_s, finished_s : float
        ``time.monotonic()`` at the first scheduled message and at the end.
    stopped : bool
        Ended by the stop event (Ctrl-C) rather than by the recording's end.
    max_lag_s : float
        Largest delay of a publication behind its schedule.
    damage : RecordingError or None
        If the recording ended early because it is damaged.
    """

    messages: int = 0
    per_topic: Counter = field(default_factory=Counter)
    loops: int = 0
    started_s: float = 0.0
    finished_s: float = 0.0
    stopped: bool = False
    max_lag_s: float = 0.0
    damage: Any = None


class BagPlayer:
    """Publishers for a recording's topics on ``node``, and the timed replay loop.

    Creating the player creates the publishers, so a caller can wait for
    subscribers to match before :meth:`play`.

    Parameters
    ----------
    node : rclpy.node.Node
    path : str or Path
        ``.mcap`` file or rosbag2 folder.
    topics : iterable of str, optional
        Topics to replay (default: every topic whose type is installed).

    Raises
    ------
    FileFormatError
        If ``path`` is not a recording.
    InsufficientDataError
        If a requested topic is not in it, or no topic can be published.
    """

    def __init__(self, node, path, topics: Iterable[str] | None = None) -> None:
        from ..bag.reader import BagReader
        from ..core.errors import InsufficientDataError

        self.node = node
        self.reader = BagReader(path, decoder="raw")
        recorded = self.reader.topics()
        wanted = list(recorded) if topics is None else list(topics)
        missing = [t for t in wanted if t not in recorded]
        if missing:
            raise InsufficientDataError(
                f"{', '.join(missing)} not in {path}; it has {', '.join(sorted(recorded)) or 'no topics'}"
            )
        self.skipped: dict[str, str] = {}
        self.publishers: dict[str, Any] = {}
        self.qos: dict[str, TopicQos] = {}
        for topic in wanted:
            info = recorded[topic]
            cls = message_class(info.type_name)
            if cls is None:
                self.skipped[topic] = f"{info.type_name or 'unknown type'} is not installed"
                continue
            qos = topic_qos(topic, info.type_name, info.offered_qos_profiles)
            self.qos[topic] = qos
            self.publishers[topic] = node.create_publisher(cls, topic, _rclpy_qos(qos))
        if not self.publishers:
            raise InsufficientDataError(
                f"none of the topics of {path} can be published: "
                + "; ".join(f"{t}: {r}" for t, r in self.skipped.items())
            )
        counts = [recorded[t].message_count for t in self.publishers]
        known = [c for c in counts if c is not None]
        self.message_count: int | None = sum(known) if len(known) == len(counts) else None

    def wait_for_subscribers(self, timeout_s: float, stop_event: threading.Event | None = None) -> list[str]:
        """Wait until every topic has a matched subscriber, up to ``timeout_s``; the topics still without one.

        A volatile sample published before a subscriber matched is neither received
        nor counted lost by it: 16 of 131 frames went that way before this wait.
        """
        stop = stop_event if stop_event is not None else threading.Event()
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            waiting = [t for t, pub in self.publishers.items() if pub.get_subscription_count() == 0]
            if not waiting or time.monotonic() >= deadline or stop.wait(0.05):
                return waiting

    def play(
        self,
        rate: float = 1.0,
        loop: bool = False,
        stop_event: threading.Event | None = None,
        on_publish: Callable[[Published], None] | None = None,
    ) -> ReplayStats:
        """Publish every message at its recorded time, scaled by ``1 / rate``.

        Parameters
        ----------
        rate : float
            Playback speed (2.0: twice as fast); must be positive.
        loop : bool
            Start over at the end, until ``stop_event`` is set.
        stop_event : threading.Event, optional
            Set it (from a signal handler or another thread) to stop promptly;
            waits between messages are on this event, never busy.
        on_publish : callable, optional
            Called with a :class:`Published` after each message.

        Returns
        -------
        ReplayStats
        """
        from ..core.errors import InvalidInputError

        if not (rate > 0 and rate < float("inf")):
            raise InvalidInputError(f"rate must be a positive finite number, got {rate}")
        stop = stop_event if stop_event is not None else threading.Event()
        stats = ReplayStats()
        topics = list(self.publishers)
        loop_start_s = time.monotonic()
        stats.started_s = loop_start_s
        while not stop.is_set():
            first_ns: int | None = None
            last_ns: int | None = None
            count = 0
            damage: list[Any] = []
            for recorded in self.reader.messages(topics, on_damage=damage.append):
                if first_ns is None:
                    first_ns = recorded.log_time_ns
                # max(): a message logged earlier than the first (rare, rosbag2 receive times) goes at once
                scheduled = loop_start_s + max(0, recorded.log_time_ns - first_ns) * 1e-9 / rate
                delay = scheduled - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
                if stop.is_set():
                    break
                self.publishers[recorded.topic].publish(recorded.message)
                published = time.monotonic()
                stats.messages += 1
                stats.per_topic[recorded.topic] += 1
                stats.max_lag_s = max(stats.max_lag_s, published - scheduled)
                count += 1
                last_ns = recorded.log_time_ns
                if on_publish is not None:
                    on_publish(Published(recorded.topic, recorded.log_time_ns, scheduled, published, stats.loops))
            stats.loops += 1
            if damage:
                stats.damage = damage[0]
            if stop.is_set():
                stats.stopped = True
                break
            if not loop or count == 0 or first_ns is None or last_ns is None:
                break
            # Next pass after one mean message interval, as if the recording went on.
            span_s = (last_ns - first_ns) * 1e-9 / rate
            gap_s = span_s / max(count - 1, 1)
            loop_start_s = max(time.monotonic(), loop_start_s + span_s + gap_s)
        stats.finished_s = time.monotonic()
        return stats

    def close(self) -> None:
        """Destroy the publishers (latched messages are no longer offered)."""
        for publisher in self.publishers.values():
            self.node.destroy_publisher(publisher)
        self.publishers.clear()


def replay_bag(
    node,
    path,
    rate: float = 1.0,
    stop_event: threading.Event | None = None,
    topics: Iterable[str] | None = None,
    loop: bool = False,
    on_publish: Callable[[Published], None] | None = None,
) -> ReplayStats:
    """Replay ``path`` on ``node`` (see :class:`BagPlayer`); the publishers are destroyed at the end."""
    player = BagPlayer(node, path, topics)
    try:
        return player.play(rate=rate, loop=loop, stop_event=stop_event, on_publish=on_publish)
    finally:
        player.close()


# ----------------------------------------------------------------------------- command


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "replay",
        help="publish a recording to ROS 2 with its original timing",
        description=(
            "Publish the recorded messages of BAG (an .mcap file or rosbag2 folder) with their recorded timing "
            "scaled by --rate, as pre-serialised bytes, with the recorded QoS (/tf_static and CameraInfo "
            "latched). Ctrl-C stops it."
        ),
    )
    p.add_argument("bag", type=Path, metavar="BAG", help=".mcap file or rosbag2 folder")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (2: twice as fast)")
    p.add_argument("--loop", action="store_true", help="start over at the end until interrupted")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="topics to replay (default: all)")
    p.add_argument(
        "--delay",
        type=float,
        default=1.0,
        help="seconds to wait after every topic has a subscriber, for the rest of them to match",
    )
    p.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=10.0,
        metavar="S",
        help="wait up to S seconds for a subscriber on every topic before playing (0: do not wait)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import signal

    from ..core.errors import InvalidInputError
    from ._console import Progress, format_table

    if not (args.rate > 0 and args.rate < float("inf")):
        raise InvalidInputError(f"--rate must be a positive number, got {args.rate}")
    if args.delay < 0:
        raise InvalidInputError(f"--delay must be >= 0 s, got {args.delay}")
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    stop = threading.Event()
    interrupted = []

    def on_signal(signum, _frame) -> None:
        interrupted.append(signum)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    # Our handler, not rclpy's: rclpy's would shut the context down under a publish in flight.
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    player = None
    try:
        node = rclpy.create_node("camcal_replay", context=context)
        player = BagPlayer(node, args.bag, args.topics)
        rows = [
            [
                t,
                player.reader.topics()[t].type_name,
                ("latched" if q.transient_local else "volatile") + (", reliable" if q.reliable else ", best effort"),
            ]
            for t, q in player.qos.items()
        ]
        print(format_table(rows, ["topic", "type", "QoS"]), file=sys.stderr)
        for topic, reason in player.skipped.items():
            print(f"camcal replay: skipping {topic}: {reason}", file=sys.stderr)
        waiting = player.wait_for_subscribers(args.wait_for_subscribers, stop)
        if stop.is_set():
            return 0
        for topic in waiting:
            print(f"camcal replay: no subscriber on {topic} after {args.wait_for_subscribers:g} s", file=sys.stderr)
        if args.delay and stop.wait(args.delay):
            return 0
        total = None if args.loop else player.message_count
        with Progress(total, f"camcal replay x{args.rate:g}") as bar:
            stats = player.play(
                args.rate, args.loop, stop, on_publish=lambda p: bar.update(status=f"pass {p.loop + 1}")
            )
        if stats.damage is not None:
            print(f"warning: {stats.damage}", file=sys.stderr)
        how = "stopped" if stats.stopped else "finished"
        print(
            f"camcal replay: {how} after {stats.messages} messages in {stats.loops} pass"
            f"{'es' if stats.loops != 1 else ''} ({stats.finished_s - stats.started_s:.1f} s, "
            f"largest lag behind schedule {1e3 * stats.max_lag_s:.0f} ms)",
            file=sys.stderr,
        )
        return 0
    finally:
        if player is not None:
            player.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
