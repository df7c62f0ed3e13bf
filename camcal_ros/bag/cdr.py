"""CDR encoding of plain-Python ROS 2 messages from their ``ros2msg`` schema text.

Our recordings are written without ROS: messages are nested ``dict`` values (see
:mod:`.messages`) and need the bytes ``rclpy.serialization.serialize_message``
would give. ``mcap_ros2`` has such an encoder, but only as a private module
(``mcap_ros2._dynamic``; its public ``Writer`` encodes, but registers its own
channels without the ``offered_qos_profiles`` metadata rosbag2 writes). This is
the small encoder we own instead. Decoding uses ``mcap_ros2``'s public
``DecoderFactory``.

The wire format is plain CDR, little endian, as Fast DDS writes it for ROS 2
(OMG DDS-XTypes 1.3, section 7.4.3 "XCDR1"; ROS 2 design article "Interface
definition"):

* a 4-byte encapsulation header ``00 01 00 00`` (CDR_LE), then the members in
  definition order;
* every primitive is aligned to its own size (1, 2, 4 or 8 bytes), counted from
  the end of the header;
* ``string``: ``uint32`` length including the terminating NUL, the UTF-8 bytes,
  the NUL; a sequence (``T[]``, ``T[<=N]``): ``uint32`` count, then the
  elements; a fixed array (``T[N]``): the N elements only;
* an empty message carries one ``uint8`` (ROS' ``structure_needs_at_least_one_member``).

``wstring`` is not supported (no message we write uses it).
"""

from __future__ import annotations

import functools
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..core.errors import ConfigurationError, InvalidInputError

__all__ = ["message_encoder"]

#: CDR_LE encapsulation (representation identifier 0x0001, options 0).
ENCAPSULATION_HEADER = b"\x00\x01\x00\x00"

# ROS type -> (struct format, size). char and byte are uint8 on the wire (rosidl).
_PRIMITIVES: dict[str, tuple[str, int]] = {
    "bool": ("?", 1),
    "byte": ("B", 1),
    "char": ("B", 1),
    "int8": ("b", 1),
    "uint8": ("B", 1),
    "int16": ("h", 2),
    "uint16": ("H", 2),
    "int32": ("i", 4),
    "uint32": ("I", 4),
    "int64": ("q", 8),
    "uint64": ("Q", 8),
    "float32": ("f", 4),
    "float64": ("d", 8),
}
_BYTE_TYPES = frozenset({"byte", "char", "uint8"})
# "float64[<=3]", "string<=10", "geometry_msgs/Pose[]", "uint8[16]"
_TYPE_TOKEN = re.compile(r"^([A-Za-z][A-Za-z0-9_/]*?)(?:<=(\d+))?(?:\[(<=)?(\d*)\])?$")
_SEPARATOR = re.compile(r"^={80}\s*$", re.MULTILINE)


@dataclass(frozen=True)
class _Field:
    name: str
    base: str  # primitive name, "string", or the "pkg/Type" of a nested message
    is_array: bool
    size: int | None  # fixed size, or upper bound of a bounded sequence
    bounded: bool  # True for T[<=N]: size is the upper bound
    string_bound: int | None
    default: Any


def _bare_name(type_name: str) -> str:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``pkg/Type``."""
    parts = type_name.strip().split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) >= 2 else type_name.strip()


def _scalar_default(base: str, text: str) -> Any:
    text = text.strip()
    if base == "string":
        return text[1:-1] if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"" else text
    if base == "bool":
        return text.lower() in ("true", "1")
    if base in ("float32", "float64"):
        return float(text)
    return int(text, 0)


def _strip_comment(line: str) -> str:
    """``line`` without its ``#`` comment (a ``#`` inside a quoted default stays)."""
    quote = ""
    for i, character in enumerate(line):
        if quote:
            quote = "" if character == quote else quote
        elif character in "'\"":
            quote = character
        elif character == "#":
            return line[:i]
    return line


def _parse_fields(text: str, package: str, type_name: str) -> list[_Field]:
    """Fields of one ``.msg`` block; constants (``TYPE NAME=value``) are not on the wire."""
    fields = []
    for raw_line in text.splitlines():
        line = _strip_comment(raw_line).strip()
        if not line:
            continue
        token, _, rest = line.partition(" ")
        rest = rest.strip()
        if not rest:
            raise ConfigurationError(f"definition of {type_name}: cannot read the line {raw_line!r}")
        if "=" in rest:
            continue  # a constant (TYPE NAME=value): not on the wire
        match = _TYPE_TOKEN.match(token)
        if match is None:
            raise ConfigurationError(f"definition of {type_name}: unknown field type {token!r}")
        base, string_bound, bounded, size = match.groups()
        if base == "wstring":
            raise ConfigurationError(f"definition of {type_name}: wstring fields are not supported")
        if base == "Header" and package != "std_msgs":
            base = "std_msgs/Header"  # ROS 1 spelling kept by some definitions
        if base not in _PRIMITIVES and base != "string":
            base = _bare_name(base if "/" in base else f"{package}/{base}")
        pieces = rest.split(None, 1)
        default = None
        if len(pieces) == 2 and "[" not in token and (base in _PRIMITIVES or base == "string"):
            default = _scalar_default(base, pieces[1])
        fields.append(
            _Field(
                name=pieces[0],
                base=base,
                is_array=match.group(0).endswith("]"),
                size=int(size) if size else None,
                bounded=bool(bounded),
                string_bound=int(string_bound) if string_bound else None,
                default=default,
            )
        )
    return fields


