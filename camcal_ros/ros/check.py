"""``~/check`` (std_srvs/Trigger): is the published calibration still good?

Scores the session's views (those collected since the last ``~/reset``)
against the calibration the node publishes, with the library's drift check
(:func:`camcal_ros.core.drift_check.check_views`, at ``check.alpha`` and
``check.min_views``). ``success`` is true when the calibration is consistent
with them; the message is the check's one-line verdict. No published
calibration from a solve (none yet, or one loaded from ``calibration_url``,
which has no covariance to test against), or too few views: ``success`` false
with the reason. The check only reads: no view is used up or dropped.

Runs in a pool thread (its own callback group); it reads the session through
its snapshot (the session's own lock) and the published calibration (one
reference), and publishes the verdict on ``/diagnostics``.
"""

from __future__ import annotations

from typing import Any

from std_srvs.srv import Trigger

from ..core.config import SessionConfig
from ..core.deployed_calibration import DeployedCalibration
from ..core.drift_check import check_views
from ..core.errors import CalibrationError
from ..core.session import CalibrationSession
from .diagnostics import DiagnosticsPublisher
from .outputs import Outputs

__all__ = ["CheckService"]


class CheckService:
    """The ``~/check`` handler (``check(request, response) -> response``).

    Parameters
    ----------
    node : rclpy.node.Node
    config : SessionConfig
        ``config.check`` holds ``alpha`` and ``min_views``.
    session : CalibrationSession
    outputs : Outputs
        Its ``published`` calibration is what is checked.
    diagnostics : DiagnosticsPublisher
    """

    def __init__(
        self,
        node: Any,
        config: SessionConfig,
        session: CalibrationSession,
        outputs: Outputs,
        diagnostics: DiagnosticsPublisher,
    ) -> None:
        self._node = node
        self._config = config
        self._session = session
        self._outputs = outputs
        self._diagnostics = diagnostics

    def check(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._check()
        # one call site per severity (rclpy refuses a call site whose severity changes)
        if response.success:
            self._node.get_logger().info(f"check: {response.message}")
        else:
            self._node.get_logger().warning(f"check: {response.message}")
        return response

    def _check(self) -> tuple[bool, str]:
        published = self._outputs.published
        calibrate = self._node.resolve_service_name("~/calibrate")
        if published is None:
            return False, f"nothing to check: no calibration is published yet (call {calibrate} first)"
        if published.solve is None:
            return False, (
                f"cannot check the calibration loaded from {published.source}: it carries no uncertainty "
                f"to test against; call {calibrate} to publish one that does"
            )
        views = self._session.observations().views
        try:
            deployed = DeployedCalibration.from_result(published.solve.result)
            result = check_views(
                deployed,
                views,
                alpha=self._config.check.alpha,
                min_views=self._config.check.min_views,
                noise_tolerance=self._config.check.noise_tolerance,
            )
        except CalibrationError as exc:
            return False, f"check failed: {exc}; the views are kept"
        self._diagnostics.check(result)
        return bool(result.consistent), result.message
