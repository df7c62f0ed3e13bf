"""The node's Trigger services: calibrate, reset, save, commit (and check, :mod:`.check`).

Each runs in the executor's pool. ``~/calibrate`` has a callback group of its
own (it solves for seconds while inputs flow); reset and save share one
(mutually exclusive: a save never sees half a reset); ``~/commit`` has its
own, so a driver that never answers holds up nothing but the commit;
``~/check`` has its own too. Every calibration's outcome, and every check's,
is published on ``/diagnostics`` (:mod:`.diagnostics`).

A failure never replaces what is published or saved; every answer says what
happened and what to do next.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sensor_msgs.srv import SetCameraInfo
from std_srvs.srv import Trigger

from ..core.camera_yaml import CameraCalibration, read_camera_yaml, sanitize_camera_name, write_camera_yaml
from ..core.config import SessionConfig
from ..core.errors import CalibrationError, ConfigurationError
from ..core.fileio import atomic_write, resolve_inside
from ..core.observations import ObservationSet
from ..core.session import CalibrationSession, SessionSolve
from ..report.schema import build_report, dumps, summary_line
from .calibration_url import resolve_calibration_url
from .check import CheckService
from .diagnostics import DiagnosticsPublisher
from .outputs import Outputs
from .parameters import NodeOptions
from .pipeline import FramePipeline
from .stats import NodeStats
from .status import rejected_text, uncertainty_summary

__all__ = ["CAMERA_YAML", "OBSERVATIONS_NPZ", "PREVIOUS_OBSERVATIONS_NPZ", "REPORT_JSON", "NodeServices"]

#: File names written by ``~/save`` inside ``output_dir``.
CAMERA_YAML = "camera.yaml"
REPORT_JSON = "report.json"
OBSERVATIONS_NPZ = "observations.npz"
#: Where ``~/save`` keeps an ``observations.npz`` that held more views than it would write.
PREVIOUS_OBSERVATIONS_NPZ = "observations.previous.npz"


class NodeServices:
    """The service handlers (``handler(request, response) -> response``).

    Parameters
    ----------
    node : rclpy.node.Node
    config : SessionConfig
    options : NodeOptions
    pipeline : FramePipeline
        Owns the session's inputs; its lock is taken to reset.
    outputs : Outputs
    stats : NodeStats
    on_reset : callable
        Called after a reset (the node zeroes its input counters).
    set_camera_info : rclpy client
        Of the driver's SetCameraInfo service.
    """

    def __init__(
        self,
        node: Any,
        config: SessionConfig,
        options: NodeOptions,
        pipeline: FramePipeline,
        outputs: Outputs,
        stats: NodeStats,
        on_reset: Callable[[], None],
        set_camera_info: Any,
    ) -> None:
        self._node = node
        self._config = config
        self._options = options
        self._pipeline = pipeline
        self._session: CalibrationSession = pipeline.session
        self._outputs = outputs
        self._stats = stats
        self._on_reset = on_reset
        self._set_camera_info = set_camera_info
        self._calibrating = threading.Lock()  # held while a calibration runs: "busy"
        self._lock = threading.Lock()
        self._last_calibration: dict | None = None
        self.diagnostics = DiagnosticsPublisher(node, config.camera_name)
        self.checker = CheckService(node, config, self._session, outputs, self.diagnostics)

    def service_name(self, which: str) -> str:
        return str(self._node.resolve_service_name(f"~/{which}"))

    @property
    def calibrating(self) -> bool:
        return self._calibrating.locked()

    @property
    def last_calibration(self) -> dict | None:
        with self._lock:
            return self._last_calibration

    def publish_stored_calibration(self, url: str) -> None:
        """At start: publish the calibration at ``calibration_url`` if there is one (an unreadable one is reported)."""
        try:
            # sanitised as camera_info_manager does: ${NAME} must not walk out of a directory
            path = resolve_calibration_url(url, sanitize_camera_name(self._config.camera_name))
        except ConfigurationError as exc:
            self._stats.warn(f"ignoring calibration_url: {exc}")
            return
        if path is None:
            return
        if not path.is_file():
            self._node.get_logger().info(f"no stored calibration at {path} yet ({url})")
            return
        try:
            calibration = read_camera_yaml(path)
        except Exception as exc:
            self._stats.warn(f"ignoring the stored calibration {path} (calibration_url): {exc}; starting without one")
            return
        self._outputs.publish_calibration(calibration, None, source=str(path))
        self._node.get_logger().info(f"published the stored calibration {path}")

    # -- calibrate -------------------------------------------------------------------------

    def calibrate(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._calibrating.acquire(blocking=False):
            response.success = False
            response.message = "busy: a calibration is already running; call again when it has finished"
            return response
        try:
            self._outputs.request(force=True)
            response.success, response.message = self._calibrate()
        finally:
            self._calibrating.release()
        self._log_outcome(response.success, response.message)
        self._outputs.request(force=True)
        return response

    def _calibrate(self) -> tuple[bool, str]:
        kept = " (the previous calibration stays published)" if self._outputs.published is not None else ""
        size = self._session.current_image_size
        sizes = self._session.observations().image_sizes()
        # after a resolution change the current size is calibrated; say what was left out
        others = "; ".join(f"{n} views at {w}x{h}" for (w, h), n in sizes.items() if (w, h) != size)
        not_used = f" (not used, another image size: {others})" if others else ""
        solve: SessionSolve | None = None
        try:
            solve = self._session.solve()
            result = solve.result
            failed = self._session.check_gates(result)
            left_out = rejected_text(solve.rejected_views)
            if failed:
                gates = "; ".join(failed)
                return self._done(
                    False,
                    f"calibration rejected by gate{'s' if len(failed) > 1 else ''}: {gates}. "
                    f"{summary_line(result)}{left_out}{not_used}{self._lag_hint()}{kept}",
                    solve,
                )
            alpha = float(self._node.get_parameter("rectify_alpha").value)
            calibration = CameraCalibration.from_result(result, camera_name=self._config.camera_name, alpha=alpha)
        except CalibrationError as exc:
            message = f"calibration failed: {exc}{not_used}{self._lag_hint()}{kept}"
            return self._done(False, message, solve, solved=False)
        published = self._outputs.publish_calibration(calibration, solve, source="calibrate")
        if published.tf_problem:  # published but for the camera's edge on /tf_static: say so, keep it all
            return self._done(False, f"{summary_line(result)}{left_out}{not_used}; {published.tf_problem}", solve)
        # a warning (board scale, pose noise far above the tracker's spec) belongs in the answer itself
        warned = "".join(f"; warning: {w}" for w in solve.warnings)
        return self._done(True, summary_line(result) + left_out + not_used + warned, solve)

    def _lag_hint(self) -> str:
        """``; likely cause: poses lag images by ~0.30 s: ...`` when the clocks look offset."""
        advice = self._session.pose_lag_advice()
        return f"; likely cause: {advice}" if advice else ""

    def _done(self, success: bool, message: str, solve: SessionSolve | None, solved: bool = True) -> tuple[bool, str]:
        """Keep the outcome for ``~/status`` (``last_calibration``), publish it on ``/diagnostics``, return it.

        ``solved`` False: the calibration failed (``ERROR``) even if a solve was made;
        else a failure is a gate's rejection (``WARN``).
        """
        result = solve.result if solve is not None else None
        rejected = solve.rejected_views if solve is not None else []
        outcome = {
            "success": success,
            "message": message,
            "stamp_ns": self._node.get_clock().now().nanoseconds,
            "image_size": list(result.image_size) if result is not None else None,
            "rms_px": float(result.rms_px) if result is not None else None,
            **uncertainty_summary(result, self._outputs.reported_edges(result)),
            "rejected_views": [{"stamp_ns": view.stamp_ns, "reason": reason} for view, reason in rejected],
        }
        with self._lock:
            self._last_calibration = outcome
        self.diagnostics.calibration(success, message, result if solved else None)
        return success, message

    def _log_outcome(self, success: bool, message: str) -> None:
        # One call site per severity: rclpy raises ValueError when a call site's
        # severity changes between calls, which would kill the service callback.
        if success:
            self._node.get_logger().info(message)
        else:
            self._node.get_logger().warning(message)

    # -- rectify_alpha changes -----------------------------------------------------------------

    def apply_rectify_alpha(self, alpha: float) -> None:
        """Re-publish the calibration with a new ``rectify_alpha`` (called after the parameter changed)."""
        published = self._outputs.published
        if published is None or published.solve is None:
            return
        calibration = CameraCalibration.from_result(
            published.solve.result, camera_name=self._config.camera_name, alpha=float(alpha)
        )
        self._outputs.publish_calibration(calibration, published.solve, source=published.source)

    # -- reset -------------------------------------------------------------------------------

    def reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.calibrating:
            response.success = False
            response.message = "busy: a calibration is running; reset after it has finished"
            return response
        warning = self._pipeline.reset()
        if warning:
            self._stats.warn(warning)
        self._stats.reset_counts()
        self._on_reset()
        self._outputs.request(coverage=True, force=True)
        response.success = True
        kept = self._outputs.published is not None
        response.message = "observations cleared" + ("; the last calibration stays published" if kept else "")
        return response

    # -- save --------------------------------------------------------------------------------

    def save(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        output_dir = self._config.output_path
        published = self._outputs.published
        observations = self._session.observations()
        written: list[str] = []
        kept_old = ""
        try:
            output_dir.mkdir(parents=True, exist_ok=True)
            kept_old = self._keep_larger_observations(output_dir, len(observations))
            observations.save(resolve_inside(output_dir, OBSERVATIONS_NPZ))
            written.append(OBSERVATIONS_NPZ)
            if published is not None:
                # the node's camera_name (sanitised by CameraCalibration), also for a stored calibration
                calibration = dataclasses.replace(published.calibration, camera_name=self._config.camera_name)
                write_camera_yaml(resolve_inside(output_dir, CAMERA_YAML), calibration)
                written.append(CAMERA_YAML)
                if published.solve is not None:
                    atomic_write(resolve_inside(output_dir, REPORT_JSON), self._report(published.solve))
                    written.append(REPORT_JSON)
        except (OSError, CalibrationError) as exc:
            response.success = False
            response.message = f"save failed after writing {', '.join(written) or 'nothing'} in {output_dir}: {exc}"
            return response
        if published is None:
            response.success = False
            response.message = (
                f"no calibration to save yet (call {self.service_name('calibrate')} first); "
                f"wrote {', '.join(written)} ({len(observations)} views) to {output_dir}{kept_old}"
            )
        else:
            response.success = True
            response.message = f"wrote {', '.join(written)} to {output_dir}{kept_old}"
        return response

    def _report(self, solve: SessionSolve) -> str:
        """``report.json`` of ``solve``: the one versioned report (:mod:`camcal_ros.report.schema`)."""
        source = {
            "kind": "node",
            "node": self._node.get_fully_qualified_name(),
            "image_topic": self._config.image_topic,
            "pose_topic": self._config.pose_topic if self._config.mode == "known_pose" else "",
        }
        edges = self._outputs.reported_edges(solve.result)
        return dumps(
            build_report(solve.result, views=solve.views, source=source, config=self._config.to_params(), edges=edges)
        )

    @staticmethod
    def _keep_larger_observations(output_dir: Path, n_views: int) -> str:
        """Move an ``observations.npz`` with more views than ``n_views`` aside; says so (or "")."""
        path = output_dir / OBSERVATIONS_NPZ
        if not path.is_file():
            return ""
        try:
            n_old = len(ObservationSet.load(path))
        except (OSError, CalibrationError):
            return ""  # unreadable: nothing worth keeping
        if n_old <= n_views:
            return ""
        path.replace(output_dir / PREVIOUS_OBSERVATIONS_NPZ)
        return (
            f"; the {OBSERVATIONS_NPZ} there held {n_old} views, more than the {n_views} saved now: "
            f"kept as {PREVIOUS_OBSERVATIONS_NPZ}"
        )

    # -- commit ------------------------------------------------------------------------------

    def commit(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._commit()
        self._log_outcome(response.success, response.message)
        return response

    def _commit(self) -> tuple[bool, str]:
        published = self._outputs.published
        if published is None:
            return False, f"nothing to commit: no calibration yet (call {self.service_name('calibrate')} first)"
        service = self._set_camera_info.srv_name
        timeout_s = float(self._node.get_parameter("commit_timeout_s").value)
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
