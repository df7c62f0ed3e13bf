"""The node's parameters: declared with descriptors, validated at once, named when wrong.

Every parameter is declared with a descriptor (type, description, read-only,
range) from the one table in :mod:`camcal_ros.core.config`, so ``ros2 param
describe`` documents it and rclpy refuses a wrongly typed or out-of-range
value itself. What a descriptor cannot say (choices, typos, rules across
parameters) is checked here and by the core, and every problem is named in
one :class:`~camcal_ros.core.errors.ConfigurationError` before anything is
subscribed.

A harmlessly wrong type is taken as meant: an integer for a number
(``commit_timeout_s: 3``), an empty list for a list (``fix: []``, which a
params file delivers as "not set"), a comma- or space-separated string for a
list of strings (``fix: "skew, k3"``), as the offline CLI takes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.config import NODE_PARAMETERS, SessionConfig, parameter_table
from ..core.errors import ConfigurationError
from .parameter_descriptors import TYPE_NAMES, coerce_override
from .parameter_descriptors import parameter_descriptor as make_descriptor
from .parameter_sources import ParameterSources

__all__ = ["NodeOptions", "declare_parameters"]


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
    image_topics: tuple[str, ...] = ()
    camera_names: tuple[str, ...] = ()
    set_camera_info_services: tuple[str, ...] = ()
    journal: bool = True
    publish_tf: bool = True
    tf_child_frame: str = ""


def _given_value(node: Node, name: str) -> Any:
    """The override rclpy refused for ``name`` (wrong type), read through a dynamically typed declaration."""
    probe = ParameterDescriptor(name=name, dynamic_typing=True)
    try:
        value = node.declare_parameter(name, None, probe).value
    finally:
        if node.has_parameter(name):
            node.undeclare_parameter(name)
    return value


def declare_parameters(node: Node, sources: ParameterSources) -> tuple[SessionConfig, NodeOptions]:
    """Declare every parameter of ``node`` with a descriptor; validate all of them at once.

    Parameters
    ----------
    node : rclpy.node.Node
    sources : ParameterSources
        What the node was given (to name typos: overrides of undeclared names).

    Raises
    ------
    ConfigurationError
        Listing every problem, one per line.
    """
    problems: list[str] = []
    session_defaults = SessionConfig().to_flat_params()
    values: dict[str, Any] = {}

    def declare(name: str, default: Any, descriptor: ParameterDescriptor) -> None:
        coerced: Any
        if isinstance(default, (list, tuple)) and sources.values.get(name) == []:
            coerced = []  # "fix: []" in a params file: rcl delivers an empty list as "not set"
        else:
            try:
                # an empty list default would be typed a byte array: declare it a string array
                typed = Parameter.Type.STRING_ARRAY if isinstance(default, (list, tuple)) and not default else default
                value = node.declare_parameter(name, typed, descriptor).value
                values[name] = tuple(value or ()) if isinstance(default, (list, tuple)) and not default else value
                return
            except InvalidParameterTypeException:
                given = _given_value(node, name)
                coerced = coerce_override(descriptor.type, given)
                if coerced is None:
                    problems.append(f"{name}: must be {TYPE_NAMES[descriptor.type]}, got {given!r}")
                    coerced = default
            except InvalidParameterValueException:
                given = sources.values.get(name)
                low_high = descriptor.integer_range or descriptor.floating_point_range
                bounds = f" [{low_high[0].from_value}, {low_high[0].to_value}]" if low_high else ""
                problems.append(f"{name}: {given!r} is out of range{bounds}")
                coerced = default
        try:
            values[name] = node.declare_parameter(name, coerced, descriptor, ignore_override=True).value
        except (InvalidParameterTypeException, InvalidParameterValueException):
            values[name] = default  # the override was reported; keep the default to go on checking

    # One table (core.config.parameter_table): the session's parameters are all read-only
    # (the session is built once from them), the node's say so themselves.
    for row in parameter_table():
        description = row.description or "see config/camcal.yaml"
        declare(
            row.name, row.default, make_descriptor(row.name, row.default, description, row.read_only, row.value_range)
        )
        if row.choices and values[row.name] not in row.choices:
            problems.append(f"{row.name}: {values[row.name]!r} is not one of {', '.join(row.choices)}")

    # Undeclared overrides are typos rclpy would ignore silently: hand them to
    # the core's check, which names them and suggests the closest parameter.
    session_params = {k: v for k, v in values.items() if k in session_defaults}
    for name, value in sources.values.items():
        if name not in values:
            session_params[name] = value
    try:
        config = SessionConfig.from_params(session_params)
    except ConfigurationError as exc:
        problems.extend(problem_lines(str(exc)))
        config = None
    if problems or config is None:
        raise ConfigurationError(
            f"node '{node.get_name()}': {len(problems)} configuration problem"
            f"{'s' if len(problems) > 1 else ''}:\n  - " + "\n  - ".join(problems)
        )
    options = NodeOptions(**{name: values[name] for name in NODE_PARAMETERS})
    return config, options


def problem_lines(message: str) -> list[str]:
    """The bullet lines of a core ConfigurationError (or the message itself)."""
    lines = [line.strip()[2:] for line in message.splitlines() if line.strip().startswith("- ")]
    return lines or [message]