def _parse_definition(type_name: str, definition: str) -> dict[str, list[_Field]]:
    """``{"pkg/Type": fields}`` of the root and every ``MSG:`` block of a full definition."""
    root = _bare_name(type_name)
    blocks = _SEPARATOR.split(definition)
    types: dict[str, list[_Field]] = {}
    for index, block in enumerate(blocks):
        if index == 0:
            name, text = root, block
        else:
            header, _, text = block.lstrip("\n").partition("\n")
            if not header.startswith("MSG:"):
                raise ConfigurationError(
                    f"definition of {type_name}: block {index} does not start with 'MSG: pkg/Type'"
                )
            name = _bare_name(header[4:])
        types[name] = _parse_fields(text, name.split("/")[0], type_name)
    return types


class _Buffer:
    """Bytes being written; alignment is counted after the encapsulation header."""

    def __init__(self) -> None:
        self.data = bytearray(ENCAPSULATION_HEADER)

    def align(self, size: int) -> None:
        padding = -(len(self.data) - 4) % size
        if padding:
            self.data += b"\x00" * padding

    def pack(self, fmt: str, size: int, *values: Any) -> None:
        self.align(size)
        self.data += struct.pack("<" + fmt, *values)


def _value(message: Any, name: str) -> Any:
    if isinstance(message, dict):
        return message.get(name)
    return getattr(message, name, None)


def _zero(base: str) -> Any:
    return "" if base == "string" else False if base == "bool" else 0.0 if base.startswith("float") else 0


def _encode_string(buffer: _Buffer, value: Any, field: _Field, where: str) -> None:
    if not isinstance(value, str):
        raise InvalidInputError(f"{where} must be a string, got {type(value).__name__}")
    encoded = value.encode("utf-8")
    if field.string_bound is not None and len(encoded) > field.string_bound:
        raise InvalidInputError(f"{where} is longer than its bound of {field.string_bound} bytes")
    buffer.pack("I", 4, len(encoded) + 1)
    buffer.data += encoded + b"\x00"


def _encode_primitive(buffer: _Buffer, base: str, value: Any, where: str) -> None:
    fmt, size = _PRIMITIVES[base]
    try:
        buffer.pack(fmt, size, value)
    except struct.error as exc:
        raise InvalidInputError(f"{where} = {value!r:.60} does not fit {base} ({exc})") from None


def _encode_primitive_array(buffer: _Buffer, base: str, values: Any, where: str) -> None:
    fmt, size = _PRIMITIVES[base]
    if base in _BYTE_TYPES and isinstance(values, (bytes, bytearray, memoryview)):
        buffer.data += bytes(values)
        return
    if hasattr(values, "tolist"):  # numpy arrays
        values = values.tolist()
    if values:
        buffer.align(size)
    try:
        buffer.data += struct.pack(f"<{len(values)}{fmt}", *values)
    except struct.error as exc:
        raise InvalidInputError(f"{where} holds a value that does not fit {base} ({exc})") from None


def _encode_fields(buffer: _Buffer, types: dict[str, list[_Field]], type_name: str, message: Any, where: str) -> None:
    fields = types.get(type_name)
    if fields is None:
        raise ConfigurationError(f"the definition has no 'MSG: {type_name}' block (needed by {where})")
    if not fields:
        buffer.pack("B", 1, 0)  # structure_needs_at_least_one_member
        return
    for field in fields:
        name = f"{where}.{field.name}"
        value = _value(message, field.name)
        if not field.is_array:
            if field.base == "string":
                _encode_string(
                    buffer, field.default if value is None and field.default is not None else value or "", field, name
                )
            elif field.base in _PRIMITIVES:
                if value is None:
                    value = field.default if field.default is not None else _zero(field.base)
                _encode_primitive(buffer, field.base, value, name)
            else:
                _encode_fields(buffer, types, field.base, {} if value is None else value, name)
            continue
        values = [] if value is None else value
        if isinstance(values, (str, dict)) or not hasattr(values, "__len__"):
            raise InvalidInputError(f"{name} must be a sequence, got {type(values).__name__}")
        count = len(values)
        if field.size is not None and not field.bounded:
            if value is None:
                values = [_zero(field.base) if field.base in _PRIMITIVES or field.base == "string" else {}] * field.size
            elif count != field.size:
                raise InvalidInputError(f"{name} must have exactly {field.size} elements, got {count}")
        else:
            if field.bounded and field.size is not None and count > field.size:
                raise InvalidInputError(f"{name} has {count} elements, more than its bound of {field.size}")
            buffer.pack("I", 4, count)
        if field.base in _PRIMITIVES:
            _encode_primitive_array(buffer, field.base, values, name)
        elif field.base == "string":
            for i, item in enumerate(values):
                _encode_string(buffer, item, field, f"{name}[{i}]")
        else:
            for i, item in enumerate(values):
                _encode_fields(buffer, types, field.base, item, f"{name}[{i}]")


@functools.lru_cache(maxsize=64)
def message_encoder(type_name: str, definition: str) -> Callable[[Any], bytes]:
    """A function that encodes one message of ``type_name`` to CDR bytes.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``), the root type of ``definition``.
    definition : str
        The full ``ros2msg`` text (see :func:`~camcal_ros.bag.schemas.message_definition`).

    Returns
    -------
    callable
        ``encode(message) -> bytes``; ``message`` is a dict (or any object with
        the field names as attributes). Missing fields take their default (the
        ``.msg`` default, else zero / empty); an array of the wrong fixed size, a
        sequence beyond its bound, or a value that does not fit its type raises
        :class:`~camcal_ros.core.errors.InvalidInputError` naming the field.

    Raises
    ------
    ConfigurationError
        If the definition cannot be read.
    """
    types = _parse_definition(type_name, definition)
    root = _bare_name(type_name)

    def encode(message: Any) -> bytes:
        buffer = _Buffer()
        _encode_fields(buffer, types, root, message, root.split("/")[-1])
        return bytes(buffer.data)

    return encode
