"""The on-robot calibration node: ``camcal`` (console script ``camcal_node``).

A thin adapter over :class:`camcal_ros.core.session.CalibrationSession`: it
declares parameters, converts messages, hands frames to a worker thread, and
publishes what the session computes. No calibration math lives here.

Interface
---------
Subscribes
    ``image_topic`` (sensor_msgs/Image; ``image_transport: compressed`` takes
    sensor_msgs/CompressedImage on ``<image_topic>/compressed``),
    ``pose_topic`` (geometry_msgs/PoseStamped, or TransformStamped with
    ``pose_type``) in ``known_pose`` mode, ``camera_info_topic`` if set.
Publishes
    ``~/camera_info`` (sensor_msgs/CameraInfo, latched), ``~/extrinsic``
    (geometry_msgs/TransformStamped world -> optical frame, latched),
    ``/tf_static`` (when tf2_msgs is installed), ``~/status`` (std_msgs/String,
    JSON, about 1 Hz and on change), ``~/coverage`` (sensor_msgs/Image rgb8,
    latched).
Services (std_srvs/Trigger)
    ``/camcal/calibrate``, ``/camcal/reset``, ``/camcal/save``, ``/camcal/commit``.
Calls
    ``set_camera_info_service`` (sensor_msgs/SetCameraInfo) on commit.

``~/status`` JSON keys: ``session`` (the session's own status: views, coverage,
advice, warnings, its rejection reasons), ``rejected`` (``"image.<reason>"`` /
``"pose.<reason>"`` -> count of messages this node refused: ``encoding``,
``size``, ``data``, ``decode``, ``non_finite``, ``quaternion``,
``time_backwards``, ...; ``internal.<callback>`` for a bug met by one message),
``rejected_total``, ``dropped_frames`` (latest-frame queue overflow),
``queued_frames``, ``received`` and ``lost`` (per input, ``image`` / ``pose``:
messages the subscription received, and messages its publishers sent that it
never received, from gaps in their sequence numbers, see
:mod:`camcal_ros.ros.message_loss`; ``lost`` is null where the RMW or rclpy
gives no sequence numbers, e.g. Humble; every image published is thus accounted for as
``lost``, ``rejected`` ``image.*``, ``dropped_frames``, or seen by the session),
``qos`` (per input: topic, requested and chosen
reliability, why), ``time_jumps`` (image time jumped back: bag loop, simulator
reset), ``calibrating``, ``calibration`` (what is published: source,
intrinsics, RMS, standard deviations, transforms), ``last_calibration`` (the
last ``/camcal/calibrate`` outcome, with the views the solver left out),
``resumed`` (with ``resume: true``: how many views, from which files),
``journal`` (file, views written, error), ``warnings`` (stored calibration,
journal and resume problems) and ``driver_camera_info`` when
``camera_info_topic`` is set.

Files
-----
Everything is written inside ``output_dir``: ``journal_NNNN.mcap`` (every
accepted view as it is accepted; parameter ``journal``), and on
``/camcal/save`` ``observations.npz``, ``camera.yaml`` and ``report.json``,
each atomically (a failure mid-save leaves the previous file whole). With
``resume: true`` the node starts from the journals (else from
``observations.npz``), after the last ``/camcal/reset``.

Faults
------
A bad message is counted and dropped; an exception in a callback is logged and
counted, never ends the node; a calibration that fails or fails a gate
replaces nothing that is published or saved; an unreadable ``calibration_url``
is reported and skipped. See RELIABILITY.md.

QoS
---
``image_reliability`` / ``pose_reliability`` ``auto`` (the default) subscribe
as ``ros2 bag record`` does: once a publisher is seen, RELIABLE if every
publisher offers reliable, else BEST_EFFORT; re-checked every
:data:`QOS_CHECK_PERIOD_S` so that publishers appearing, leaving or changing
later are followed (each choice is logged and shown in ``~/status``, key
``qos``). ``best_effort`` / ``reliable`` subscribe at once with that policy.

Threads: subscription callbacks only validate and enqueue (images: the
stamp check and a :class:`~camcal_ros.ros.frame_queue.LatestFrameQueue`; poses:
the pose buffer); images and poses have callback groups of their own, so
neither waits for the other. Detection runs in one worker thread; what a
decision changes (journal, ``~/coverage``, ``~/status``) is published by an
output thread, so neither the worker nor a pose callback waits for it.
``/camcal/calibrate`` runs in its own callback group, so with a multi-threaded
executor images and poses keep flowing while it solves. ``camcal_node`` spins
a :class:`~camcal_ros.ros.executor.NodeExecutor`, which runs the input
callbacks in its own thread (no hand-off to a pool thread per message) and the
services and the status timer in a pool; the node works the same under rclpy's
MultiThreadedExecutor.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from geometry_msgs.msg import PoseStamped, TransformStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from sensor_msgs.srv import SetCameraInfo
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..core.camera_yaml import CameraCalibration, read_camera_yaml, sanitize_camera_name, write_camera_yaml
from ..core.config import NODE_PARAMETERS, SessionConfig
from ..core.errors import CalibrationError, ConfigurationError
from ..core.fileio import atomic_write, resolve_inside
from ..core.session import FrameDecision
from ..core.transforms import invert_transform
from . import conversions as conv
from .calibration_url import resolve_calibration_url

# NodeExecutor, InlineCallbackGroup, MessageLossCounter, MESSAGE_INFO_SUPPORTED and
# MAX_TRACKED_PUBLISHERS lived here first and are still importable from this module.
from .executor import InlineCallbackGroup, NodeExecutor
from .frame_queue import LatestFrameQueue
from .message_loss import MAX_TRACKED_PUBLISHERS, MESSAGE_INFO_SUPPORTED, MessageLossCounter  # noqa: F401
from .parameter_descriptors import (
    SESSION_DESCRIPTIONS,
    SESSION_RANGES,
    TYPE_NAMES,
    coerce_override,
    parameter_descriptor,
)
from .qos import (
    CAMERA_INFO_INPUT_QOS,
    IMAGE_HISTORY_DEPTH,
    LATCHED_QOS,
    STATUS_QOS,
    image_qos,
    pose_qos,
    reliability_for_offers,
)
from .tf_publisher import StaticTransformPublisher, tf_message_type

NODE_NAME = "camcal"

# Private names: with the default node name they are /camcal/calibrate etc., and two
# cameras calibrated at once (nodes camcal_left, camcal_right) do not collide.
SERVICE_CALIBRATE = "~/calibrate"
SERVICE_RESET = "~/reset"
SERVICE_SAVE = "~/save"
SERVICE_COMMIT = "~/commit"

#: File names written by ``/camcal/save`` inside ``output_dir``.
CAMERA_YAML = "camera.yaml"
REPORT_JSON = "report.json"
OBSERVATIONS_NPZ = "observations.npz"

DEFAULT_OPTICAL_FRAME = "camera_optical_frame"
DEFAULT_WORLD_FRAME = "world"
DEFAULT_TRACKED_FRAME = "tracked"

#: A rejected-message warning of one reason is logged at most this often.
WARNING_THROTTLE_S = 5.0
#: ``~/status`` is published on change at most this often (and periodically anyway).
STATUS_MIN_INTERVAL_S = 0.1
#: Most node-level warnings (stored calibration, journal, resume) kept for ``~/status``.
MAX_NODE_WARNINGS = 20
#: Views named in a calibrate response when the solver left some out.
MAX_NAMED_VIEWS = 3
#: ``auto`` QoS: how often the publishers of an input are looked at (rosbag2 polls
#: topics every 0.1 s too); a graph query, microseconds.
QOS_CHECK_PERIOD_S = 0.1


# ----------------------------------------------------------------------------- parameters

# The node's own parameters (not the calibration session's) are defined once, in
# camcal_ros.core.config.NODE_PARAMETERS, so that config/camcal.yaml and the
# offline CLI know them too; camcal_ros.ros.parameter_descriptors makes their
# ROS parameter descriptors.


@dataclass(frozen=True)
class NodeOptions:
    """The node's own parameters (see :data:`camcal_ros.core.config.NODE_PARAMETERS`), validated."""

    image_transport: str
    image_reliability: str
    pose_type: str
    pose_reliability: str
    camera_info_topic: str
    calibration_url: str
    set_camera_info_service: str
    commit_timeout_s: float
    status_period_s: float
    rectify_alpha: float
    tracked_frame: str
    target_frame: str
    journal: bool = True


