"""ROS parameter descriptors of the node's parameters, and how a wrong override is named.

Every parameter the node declares gets a descriptor (type, description,
read-only, range), as ros2/examples declare theirs, so ``ros2 param describe``
documents it and rclpy refuses a wrongly typed or out-of-range value itself.
The parameters are defined once, in :func:`camcal_ros.core.config.parameter_table`
(defaults, descriptions, ranges, choices), so that config/camcal.yaml, the
README and the offline CLI know them too. What a descriptor cannot say
(choices, typos, rules across parameters) the node and the core check, and
name in one ConfigurationError.
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

__all__ = [
    "TYPE_NAMES",
    "coerce_override",
    "parameter_descriptor",
    "parameter_type",
]


def parameter_type(value: Any) -> int:
    """The ``ParameterType`` of a default value (a list is a string array)."""
    if isinstance(value, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(value, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(value, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(value, (list, tuple)):
        return ParameterType.PARAMETER_STRING_ARRAY
    raise TypeError(f"no ROS parameter type for {value!r}")  # programming error


def parameter_descriptor(
    name: str, default: Any, description: str, read_only: bool, value_range: tuple | None
) -> ParameterDescriptor:
    """The descriptor of parameter ``name``, typed by ``default``; ``value_range`` is ``(low, high)`` or None."""
    kind = parameter_type(default)
    descriptor = ParameterDescriptor(name=name, type=kind, description=description, read_only=read_only)
    if value_range is not None:
        low, high = value_range
        if kind == ParameterType.PARAMETER_INTEGER:
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
            ]
    return descriptor


#: How a parameter type is named in "must be ..., got ...".
TYPE_NAMES = {
    ParameterType.PARAMETER_BOOL: "a boolean",
    ParameterType.PARAMETER_INTEGER: "an integer",
    ParameterType.PARAMETER_DOUBLE: "a number",
    ParameterType.PARAMETER_STRING: "a string",
    ParameterType.PARAMETER_STRING_ARRAY: "a list of strings",
}


def coerce_override(kind: int, value: Any) -> Any:
    """An override of the wrong but harmless type, converted as the offline CLI takes it; else None.

    ``3`` for a double; for a list of strings: an empty list of any type, and
    "not set" (what rcl makes of ``fix: []`` in a params file), as ``[]``, and a
    string as its comma- or space-separated items (``"skew, k3"``).
    """
    if kind == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == ParameterType.PARAMETER_STRING_ARRAY:
        if value is None:
            return []
        if isinstance(value, str):
            return [item for item in value.replace(",", " ").split() if item]
        if isinstance(value, (list, tuple)) and len(value) == 0:
            return []  # "fix: []" from the command line: an empty byte/integer array
    return None
