"""``/diagnostics``: the verdict of every check and every calibration, as robot monitoring expects.

One ``diagnostic_msgs/DiagnosticStatus`` named ``camcal: <camera_name>`` per
message (issue 15's fixed name), in a ``DiagnosticArray`` on the absolute topic
``/diagnostics`` (where ``diagnostic_aggregator`` and ``rqt_robot_monitor``
listen). Levels:

* a check (:func:`check_status`): the drift check's own ``level`` (``OK``
  consistent, ``WARN`` cannot tell, ``ERROR`` drift) and every figure of
  :meth:`~camcal_ros.core.drift_check.DriftCheckResult.key_values`;
* a calibration (:func:`calibration_status`): ``OK`` when it passed every gate
  and is published, ``WARN`` when a gate rejected it (the previous calibration
  stays published), ``ERROR`` when the solver failed; key-values ``rms_px``,
  ``views``, ``fx`` ... ``cy`` and ``fx.std`` ... (``fx.std_cross_validation``
  where known) when there is a result.

Pure functions build the status (testable without DDS); :class:`DiagnosticsPublisher`
only stamps and sends it. It is called from service threads; rclpy publishers
are thread-safe, so it holds no lock.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

__all__ = ["DIAGNOSTICS_TOPIC", "DiagnosticsPublisher", "calibration_status", "check_status", "status_name"]

#: Absolute: every node of a robot reports on the one topic the aggregator reads.
DIAGNOSTICS_TOPIC = "/diagnostics"

_LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR}


def status_name(camera_name: str) -> str:
    """``camcal: <camera_name>``, the status's fixed name."""
    return f"camcal: {camera_name}"


def _status(camera_name: str, level: str, message: str, values: dict[str, str]) -> DiagnosticStatus:
    return DiagnosticStatus(
        level=_LEVELS[level],
        name=status_name(camera_name),
        message=message,
        hardware_id=camera_name,
        values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()],
    )


def check_status(camera_name: str, result: Any) -> DiagnosticStatus:
    """The status of a drift check (a :class:`~camcal_ros.core.drift_check.DriftCheckResult`)."""
    return _status(camera_name, result.level, result.message, {"event": "check", **result.key_values()})


def _figure(value: Any) -> str:
    return "" if value is None else f"{float(value):.6g}"


def calibration_status(camera_name: str, success: bool, message: str, result: Any = None) -> DiagnosticStatus:
    """The status of a calibration: ``result`` (a CalibrationResult) is None when the solver failed.

    ``success`` False with a result is a gate's rejection (``WARN``); without one, a failure (``ERROR``).
    """
    level = "OK" if success else ("WARN" if result is not None else "ERROR")
    values: dict[str, str] = {"event": "calibration", "published": str(bool(success)).lower()}
    if result is not None:
        views = len(result.views_used) if result.views_used else len(result.T_camera_target)
        values.update({"rms_px": _figure(result.rms_px), "views": str(views)})
        std_cv = result.std_cross_validation or {}
        for name in ("fx", "fy", "cx", "cy"):
            values[name] = _figure(getattr(result.intrinsics, name))
            values[f"{name}.std"] = _figure(result.std.get(name))
            if std_cv.get(name) is not None:
                values[f"{name}.std_cross_validation"] = _figure(std_cv[name])
    return _status(camera_name, level, message, values)


class DiagnosticsPublisher:
    """Publishes one status on ``/diagnostics``, stamped with the node's clock."""

    def __init__(self, node: Any, camera_name: str) -> None:
        self._node = node
        self._camera_name = camera_name
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)

    def check(self, result: Any) -> None:
        self._send(check_status(self._camera_name, result))

    def calibration(self, success: bool, message: str, result: Any = None) -> None:
        self._send(calibration_status(self._camera_name, success, message, result))

    def _send(self, status: DiagnosticStatus) -> None:
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(array)