@dataclass(frozen=True)
class PublishedCalibration:
    """What the node currently publishes (and saves, and commits)."""

    calibration: CameraCalibration
    camera_info: CameraInfo
    result: Any = None  # CalibrationResult; None for a calibration loaded from calibration_url
    source: str = ""
    transforms: tuple = ()  # TransformStamped published on ~/extrinsic and /tf_static


@dataclass
class _Input:
    """One input subscription; with ``requested == "auto"`` its reliability follows the publishers."""

    name: str  # "image" or "pose": the key in ~/status "qos"
    msg_type: type
    topic: str  # as configured (create_subscription and the graph queries resolve it alike)
    requested: str  # auto | best_effort | reliable
    make_qos: Callable[[str], Any]  # reliability -> QoSProfile
    callback: Callable[[Any], None]
    callback_group: Any
    subscription: Any = None
    reliability: str = ""  # in force; "" while auto waits for a first publisher
    reason: str = ""
    resolved_topic: str = ""  # fully qualified, for logs and ~/status
    unmatched: set = dataclasses.field(default_factory=set)  # best-effort publishers a reliable one misses
    loss: MessageLossCounter = dataclasses.field(default_factory=MessageLossCounter)  # across re-subscriptions

    def summary(self) -> dict:
        return {
            "topic": self.resolved_topic,
            "requested": self.requested,
            "reliability": self.reliability or "waiting for a publisher",
            "reason": self.reason,
        }


# ----------------------------------------------------------------------------- node


