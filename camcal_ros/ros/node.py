"""The on-robot calibration node: ``camcal`` (console script ``camcal_node``).

A thin adapter over :class:`camcal_ros.core.session.CalibrationSession`: it
declares parameters, converts messages, and publishes what the session computes. No
calibration math lives here; each job has a module: :mod:`.parameters`, :mod:`.inputs`
(subscriptions, adaptive QoS), :mod:`.pipeline` (session inputs, detection, journal),
:mod:`.outputs` (CameraInfo, TF, ``~/coverage``, ``~/status``), :mod:`.services`,
:mod:`.resume`, :mod:`.frame_names`, :mod:`.stats`; a camera rig (``image_topics``): :mod:`.rig_node`.

Interface
---------
Subscribes
    ``image_topic`` (sensor_msgs/Image; ``image_transport: compressed`` takes
    sensor_msgs/CompressedImage on ``<image_topic>/compressed``),
    ``pose_topic`` (geometry_msgs/PoseStamped, or TransformStamped with
    ``pose_type``) in ``known_pose`` mode, or with ``pose_type: tf`` ``/tf`` and
    ``/tf_static`` (tf2_msgs/TFMessage), ``camera_info_topic`` if set.
Publishes
    ``~/camera_info`` (sensor_msgs/CameraInfo, latched), ``~/extrinsic`` (geometry_msgs/TransformStamped
    world -> optical frame, latched), ``/tf_static`` (when tf2_msgs is installed), ``~/status``
    (std_msgs/String, JSON, about 1 Hz and on change), ``~/coverage`` (sensor_msgs/Image rgb8, latched),
    ``/diagnostics`` after every calibration and check (:mod:`.diagnostics`).
Services (std_srvs/Trigger)
    ``~/calibrate``, ``~/reset``, ``~/save``, ``~/commit`` (calls ``set_camera_info_service``,
    sensor_msgs/SetCameraInfo), ``~/check`` (:mod:`.check`).

``~/status``: see :func:`.status.node_status`.

Files
-----
Inside ``output_dir`` (default ``~/.ros/camcal/<camera_name>/``; the node's
name when ``camera_name`` is not set): ``journal_NNNN.mcap`` (every accepted
view as it is accepted, from the first view on), and on ``~/save``
``observations.npz``, ``camera.yaml``, ``report.json``, each atomically.

Threads (the concurrency model)
-------------------------------
* The spinning thread (:class:`~camcal_ros.ros.executor.NodeExecutor`) runs the input callbacks
  inline: they convert and enqueue into the pipeline's one queue, nothing else (no session, lock, file).
* The pipeline thread owns everything that goes into the session and the journal
  (:mod:`.pipeline`); it hands decisions to the output thread.
* The output thread publishes ``~/coverage`` and ``~/status`` (:mod:`.outputs`).
* Pool threads run the services and the status timer; they read the session (its own lock)
  and reset it under the pipeline's lock.
Lock order: pipeline lock, then the session's; the small locks of stats, frame names,
journal info, outputs and inputs are leaves (nothing is called while holding them).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo
from sensor_msgs.srv import SetCameraInfo
from std_srvs.srv import Trigger

from ..core.camera_yaml import sanitize_camera_name
from ..core.config import DEFAULT_OUTPUT_ROOT
from ..core.errors import CalibrationError
from . import conversions as conv
from .executor import InlineCallbackGroup, NodeExecutor
from .frame_names import FrameNames
from .inputs import InputSubscriptions, make_inputs
from .journal_keeper import JournalKeeper
from .message_loss import MESSAGE_INFO_SUPPORTED
from .outputs import Outputs
from .parameter_sources import missing_params_files, read_parameter_sources
from .parameters import declare_parameters
from .pipeline import FramePipeline, PoseInput
from .qos import CAMERA_INFO_INPUT_QOS
from .rig_node import RigRuntime
from .services import NodeServices
from .stats import NodeStats
from .status import node_status

NODE_NAME = "camcal"


class CalibrationNode(Node):
    """Collects views from live topics and calibrates on request.

    Parameters
    ----------
    node_name : str
        Default ``camcal``.
    command_line : list of str, optional
        The process's arguments (``main`` passes them): read to name parameter
        typos and params files that apply to no section (see :mod:`.parameter_sources`).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    ConfigurationError
        At construction, listing every invalid parameter (nothing is subscribed then).
    """

    def __init__(self, node_name: str = NODE_NAME, *, command_line: list[str] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.pipeline: FramePipeline | None = None
        self.outputs: Outputs | None = None
        self.rig: Any = None  # a RigRuntime (.rig_node) when image_topics is set
        try:
            self._setup(command_line or [], list(kwargs.get("parameter_overrides") or []))
        except BaseException:
            self._teardown()
            super().destroy_node()
            raise

    def create_publisher(self, *args: Any, **kwargs: Any):
        """As :meth:`rclpy.node.Node.create_publisher`, without default QoS-event handlers.

        rclpy gives every publisher two (incompatible QoS, incompatible type) that
        only log; each is a waitable the executor re-adds in Python on every wake-up
        and they were a quarter of the executor's cost per message.
        """
        kwargs.setdefault("event_callbacks", PublisherEventCallbacks(use_default_callbacks=False))
        return super().create_publisher(*args, **kwargs)

    def _setup(self, command_line: list[str], overrides: list) -> None:
        from ..core.session import CalibrationSession, tf_pose_source  # the node's one heavy dependency
        from .resume import plan_resume

        sources = read_parameter_sources(self.get_fully_qualified_name(), command_line, overrides)
        self.stats = NodeStats(self.get_logger())
        for unmatched in sources.unmatched_files:
            self.stats.warn(unmatched)
        self.config, self.options = declare_parameters(self, sources)
        if not self.config.output_dir and "camera_name" not in sources.values:
            # two nodes that name no camera must not share a directory either
            node_dir = f"{DEFAULT_OUTPUT_ROOT}/{sanitize_camera_name(self.get_name())}"
            self.config = dataclasses.replace(self.config, output_dir=node_dir)
        self.frames = FrameNames(
            self.config.optical_frame, self.config.world_frame, self.options.tracked_frame, self.stats.warn
        )
        if self.options.image_topics:  # a camera rig: its own composition
            self.rig = RigRuntime(self, self.config, self.options, self.stats)
            return

        plan = plan_resume(self.config)
        for damaged in plan.damaged:
            self.stats.warn(f"resume: {damaged}")  # the expected end of a killed session
        tf = tf_pose_source(self.options.pose_type, self.config.world_frame, self.options.tracked_frame)
        self.session = CalibrationSession(self.config, observations=plan.observations, tf=tf)
        self._report_resume(plan)
        journal = JournalKeeper(
            self.options.journal,
            self.config.output_path,
            {**self.session.observations().metadata, "camera_mount": self.config.camera_mount},
            continues_chain=plan.continues_journal,
            seed_views=[] if plan.continues_journal else list(self.session.observations()),
            current_views=lambda: list(self.session.observations()),
            warn=self.stats.warn,
            save_service=self.resolve_service_name("~/save"),
        )
        self.outputs = Outputs(
            self, self.frames, self.status, self.session.coverage_image,
            self.config.estimate_target_offset, self.options, tf.buffer if tf is not None else None,
        )  # fmt: skip
        self.pipeline = FramePipeline(
            self.session, journal, self.stats, self._after_decisions,
            self.config.queue_size, self.options.status_period_s, self.frames,
        )  # fmt: skip
        self.driver_camera_info: CameraInfo | None = None
        self._namesakes_reported = 0
        client_group = ReentrantCallbackGroup()
        self._set_camera_info: Any = self.create_client(
            SetCameraInfo, self.options.set_camera_info_service, callback_group=client_group
        )
        self.handlers = NodeServices(
            self, self.config, self.options, self.pipeline, self.outputs, self.stats,
            self._reset_input_counts, self._set_camera_info,
        )  # fmt: skip
        self.outputs.start()
        self.pipeline.start()
        self.handlers.publish_stored_calibration(self.options.calibration_url)
        self.inputs = self._create_inputs()
        for name, handler, group in (
            ("calibrate", self.handlers.calibrate, ReentrantCallbackGroup()),
            ("reset", self.handlers.reset, reset_save := MutuallyExclusiveCallbackGroup()),
            ("save", self.handlers.save, reset_save),
            ("commit", self.handlers.commit, MutuallyExclusiveCallbackGroup()),
            ("check", self.handlers.checker.check, MutuallyExclusiveCallbackGroup()),
        ):
            self.create_service(Trigger, f"~/{name}", self._guarded_service(handler, name), callback_group=group)
        self.add_pre_set_parameters_callback(self._before_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        # Steady clock: ~/status keeps its period when sim time (/clock) jumps back or stops.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.options.status_period_s, self._on_status_timer, clock=steady)
        self.outputs.request(coverage=True, force=True)
        self.get_logger().info(
            f"calibrating in {self.config.mode} mode from {self.inputs.inputs[0].resolved_topic}"
            + (f" and {self.session.pose_source_name}" if self.config.mode == "known_pose" else "")
            + f"; files in {self.config.output_path}; call {self.resolve_service_name('~/calibrate')} "
            "when ~/status shows enough views"
        )

    def _report_resume(self, plan: Any) -> None:
        n_views = len(self.session.observations())
        self.resumed = plan.summary(n_views) if self.config.resume else None
        if plan.not_resumed:
            self.stats.warn(plan.not_resumed)
        if not self.config.resume:
            return
        if not plan.files:
            self.get_logger().info(f"resume: nothing to resume in {self.config.output_path}; starting empty")
            return
        sizes = ", ".join(f"{n} at {w}x{h}" for (w, h), n in self.session.observations().image_sizes().items())
        self.get_logger().info(
            f"resumed {n_views} views ({sizes or 'none'}) from {', '.join(plan.files)} in {self.config.output_path}"
        )

    # -- inputs (spinning thread: convert and enqueue, nothing else) ----------------------

    def _create_inputs(self) -> InputSubscriptions:
        inputs = make_inputs(
            self.config, self.options, self._on_image, self._on_pose, self.stats.internal_error,
            message_info=MESSAGE_INFO_SUPPORTED,  # a module global: a test sets it False, as on Humble
            on_tf=self.pipeline.put_tf if self.pipeline is not None else None,
        )  # fmt: skip
        aux_group = InlineCallbackGroup()
        subscriptions = InputSubscriptions(self, inputs, self.stats.warn, aux_group)
        if self.options.camera_info_topic:
            self.create_subscription(
                CameraInfo, self.options.camera_info_topic, self._on_camera_info, CAMERA_INFO_INPUT_QOS,
                callback_group=aux_group,
            )  # fmt: skip
        self.create_timer(1.0, self._check_namesakes, callback_group=aux_group)
        return subscriptions

    def _on_image(self, msg: Any) -> None:
        assert self.pipeline is not None
        self.pipeline.put_frame(msg, conv.stamp_to_ns(msg.header.stamp))

    def _on_pose(self, msg: Any) -> None:
        assert self.pipeline is not None
        try:
            pose = PoseInput.from_message(msg)
        except conv.RejectedMessage as exc:
            self.stats.reject("pose", exc.reason, str(exc))
            return
        self.pipeline.put_pose(pose)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.driver_camera_info = msg  # one reference, replaced whole

    def _check_namesakes(self) -> None:
        """Warn (once per count) when another node of this very name is on the graph."""
        me = (self.get_name(), self.get_namespace())
        count = sum(1 for entry in self.get_node_names_and_namespaces() if (entry[0], entry[1]) == me)
        if count > 1 and count != self._namesakes_reported:
            self._namesakes_reported = count
            self.stats.warn(
                f"{count} nodes named {self.get_fully_qualified_name()} are running: each answers every "
                "service call and publishes TF; give each camera its own name (-r __node:=camcal_left)"
            )

    def _reset_input_counts(self) -> None:
        for put in self.inputs.inputs:
            put.loss.reset()

    def _after_decisions(self, decisions: list) -> None:
        assert self.outputs is not None
        accepted = any(d.accepted for d in decisions)
        self.outputs.request(coverage=accepted, force=accepted)

    def _on_status_timer(self) -> None:
        assert self.outputs is not None
        self.outputs.request(force=True)

    def _before_set_parameters(self, parameters: list[Parameter]) -> list[Parameter]:
        """``commit_timeout_s: 3`` at run time: an integer for a number parameter is that number."""
        out = []
        for parameter in parameters:
            if (
                parameter.type_ == Parameter.Type.INTEGER
                and self.has_parameter(parameter.name)
                and self.get_parameter(parameter.name).type_ == Parameter.Type.DOUBLE
            ):
                parameter = Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
            out.append(parameter)
        return out

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        for parameter in parameters:
            if parameter.name == "rectify_alpha":
                self.handlers.apply_rectify_alpha(float(parameter.value))  # re-published at once

    def _guarded_service(self, handler: Any, name: str) -> Any:
        """A Trigger handler that answers ``success=False`` on an unexpected exception."""

        def guarded(request: Any, response: Any) -> Any:
            try:
                return handler(request, response)
            except Exception as exc:
                response.success = False
                text = self.stats.internal_error(name, exc)
                response.message = f"{text} (please report it; the node goes on with its views)"
                return response

        return guarded

    # -- status ---------------------------------------------------------------------------

    def status(self) -> dict:
        """The JSON-able dict ``~/status`` carries (keys: :func:`.status.node_status`)."""
        return self.rig.status() if self.rig is not None else node_status(self)

    # -- teardown -------------------------------------------------------------------------

    def _teardown(self) -> None:
        if self.rig is not None:
            self.rig.stop()
        if self.pipeline is not None:
            self.pipeline.stop()  # it finishes the frame in hand
        if self.outputs is not None:
            self.outputs.stop()  # after the pipeline: its last decisions are still published
        if self.pipeline is not None:
            try:
                self.pipeline.journal.close()  # summary and footer: a complete MCAP file
            except OSError as exc:
                self.get_logger().warning(f"journal: closing failed: {exc}")

    def destroy_node(self) -> None:
        """Stop the threads (the pipeline finishes the frame in hand), close the journal, destroy the node."""
        self._teardown()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``camcal_node``: spin a :class:`CalibrationNode` until shutdown; 0 on Ctrl-C."""
    command_line = list(sys.argv if args is None else args)
    missing = missing_params_files(command_line)
    if missing:  # rcl's own error is a bare RCLError traceback
        print(f"camcal_node: {missing}", file=sys.stderr)
        return 2
    try:
        rclpy.init(args=command_line)
    except Exception as exc:  # e.g. rcl refusing a params file: say which, without a traceback
        print(f"camcal_node: cannot start ROS: {exc}", file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = CalibrationNode(command_line=command_line)
        except CalibrationError as exc:  # bad parameters, unreadable saved observations to resume
            rclpy.logging.get_logger(NODE_NAME).fatal(str(exc))
            return 2
        # Inputs run in the spinning thread (NodeExecutor); the pool serves the services,
        # the driver client (a commit waits for it) and the status timer.
        executor = NodeExecutor(num_threads=4)
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception as exc:  # RCLError "context is not valid" after a signal: shutdown, not a bug
            if rclpy.ok():
                raise
            rclpy.logging.get_logger(NODE_NAME).debug(f"spin ended by shutdown: {exc!r}")
        finally:
            _shut_down(executor, node)
    except KeyboardInterrupt:  # a second Ctrl-C during start-up or teardown: still a clean exit
        pass
    finally:
        rclpy.try_shutdown()
    return 0


def _shut_down(executor: NodeExecutor, node: CalibrationNode) -> None:
    """Executor, then node (threads joined, journal closed), even if Ctrl-C is pressed again meanwhile."""
    import signal
    import threading

    in_main = threading.current_thread() is threading.main_thread()  # signals can only be set there
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None  # the journal's footer first
    try:
        executor.shutdown(timeout_sec=5.0)
        node.destroy_node()
    finally:
        if in_main:
            signal.signal(signal.SIGINT, previous)


if __name__ == "__main__":
    sys.exit(main())