class CalibrationNode(Node):
    """Collects views from live topics and calibrates on request.

    Parameters
    ----------
    node_name : str
        Default ``camcal``.
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
        ``namespace``, ...).

    Raises
    ------
    ConfigurationError
        At construction, listing every invalid parameter (nothing is subscribed then).
    """

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            self._teardown()
            super().destroy_node()
            raise

    def create_publisher(self, *args: Any, **kwargs: Any):
        """As :meth:`rclpy.node.Node.create_publisher`, without default QoS-event handlers.

        rclpy gives every publisher two (incompatible QoS, incompatible type) that
        only log; each is a waitable the executor re-adds in Python on every wake-up,
        and with the node's six publishers (``/parameter_events`` included, which
        ``Node.__init__`` creates through this method) they were a quarter of the
        executor's cost per message. A subscriber meeting an incompatible offer is
        told so by its own RMW (and rclpy/rclcpp log it there).
        """
        kwargs.setdefault("event_callbacks", PublisherEventCallbacks(use_default_callbacks=False))
        return super().create_publisher(*args, **kwargs)

    # -- construction ---------------------------------------------------------

    def _setup(self) -> None:
        from ..core.session import IMAGE_REORDER_TOLERANCE_S, CalibrationSession  # the node's one heavy dependency

        self._worker: threading.Thread | None = None
        self._frames: LatestFrameQueue | None = None
        self._output: threading.Thread | None = None
        # Frame decisions waiting for the output thread (journal, ~/coverage, ~/status).
        self._decisions: deque = deque()
        self._decisions_ready = threading.Condition()
        self._decisions_closed = False
        self._inputs: list[_Input] = []
        self._journal = None  # camcal_ros.bag.journal.JournalWriter while journaling
        self.config, self.options = self._declare_parameters()
        self._reorder_tolerance_ns = int(IMAGE_REORDER_TOLERANCE_S * 1e9)

        self._lock = threading.Lock()  # guards the fields below
        self._node_warnings: deque[str] = deque(maxlen=MAX_NODE_WARNINGS)
        self._resumed: dict | None = None
        self._journal_info: dict[str, Any] = {
            "enabled": self.options.journal,
            "path": "",
            "error": "",
            "last_stamp_ns": None,
        }
        self._last_calibration: dict | None = None
        self._time_jumps = 0
        # Held while a view is journaled and while the session and journal are reset,
        # so a view accepted just before a reset never reaches the journal after it.
        self._journal_lock = threading.Lock()
        # Held from the moment the session may accept a view until that view is journaled,
        # and by status() while it reads the session: ~/status never counts a view the
        # journal does not hold yet (a view a user saw counted survives a crash).
        # Order: this lock, then _journal_lock, then the session's; never the reverse.
        self._accept_lock = threading.RLock()

        observations, resumed_from = self._resume_observations()
        self._session = CalibrationSession(self.config, observations=observations)
        self._report_resume(resumed_from)
        if self.options.journal:
            self._open_journal(resumed=resumed_from is not None and resumed_from["source"] == "journal")
        self._published: PublishedCalibration | None = None
        self._rejected: Counter = Counter()
        self._dropped = 0
        self._last_image_stamp_ns: int | None = None
        self._image_frame = ""
        self._pose_frame = ""
        self._tracked_child_frame = ""
        self._driver_camera_info: CameraInfo | None = None
        self._last_warning: dict[str, float] = {}
        self._suppressed: Counter = Counter()
        self._calibrating = False
        self._last_status_publish = 0.0
        self._publish_lock = threading.Lock()
        self._calibrate_lock = threading.Lock()  # held while a calibration runs: "busy"

        # Images and poses in groups of their own: a pose never waits for an image
        # callback, nor an image for a pose (each group runs one callback at a time).
        # Their callbacks only enqueue: NodeExecutor runs them without a thread hand-off.
        self._image_group = InlineCallbackGroup()
        self._pose_group = InlineCallbackGroup()
        self._aux_group = InlineCallbackGroup()  # camera_info, QoS checks
        self._calibrate_group = ReentrantCallbackGroup()
        self._service_group = MutuallyExclusiveCallbackGroup()
        self._client_group = ReentrantCallbackGroup()

        self._camera_info_pub = self.create_publisher(CameraInfo, "~/camera_info", LATCHED_QOS)
        self._extrinsic_pub = self.create_publisher(TransformStamped, "~/extrinsic", LATCHED_QOS)
        self._status_pub = self.create_publisher(String, "~/status", STATUS_QOS)
        self._coverage_pub = self.create_publisher(Image, "~/coverage", LATCHED_QOS)
        self._tf: StaticTransformPublisher | None = None
        if tf_message_type() is not None:
            self._tf = StaticTransformPublisher(self)
        else:
            self.get_logger().warning(
                "tf2_msgs is not installed: the extrinsic is published on ~/extrinsic only, not /tf_static"
            )

        self._set_camera_info = self.create_client(
            SetCameraInfo, self.options.set_camera_info_service, callback_group=self._client_group
        )

        self._frames = LatestFrameQueue(self.config.queue_size)
        self._worker = threading.Thread(target=self._work, name="camcal-detection", daemon=True)
        self._worker.start()
        self._output = threading.Thread(target=self._publish_decisions, name="camcal-output", daemon=True)
        self._output.start()

        self._load_stored_calibration()
        self._create_subscriptions()
        self.create_service(
            Trigger, SERVICE_CALIBRATE, self._guarded_service(self._on_calibrate), callback_group=self._calibrate_group
        )
        self.create_service(
            Trigger, SERVICE_RESET, self._guarded_service(self._on_reset), callback_group=self._service_group
        )
        self.create_service(
            Trigger, SERVICE_SAVE, self._guarded_service(self._on_save), callback_group=self._service_group
        )
        self.create_service(
            Trigger, SERVICE_COMMIT, self._guarded_service(self._on_commit), callback_group=self._service_group
        )
        # Steady clock: ~/status keeps its period when sim time (/clock) jumps back or stops.
        self._status_timer = self.create_timer(
            self.options.status_period_s,
            self._guarded(self._on_status_timer),
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        self._publish_coverage()
        self._publish_status(force=True)
        self.get_logger().info(
            f"calibrating in {self.config.mode} mode from {self._image_topic}"
            + (f" and {self.config.pose_topic}" if self.config.mode == "known_pose" else "")
            + f"; call {self.resolve_service_name(SERVICE_CALIBRATE)} when ~/status shows enough views"
        )

    # An exception escaping a callback ends rclpy's spin, i.e. the node: a bug met
    # by one message or request must cost that message or request, not the session.

    def _internal_error(self, where: str, exc: BaseException) -> str:
        import traceback

        with self._lock:
            self._rejected[f"internal.{where}"] += 1
        text = f"internal error in {where}: {type(exc).__name__}: {exc}"
        self.get_logger().error(
            f"{text}\n{''.join(traceback.format_exception(exc))}", throttle_duration_sec=WARNING_THROTTLE_S
        )
        return text

    def _guarded(self, callback):
        """``callback`` for a subscription or timer, with any exception logged and counted."""

        def guarded(*args):
            try:
                callback(*args)
            except Exception as exc:
                self._internal_error(callback.__name__.lstrip("_"), exc)

        return guarded

    def _guarded_input(self, callback, loss: MessageLossCounter):
        """``callback(msg)`` for an input subscription: guarded, and counting in ``loss``.

        With a MessageInfo (rclpy Iron and later) it counts the messages its
        publishers' sequence numbers show were never received; rclpy decides from
        the signature whether to pass one, so the wrapper has exactly two
        parameters then, one otherwise.
        """
        where = callback.__name__.lstrip("_")
        if MESSAGE_INFO_SUPPORTED:

            def guarded(msg, info):
                try:
                    loss.count(info)
                    callback(msg)
                except Exception as exc:
                    self._internal_error(where, exc)
        else:

            def guarded(msg):
                try:
                    loss.count(None)
                    callback(msg)
                except Exception as exc:
                    self._internal_error(where, exc)

        return guarded

    def _guarded_service(self, handler):
        """A Trigger service handler that answers ``success=False`` on an unexpected exception."""

        def guarded(request, response):
            try:
                return handler(request, response)
            except Exception as exc:
                response.success = False
                response.message = (
                    f"{self._internal_error(handler.__name__.lstrip('_'), exc)} "
                    "(please report it; the node goes on with its views)"
                )
                return response

        return guarded

    def _warn_node(self, text: str) -> None:
        """Log a warning and keep it for ``~/status`` (``warnings``)."""
        with self._lock:
            self._node_warnings.append(text)
        self.get_logger().warning(text)

    def _resume_observations(self) -> tuple[Any, dict | None]:
        """With ``resume``: the journaled views of ``output_dir`` (None: let the session read
        ``observations.npz``), and where they came from.

        The journals win over ``observations.npz`` unless that file is newer than
        all of them: they hold every view accepted up to a crash, and a
        ``/camcal/reset`` after the last save, whereas a newer ``.npz`` was put
        there after the journaling session (by hand, or by a run with
        ``journal: false``).
        """
        if not self.config.resume:
            return None, None
        from ..bag.journal import journal_paths, load_journals
        from ..core.observations import ObservationSet
        from ..core.session import OBSERVATIONS_FILE

        output_dir = self.config.output_path
        journals_found = journal_paths(output_dir)
        npz = output_dir / OBSERVATIONS_FILE
        npz_is_newer = npz.is_file() and all(npz.stat().st_mtime_ns > j.stat().st_mtime_ns for j in journals_found)
        if journals_found and not npz_is_newer:
            journals = load_journals(output_dir)  # FileFormatError: mixed targets, not a journal
            for damaged in journals.damaged:
                # the expected end of a killed session: a record cut short
                self._warn_node(f"resume: {damaged.summary}")
            observations = ObservationSet(journals.views, metadata=journals.metadata)
            return observations, {
                "source": "journal",
                "files": [Path(f).name for f in journals.used],
                "views_in_files": len(journals.views),
                "damaged": [d.summary for d in journals.damaged],
            }
        if npz.is_file():
            return None, {"source": OBSERVATIONS_FILE, "files": [OBSERVATIONS_FILE], "damaged": []}
        return None, {"source": "", "files": [], "damaged": []}

    def _report_resume(self, resumed_from: dict | None) -> None:
        if resumed_from is None:
            return
        n_views = len(self._session.observations())
        with self._lock:
            self._resumed = dict(resumed_from, views=n_views)
        if not resumed_from["files"]:
            self.get_logger().info(f"resume: nothing to resume in {self.config.output_path}; starting empty")
            return
        sizes = ", ".join(f"{n} at {w}x{h}" for (w, h), n in self._session.observations().image_sizes().items())
        self.get_logger().info(
            f"resumed {n_views} views ({sizes or 'none'}) from {', '.join(resumed_from['files'])} "
            f"in {self.config.output_path}"
        )

    def _open_journal(self, resumed: bool) -> None:
        """Start ``output_dir/journal_NNNN.mcap``; without it the node still collects (and says so)."""
        from ..bag.journal import open_journal

        restored = self._session.observations()
        try:
            journal = open_journal(self.config.output_path, restored.metadata, resumed=resumed)
            if not resumed:
                # a fresh chain (or one seeded from observations.npz): the file holds every view
                for view in restored:
                    journal.append(view)
        except (OSError, CalibrationError) as exc:
            with self._lock:
                self._journal_info["error"] = str(exc)
            self._warn_node(
                f"journal disabled: {exc}; views are collected, but a crash loses them "
                f"(call {self.resolve_service_name(SERVICE_SAVE)} to keep them)"
            )
            return
        self._journal = journal
        with self._lock:
            self._journal_info["path"] = str(journal.path)

    def _journal_view(self, view: Any) -> None:
        """Append a newly accepted view to the journal (before ``~/status`` reports it)."""
        with self._journal_lock:
            journal = self._journal
            if journal is None or not self._session.contains(view):  # reset meanwhile
                return
            try:
                journal.append(view)
                with self._lock:
                    self._journal_info["last_stamp_ns"] = view.stamp_ns
                return
            except (OSError, CalibrationError) as exc:
                self._journal = None
                error = exc
            try:
                journal.close()
            except OSError:
                pass
        with self._lock:
            self._journal_info["error"] = str(error)
        self._warn_node(
            f"journal stopped: {error}; views are still collected, but a crash now loses "
            f"them (call {self.resolve_service_name(SERVICE_SAVE)} to keep them)"
        )

    def _declare_parameters(self) -> tuple[SessionConfig, NodeOptions]:
        """Declare every parameter with a descriptor; validate all of them at once."""
        problems: list[str] = []
        # rclpy keeps the --ros-args/params-file values here (no public accessor);
        # they are needed to name a wrongly typed value and to catch typos.
        overrides = dict(getattr(self, "_parameter_overrides", {}))
        session_defaults = SessionConfig().to_flat_params()
        values: dict[str, Any] = {}

        def declare(name: str, default: Any, descriptor: ParameterDescriptor) -> None:
            try:
                values[name] = self.declare_parameter(name, default, descriptor).value
                return
            except InvalidParameterTypeException:
                given = overrides[name].value if name in overrides else None
                coerced = coerce_override(descriptor.type, given)
                if coerced is None:
                    problems.append(f"{name}: must be {TYPE_NAMES[descriptor.type]}, got {given!r}")
                    coerced = default
            except InvalidParameterValueException:
                given = overrides[name].value if name in overrides else None
                low_high = descriptor.integer_range or descriptor.floating_point_range
                bounds = f" [{low_high[0].from_value}, {low_high[0].to_value}]" if low_high else ""
                problems.append(f"{name}: {given!r} is out of range{bounds}")
                coerced = default
            try:
                values[name] = self.declare_parameter(name, coerced, descriptor, ignore_override=True).value
            except (InvalidParameterTypeException, InvalidParameterValueException):
                values[name] = default  # the override was reported; keep the default to go on checking

        # The session is built once from these: all read-only.
        for name, default in session_defaults.items():
            declare(
                name,
                default,
                parameter_descriptor(
                    name,
                    default,
                    SESSION_DESCRIPTIONS.get(name, "see config/camcal.yaml"),
                    True,
                    SESSION_RANGES.get(name),
                ),
            )
        for name, spec in NODE_PARAMETERS.items():
            declare(
                name,
                spec.default,
                parameter_descriptor(name, spec.default, spec.description, spec.read_only, spec.value_range),
            )
            if spec.choices and values[name] not in spec.choices:
                problems.append(f"{name}: {values[name]!r} is not one of {', '.join(spec.choices)}")

        # Undeclared overrides are typos rclpy would ignore silently: hand them to
        # the core's check, which names them and suggests the closest parameter.
        session_params = {k: v for k, v in values.items() if k in session_defaults}
        for name, parameter in overrides.items():
            if name not in values:
                session_params[name] = parameter.value
        try:
            config = SessionConfig.from_params(session_params)
        except ConfigurationError as exc:
            problems.extend(_problem_lines(str(exc)))
            config = None
        if problems:
            raise ConfigurationError(
                f"node '{self.get_name()}': {len(problems)} configuration problem"
                f"{'s' if len(problems) > 1 else ''}:\n  - " + "\n  - ".join(problems)
            )
        options = NodeOptions(**{name: values[name] for name in NODE_PARAMETERS})
        return config, options

    def _create_subscriptions(self) -> None:
        # Images: at least queue_size deep, so the node's queue drops (and counts), not DDS.
        image_depth = max(IMAGE_HISTORY_DEPTH, self.config.queue_size)
        if self.options.image_transport == "compressed":
            self._image_topic = self.config.image_topic.rstrip("/") + "/compressed"
            image_type = CompressedImage
        else:
            self._image_topic = self.config.image_topic
            image_type = Image
        image_loss = MessageLossCounter()
        self._inputs.append(
            _Input(
                "image",
                image_type,
                self._image_topic,
                self.options.image_reliability,
                lambda reliability: image_qos(reliability, image_depth),
                self._guarded_input(self._on_image, image_loss),
                self._image_group,
                loss=image_loss,
            )
        )
        if self.config.mode == "known_pose":
            pose_type = TransformStamped if self.options.pose_type == "TransformStamped" else PoseStamped
            pose_loss = MessageLossCounter()
            self._inputs.append(
                _Input(
                    "pose",
                    pose_type,
                    self.config.pose_topic,
                    self.options.pose_reliability,
                    pose_qos,
                    self._guarded_input(self._on_pose, pose_loss),
                    self._pose_group,
                    loss=pose_loss,
                )
            )
        for put in self._inputs:
            put.resolved_topic = self.resolve_topic_name(put.topic)
            if put.requested != "auto":
                self._subscribe(put, put.requested, "as set")
            self._follow_publishers(put)
            if put.subscription is None:
                self.get_logger().info(
                    f"{put.name} QoS on {put.resolved_topic}: auto, subscribing once a "
                    "publisher is seen (reliable if every publisher is, else best effort)"
                )
        # publishers that appear, leave or change later: auto follows them, reliable reports misfits
        self._qos_timer = self.create_timer(
            QOS_CHECK_PERIOD_S,
            self._guarded(self._check_publishers),
            callback_group=self._aux_group,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        if self.options.camera_info_topic:
            self.create_subscription(
                CameraInfo,
                self.options.camera_info_topic,
                self._guarded(self._on_camera_info),
                CAMERA_INFO_INPUT_QOS,
                callback_group=self._aux_group,
            )

    def _subscribe(self, put: _Input, reliability: str, reason: str) -> None:
        """(Re)create ``put``'s subscription with ``reliability`` and say so."""
        previous = put.subscription
        # No QoS-event handlers: each is a waitable that rclpy's executor adds to, and
        # checks in, every wait, in Python; at these message rates that overhead tipped
        # the node into saturation (bench/node_throughput.py). Incompatible publishers
        # are found by the publisher check instead (_check_publishers).
        subscription = self.create_subscription(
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
            self.destroy_subscription(previous)
        self.get_logger().info(f"{put.name} QoS on {put.resolved_topic}: {reliability} ({reason})")

    def _follow_publishers(self, put: _Input) -> None:
        """``auto``: subscribe, or re-subscribe, with what every publisher of the topic offers.

        An explicit ``reliable`` is kept; a best-effort publisher it cannot match is reported.
        """
        offers = self.get_publishers_info_by_topic(put.topic)
        if put.requested != "auto":
            self._report_unmatched(put, offers)
            return
        reliability = reliability_for_offers(info.qos_profile.reliability for info in offers)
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
            names = ", ".join(sorted({f"{info.node_namespace.rstrip('/')}/{info.node_name}" for info in weaker}))
            reason = (
                f"auto: {len(weaker)} of {len(offers)} publishers offer best effort ({names}); "
                "a reliable subscription would not match them"
            )
        self._subscribe(put, reliability, reason)

    def _report_unmatched(self, put: _Input, offers: list) -> None:
        """Warn (once per set of such publishers) about publishers a reliable subscription cannot match."""
        unmatched = set()
        if put.reliability == "reliable":
            unmatched = {
                f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                for info in offers
                if info.qos_profile.reliability != ReliabilityPolicy.RELIABLE
            }
        if unmatched == put.unmatched:
            return
        put.unmatched = unmatched
        if unmatched:
            self._warn_node(
                f"{', '.join(sorted(unmatched))} publish{'es' if len(unmatched) == 1 else ''} {put.resolved_topic} "
                f"best effort, which the reliable {put.name} subscription cannot match: nothing from "
                f"{'it' if len(unmatched) == 1 else 'them'} reaches the node; set {put.name}_reliability: auto "
                "(or best_effort)"
            )

    def _check_publishers(self) -> None:
        for put in self._inputs:
            self._follow_publishers(put)

    def input_qos(self) -> dict:
        """``{"image": {...}, "pose": {...}}``: topic, requested and chosen reliability, why."""
        with self._lock:
            return {put.name: put.summary() for put in self._inputs}

    def _load_stored_calibration(self) -> None:
        url = self.options.calibration_url
        try:
            # sanitised as camera_info_manager does: ${NAME} must not walk out of a directory
            path = resolve_calibration_url(url, sanitize_camera_name(self.config.camera_name))
        except ConfigurationError as exc:
            self._warn_node(f"ignoring calibration_url: {exc}")
            return
        if path is None:
            return
        if not path.is_file():
            self.get_logger().info(f"no stored calibration at {path} yet ({url})")
            return
        try:
            calibration = read_camera_yaml(path)
        except Exception as exc:
            self._warn_node(
                f"ignoring the stored calibration {path} (calibration_url): {exc}; starting without a calibration"
            )
            return
        self._publish_calibration(calibration, result=None, source=str(path))
        self.get_logger().info(f"published the stored calibration {path}")

    # -- frames ---------------------------------------------------------------

    @property
    def optical_frame(self) -> str:
        """``CameraInfo.header.frame_id``: the parameter, else the images' frame, else a default."""
        with self._lock:
            return self.config.optical_frame or self._image_frame or DEFAULT_OPTICAL_FRAME

    @property
    def world_frame(self) -> str:
        with self._lock:
            return self.config.world_frame or self._pose_frame or DEFAULT_WORLD_FRAME

    @property
    def tracked_frame(self) -> str:
        with self._lock:
            return self.options.tracked_frame or self._tracked_child_frame or DEFAULT_TRACKED_FRAME

    # -- inputs ---------------------------------------------------------------

    def _on_image(self, msg) -> None:
        """Subscription callback: check the stamp and hand the frame to the worker (no detection here)."""
        stamp_ns = conv.stamp_to_ns(msg.header.stamp)
        with self._lock:
            previous = self._last_image_stamp_ns
            # Remember even a backwards stamp: after a bag loop the stream goes on from there.
            self._last_image_stamp_ns = stamp_ns
            if msg.header.frame_id and not self._image_frame:
                self._image_frame = msg.header.frame_id
        if previous is not None and stamp_ns <= previous:
            if previous - stamp_ns <= self._reorder_tolerance_ns:
                # a repeated or slightly reordered frame: not a new view of anything
                self._reject(
                    "image",
                    "time_backwards",
                    f"image stamp {stamp_ns * 1e-9:.6f} s is not after the previous image's {previous * 1e-9:.6f} s",
                )
                return
            # A jump back (a bag replayed in a loop, a simulator reset): the stream goes
            # on from here; the session clears its pose buffer and waiting frames (and
            # says so in its warnings), the views collected so far are kept.
            with self._lock:
                self._time_jumps += 1
            self.get_logger().warning(
                f"image time jumped back by {(previous - stamp_ns) * 1e-9:.3f} s (bag loop or simulator reset?): "
                "pose buffer and waiting frames cleared; the views collected so far are kept",
                throttle_duration_sec=WARNING_THROTTLE_S,
            )
        dropped = self._frames.put((msg, stamp_ns))
        if dropped:
            with self._lock:
                self._dropped += dropped
            for _ in range(dropped):
                self._session.note_dropped()

    def _on_pose(self, msg) -> None:
        try:
            if isinstance(msg, TransformStamped):
                T_world_tracked = conv.transform_to_matrix(msg)
            else:
                T_world_tracked = conv.pose_to_matrix(msg)
        except conv.RejectedMessage as exc:
            self._reject("pose", exc.reason, str(exc))
            return
        child_frame = msg.child_frame_id if isinstance(msg, TransformStamped) else ""
        if (msg.header.frame_id and not self._pose_frame) or (child_frame and not self._tracked_child_frame):
            with self._lock:  # the first pose only
                self._pose_frame = self._pose_frame or msg.header.frame_id
                self._tracked_child_frame = self._tracked_child_frame or child_frame
        # The session never raises on a bad pose: it rejects it with a reason. Under its
        # lock: the rigidity check, the append, and deciding images that waited for it.
        with self._accept_lock:
            decision = self._session.add_pose(T_world_tracked, conv.stamp_to_ns(msg.header.stamp), msg.header.frame_id)
            # What those decisions change is published by the output thread, not here.
            self._post(self._session.poll())
        if decision.warning:  # accepted after clearing the buffer (time went backwards)
            self._reject("pose", "time_backwards", decision.warning)
        if not decision.accepted:
            self._reject("pose", _reason_key(decision.reason), decision.reason)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        with self._lock:
            self._driver_camera_info = msg

    def _work(self) -> None:
        """Worker thread: convert, detect (in the session), publish what changed."""
        while True:
            item = self._frames.get()
            if item is None:  # closed
                return
            msg, stamp_ns = item
            try:
                if isinstance(msg, CompressedImage):
                    gray = conv.compressed_image_to_gray(msg, eight_bit=False)
                else:
                    gray = conv.image_to_gray(msg, eight_bit=False)
                found = self._session.find_target(gray, stamp_ns)  # detection: no node lock held
            except conv.RejectedMessage as exc:
                self._reject("image", exc.reason, str(exc))
                continue
            except CalibrationError as exc:
                self._reject("image", "invalid", str(exc))
                continue
            except Exception as exc:
                self._reject("image", "internal_error", f"{type(exc).__name__}: {exc}")
                self.get_logger().error(
                    f"unexpected error while processing a frame: {exc!r}", throttle_duration_sec=WARNING_THROTTLE_S
                )
                continue
            with self._accept_lock:
                frame = found if isinstance(found, FrameDecision) else self._session.add_detection(found, stamp_ns)
                # with the frames that timed out waiting for a pose
                self._post([frame] + self._session.poll())

    def _post(self, decisions: list) -> None:
        """Journal the views accepted, then hand the decisions to the output thread."""
        if not decisions:
            return
        for frame in decisions:
            if getattr(frame, "accepted", False):
                # journaled here, right after the session took it (an append to an open
                # file; its fsync is batched), before any ~/status can count it: a view a
                # user saw counted survives a crash
                self._journal_view(frame.view)
        with self._decisions_ready:
            self._decisions.extend(decisions)
            self._decisions_ready.notify()

    def _publish_decisions(self) -> None:
        """Output thread: publish ~/coverage and ~/status for the decisions posted."""
        while True:
            with self._decisions_ready:
                self._decisions_ready.wait_for(lambda: self._decisions or self._decisions_closed)
                if not self._decisions:
                    return  # closed, and everything posted before was published
                decisions = list(self._decisions)
                self._decisions.clear()
            try:
                self._after_frames(decisions)
            except Exception as exc:
                self._internal_error("publish_decisions", exc)

    def _after_frames(self, decisions: list) -> None:
        if any(getattr(frame, "accepted", False) for frame in decisions):
            self._publish_coverage()  # once for however many views arrived together
            self._publish_status(force=True)
        else:
            self._publish_status()

    def _reject(self, source: str, reason: str, text: str, count: bool = True) -> None:
        """Count a rejected message and log it, at most once per WARNING_THROTTLE_S per reason."""
        key = f"{source}.{reason}"
        now = time.monotonic()
        with self._lock:
            if count:
                self._rejected[key] += 1
            last = self._last_warning.get(key)
            if last is not None and now - last < WARNING_THROTTLE_S:
                self._suppressed[key] += 1
                return
            self._last_warning[key] = now
            suppressed = self._suppressed.pop(key, 0)
        more = f" ({suppressed} similar since the last warning)" if suppressed else ""
        self.get_logger().warning(f"rejected {source} message ({reason}): {text}{more}")

    # -- publishing -----------------------------------------------------------

    def _publish_calibration(self, calibration: CameraCalibration, result: Any, source: str) -> PublishedCalibration:
        stamp = self.get_clock().now().to_msg()
        camera_info = conv.calibration_to_camera_info(calibration, self.optical_frame, stamp)
        transforms: list[TransformStamped] = []
        T_camera_world = getattr(result, "T_camera_world", None)
        if T_camera_world is not None:
            transforms.append(
                conv.matrix_to_transform_stamped(
                    invert_transform(T_camera_world), self.world_frame, self.optical_frame, stamp
                )
            )
        T_tracked_target = getattr(result, "T_tracked_target", None)
        if T_tracked_target is not None and self.config.estimate_target_offset:
            transforms.append(
                conv.matrix_to_transform_stamped(T_tracked_target, self.tracked_frame, self.options.target_frame, stamp)
            )
        published = PublishedCalibration(calibration, camera_info, result, source, tuple(transforms))
        with self._publish_lock:
            self._camera_info_pub.publish(camera_info)
            if transforms:
                self._extrinsic_pub.publish(transforms[0])
                if self._tf is not None:
                    self._tf.send(transforms)
        with self._lock:
            self._published = published
        return published

    def _publish_coverage(self) -> None:
        try:
            coverage_rgb = self._session.coverage_image()
        except CalibrationError as exc:
            self.get_logger().warning(f"could not render ~/coverage: {exc}", throttle_duration_sec=WARNING_THROTTLE_S)
            return
        if coverage_rgb is None:
            return
        msg = conv.numpy_to_image(
            coverage_rgb, "rgb8", frame_id=self.optical_frame, stamp=self.get_clock().now().to_msg()
        )
        with self._publish_lock:
            self._coverage_pub.publish(msg)

    def status(self) -> dict:
        """The JSON-able dict ``~/status`` carries."""
        with self._accept_lock:  # no view accepted but not yet journaled (see _accept_lock)
            session = self._session.status()
            journal = self._journal
            views_written = journal.views_written if journal is not None else 0
        counts = {put.name: put.loss.summary() for put in self._inputs}  # (received, lost)
        with self._lock:
            published = self._published
            status = {
                "node": self.get_fully_qualified_name(),
                "mode": self.config.mode,
                "calibrating": self._calibrating,
                "session": session,
                "rejected": dict(sorted(self._rejected.items())),
                "rejected_total": int(sum(self._rejected.values())),
                "dropped_frames": self._dropped,
                "queued_frames": len(self._frames) if self._frames is not None else 0,
                "received": {name: received for name, (received, _) in counts.items()},
                "lost": {name: lost for name, (_, lost) in counts.items()},
                "qos": {put.name: put.summary() for put in self._inputs},
                "tf_static": self._tf is not None,
                "calibration": _calibration_summary(published),
                "last_calibration": self._last_calibration,
                "time_jumps": self._time_jumps,
                "resumed": self._resumed,
                "journal": dict(self._journal_info, views_written=views_written),
                "warnings": list(self._node_warnings),
            }
            if self._driver_camera_info is not None:
                info = self._driver_camera_info
                status["driver_camera_info"] = {
                    "width": int(info.width),
                    "height": int(info.height),
                    "distortion_model": info.distortion_model,
                    "fx": float(info.k[0]),
                    "fy": float(info.k[4]),
                    "cx": float(info.k[2]),
                    "cy": float(info.k[5]),
                }
        return status

    def _publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        with self._lock:
            if not force and now - self._last_status_publish < STATUS_MIN_INTERVAL_S:
                return
            self._last_status_publish = now
        msg = String(data=json.dumps(self.status(), default=_json_default))
        with self._publish_lock:
            self._status_pub.publish(msg)

    def _on_status_timer(self) -> None:
        with self._accept_lock:
            self._post(self._session.poll())  # frames that timed out waiting for a pose
        self._publish_status(force=True)

    # -- services -------------------------------------------------------------

    def _on_calibrate(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._calibrate_lock.acquire(blocking=False):
            response.success = False
            response.message = "busy: a calibration is already running; call again when it has finished"
            return response
        try:
            with self._lock:
                self._calibrating = True
            self._publish_status(force=True)
            response.success, response.message = self._calibrate()
        finally:
            with self._lock:
                self._calibrating = False
            self._calibrate_lock.release()
        self._log_outcome(response.success, response.message)
        self._publish_status(force=True)
        return response

    def _log_outcome(self, success: bool, message: str) -> None:
        # One call site per severity: rclpy raises ValueError when a call site's
        # severity changes between calls, which would kill the service callback.
        if success:
            self.get_logger().info(message)
        else:
            self.get_logger().warning(message)

    def _calibrate(self) -> tuple[bool, str]:
        with self._lock:
            kept = " (the previous calibration stays published)" if self._published is not None else ""
        size = self._session.current_image_size
        sizes = self._session.observations().image_sizes()
        # after a resolution change the current size is calibrated; say what was left out
        others = "; ".join(f"{n} views at {w}x{h}" for (w, h), n in sizes.items() if (w, h) != size)
        not_used = f" (not used, another image size: {others})" if others else ""
        result = None
        try:
            result = self._session.calibrate()
            failed = list(self._session.check_gates(result))
            if failed:
                return self._calibration_done(
                    False,
                    (
                        f"calibration rejected by gate{'s' if len(failed) > 1 else ''} "
                        f"{'; '.join(str(g) for g in failed)}: {_result_line(result)}"
                        f"{self._rejected_text(result)}{not_used}{kept}"
                    ),
                    result,
                )
            calibration = CameraCalibration.from_result(
                result, camera_name=self.config.camera_name, alpha=float(self.get_parameter("rectify_alpha").value)
            )
        except CalibrationError as exc:
            return self._calibration_done(False, f"calibration failed: {exc}{not_used}{kept}", result)
        self._publish_calibration(calibration, result, source="calibrate")
        return self._calibration_done(True, _result_line(result) + self._rejected_text(result) + not_used, result)

    def _rejected_text(self, result: Any) -> str:
        """``; left out ...`` naming the views the solver rejected (a wrong pose, a bad detection)."""
        rejected = self._session.rejected_views(result)
        if not rejected:
            return ""
        named = ", ".join(
            f"image at {view.stamp_ns * 1e-9:.6f} s ({reason})" for view, reason in rejected[:MAX_NAMED_VIEWS]
        )
        more = f" and {len(rejected) - MAX_NAMED_VIEWS} more" if len(rejected) > MAX_NAMED_VIEWS else ""
        return f"; left out {len(rejected)} view{'s' if len(rejected) > 1 else ''}: {named}{more}"

    def _calibration_done(self, success: bool, message: str, result: Any) -> tuple[bool, str]:
        """Keep the outcome for ``~/status`` (``last_calibration``) and return it."""
        rejected = self._session.rejected_views(result) if result is not None else []
        outcome = {
            "success": success,
            "message": message,
            "stamp_ns": self.get_clock().now().nanoseconds,
            "image_size": list(result.image_size) if result is not None else None,
            "rms_px": float(result.rms_px) if result is not None else None,
            "rejected_views": [{"stamp_ns": view.stamp_ns, "reason": reason} for view, reason in rejected],
        }
        with self._lock:
            self._last_calibration = outcome
        return success, message

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._calibrate_lock.locked():
            response.success = False
            response.message = "busy: a calibration is running; reset after it has finished"
            return response
        with self._journal_lock:
            self._session.reset()
            journal = self._journal
            if journal is not None:
                try:
                    journal.append_reset()  # a later resume starts after this point
                except (OSError, CalibrationError) as exc:
                    self._warn_node(
                        f"journal: could not record the reset ({exc}); a resume would restore the views cleared now"
                    )
        for put in self._inputs:
            put.loss.reset()
        with self._lock:
            self._rejected.clear()
            self._dropped = 0
            self._time_jumps = 0
            self._last_image_stamp_ns = None
            kept = self._published is not None
        self._publish_coverage()
        self._publish_status(force=True)
        response.success = True
        response.message = "observations cleared" + ("; the last calibration stays published" if kept else "")
        return response

    def _on_save(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        output_dir = self.config.output_path
        with self._lock:
            published = self._published
        written: list[str] = []
        try:
            output_dir.mkdir(parents=True, exist_ok=True)
            self._session.save_observations(OBSERVATIONS_NPZ)
            written.append(OBSERVATIONS_NPZ)
            if published is not None:
                # the node's camera_name (sanitised by CameraCalibration), also for a stored calibration
                calibration = dataclasses.replace(published.calibration, camera_name=self.config.camera_name)
                write_camera_yaml(resolve_inside(output_dir, CAMERA_YAML), calibration)
                written.append(CAMERA_YAML)
                if published.result is not None:
                    report = json.dumps(published.result.to_dict(), indent=2, default=_json_default)
                    atomic_write(resolve_inside(output_dir, REPORT_JSON), report + "\n")
                    written.append(REPORT_JSON)
        except (OSError, CalibrationError) as exc:
            response.success = False
            response.message = f"save failed after writing {', '.join(written) or 'nothing'} in {output_dir}: {exc}"
            return response
        if published is None:
            response.success = False
            response.message = (
                f"no calibration to save yet (call {self.resolve_service_name(SERVICE_CALIBRATE)} first); "
                f"wrote {', '.join(written)} ({len(self._session.observations())} views) "
                f"to {output_dir}"
            )
        else:
            response.success = True
            response.message = f"wrote {', '.join(written)} to {output_dir}"
        return response

    def _on_commit(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._commit()
        self._log_outcome(response.success, response.message)
        return response

    def _commit(self) -> tuple[bool, str]:
        with self._lock:
            published = self._published
        if published is None:
            return (
                False,
                f"nothing to commit: no calibration yet (call {self.resolve_service_name(SERVICE_CALIBRATE)} first)",
            )
        service = self._set_camera_info.srv_name
        timeout_s = float(self.get_parameter("commit_timeout_s").value)
        if not self._set_camera_info.wait_for_service(timeout_sec=timeout_s):
            return False, (
                f"commit failed: no sensor_msgs/SetCameraInfo service {service} after {timeout_s:g} s "
                "(is the camera driver running? set the set_camera_info_service parameter)"
            )
        future = self._set_camera_info.call_async(SetCameraInfo.Request(camera_info=published.camera_info))
        answered = threading.Event()
        future.add_done_callback(lambda _future: answered.set())
        if not answered.wait(timeout_s):
            self._set_camera_info.remove_pending_request(future)
            return False, f"commit failed: {service} did not answer within {timeout_s:g} s"
        answer = future.result()
        if answer is None or not answer.success:
            detail = answer.status_message if answer is not None else "no response"
            return False, f"commit failed: the driver refused the calibration: {detail}"
        return True, f"committed to {service}" + (f": {answer.status_message}" if answer.status_message else "")

    # -- teardown -------------------------------------------------------------

    def _teardown(self) -> None:
        frames, worker = getattr(self, "_frames", None), getattr(self, "_worker", None)
        if frames is not None:
            frames.close()
        if worker is not None and worker is not threading.current_thread():
            worker.join(timeout=30.0)
        output = getattr(self, "_output", None)
        if output is not None:
            # after the worker: the decision on its last frame is still published
            with self._decisions_ready:
                self._decisions_closed = True
                self._decisions_ready.notify_all()
            if output is not threading.current_thread():
                output.join(timeout=30.0)
        journal = getattr(self, "_journal", None)
        if journal is not None:
            self._journal = None
            try:
                journal.close()  # summary and footer: a complete MCAP file
            except OSError as exc:
                self.get_logger().warning(f"journal {journal.path}: closing failed: {exc}")

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the frame in hand), then destroy the node."""
        self._teardown()
        super().destroy_node()


# ----------------------------------------------------------------------------- helpers


def _problem_lines(message: str) -> list[str]:
    """The bullet lines of a core ConfigurationError (or the message itself)."""
    lines = [line.strip()[2:] for line in message.splitlines() if line.strip().startswith("- ")]
    return lines or [message]


def _reason_key(reason: str) -> str:
    """Counter key of a pose the session rejected (its reason is a sentence)."""
    if "repeats" in reason:
        return "duplicate_stamp"
    if "world frame" in reason:
        return "frame"
    return "invalid"


def _json_default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    return str(value)


def _with_std(result: Any, name: str, value: float) -> str:
    std = (getattr(result, "std", None) or {}).get(name)
    return f"{name} {value:.2f}" + (f" ± {std:.2f}" if std is not None else " (fixed)")


def _result_line(result: Any) -> str:
    """One line: RMS, fx, fy, cx, cy with 1-sigma, and the views used."""
    i = result.intrinsics
    views = len(result.views_used) if getattr(result, "views_used", None) else len(result.T_camera_target)
    return (
        f"RMS {result.rms_px:.3f} px, "
        + ", ".join(_with_std(result, n, getattr(i, n)) for n in ("fx", "fy", "cx", "cy"))
        + f" px, {views} views used"
    )


def _calibration_summary(published: PublishedCalibration | None) -> dict | None:
    if published is None:
        return None
    intrinsics = published.calibration.intrinsics
    summary = {
        "source": published.source,
        "stamp_ns": conv.stamp_to_ns(published.camera_info.header.stamp),
        "image_size": list(published.calibration.image_size),
        "distortion_model": published.calibration.distortion.model,
        "fx": intrinsics.fx,
        "fy": intrinsics.fy,
        "cx": intrinsics.cx,
        "cy": intrinsics.cy,
        "transforms": [f"{t.header.frame_id} -> {t.child_frame_id}" for t in published.transforms],
    }
    if published.result is not None:
        summary["rms_px"] = float(published.result.rms_px)
        summary["std"] = {k: float(v) for k, v in (published.result.std or {}).items()}
    return summary


def main(args: list[str] | None = None) -> int:
    """Entry point of ``camcal_node``: spin a :class:`CalibrationNode` until shutdown."""
    rclpy.init(args=args)
    try:
        try:
            node = CalibrationNode()
        except CalibrationError as exc:  # bad parameters, unreadable saved observations to resume
            rclpy.logging.get_logger(NODE_NAME).fatal(str(exc))
            return 2
        # Inputs run in the spinning thread (NodeExecutor); the pool serves the calibrate
        # service, the other services, the driver client (a commit waits for it) and
        # the status timer, each of which may run while another does.
        executor = NodeExecutor(num_threads=4)
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            executor.shutdown(timeout_sec=5.0)
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
