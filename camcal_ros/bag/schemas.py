"""ROS 2 message definitions as rosbag2 stores them in an MCAP ``Schema`` record.

rosbag2 (``rosbag2_cpp::LocalMessageDefinitionSource::get_full_text``) writes the
schema of a topic's type in the ``ros2msg`` encoding: the ``.msg`` text of the
type itself, then for every type it depends on, depth first, a separator line of
80 ``=``, a line ``MSG: <pkg>/<Type>`` and that type's ``.msg`` text. The rules,
reproduced here so that our recordings carry byte-identical schemas:

* a type's dependencies are the first tokens of its field lines that are not
  primitive types (``std_msgs/Header`` in ``std_msgs/Header header``); a bare
  name (``Pose``) is in the type's own package (``geometry_msgs/Pose``);
* they are visited in sorted (``std::set``) order, each type once per
  definition (the first visit wins), recursing into a dependency right after
  its own text;
* every appended block is preceded by ``"\\n"``, so a ``.msg`` file's own final
  newline leaves an empty line before the separator;
* the root keeps its full name (``sensor_msgs/msg/Image``) in the Schema record's
  ``name``; dependencies are named as the referring ``.msg`` spells them.

The ``.msg`` texts come from the ROS installation when one is found
(``AMENT_PREFIX_PATH``, else the ``share/`` folder beside an importable message
package), and otherwise from the copies shipped in ``msg_definitions/`` (taken
from ROS 2 Kilted; identical in Jazzy) so that recordings can be written and read
with pip packages alone.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import re
from pathlib import Path

from ..core.errors import ConfigurationError

__all__ = [
    "SCHEMA_ENCODING",
    "SEPARATOR",
    "message_definition",
    "msg_text",
    "normalize_type_name",
    "type_hash",
    "installed_msg_path",
]

#: MCAP schema encoding of the concatenated ``.msg`` texts.
SCHEMA_ENCODING = "ros2msg"
#: The line that separates dependent definitions (without its newline).
SEPARATOR = "=" * 80

_SHIPPED_DIR = Path(__file__).resolve().parent / "msg_definitions"

# rosbag2's MSG_FIELD_TYPE_REGEX: the first token of a line, optionally followed by
# an array suffix, then whitespace. Comment lines start with '#' and never match.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8",
        "int16", "uint16", "int32", "uint32", "int64", "uint64", "string",
    }
)  # fmt: skip
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$")

#: RIHS01 type-description hashes (``topic_type_hash`` in rosbag2's channel
#: metadata), as the ROS 2 Kilted type support reports them. Used when the
#: installed ``share/<pkg>/msg/<Type>.json`` is not available. TFMessage's is the
#: hash of upstream tf2_msgs (same definition in Jazzy and Kilted).
_SHIPPED_TYPE_HASHES: dict[str, str] = {
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/CompressedImage": "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "sensor_msgs/msg/RegionOfInterest": "RIHS01_ad16bcba5f9131dcdba6fbded19f726f5440e3c513b4fb586dd3027eeed8abb1",
    "std_msgs/msg/Header": "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "builtin_interfaces/msg/Time": "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "geometry_msgs/msg/Pose": "RIHS01_d501954e9476cea2996984e812054b68026ae0bfae789d9a10b23daf35cc90fa",
    "geometry_msgs/msg/Point": "RIHS01_6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
    "geometry_msgs/msg/Quaternion": "RIHS01_8a765f66778c8ff7c8ab94afcc590a2ed5325a1d9a076ffff38fbce36f458684",
    "geometry_msgs/msg/TransformStamped": "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206",
    "geometry_msgs/msg/Transform": "RIHS01_beb83fbe698636351461f6f35d1abb20010c43d55374d81bd041f1ba2581fddc",
    "geometry_msgs/msg/Vector3": "RIHS01_cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}

_SOURCES = ("auto", "installed", "shipped")


def normalize_type_name(type_name: str) -> str:
    """``"sensor_msgs/Image"`` or ``"sensor_msgs/msg/Image"`` -> ``"sensor_msgs/msg/Image"``.

    Raises
    ------
    ConfigurationError
        If the name is not ``pkg/Type`` or ``pkg/msg/Type``.
    """
    package, name = _split_type_name(type_name)
    return f"{package}/msg/{name}"


def _split_type_name(type_name: str) -> tuple[str, str]:
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ConfigurationError(f"message type {type_name!r} is not of the form 'pkg/msg/Type' or 'pkg/Type'")
    return match.group(1), match.group(2)


def _share_dirs(package: str) -> list[Path]:
    """Candidate ``share/<package>`` folders of a ROS installation, most specific first."""
    dirs = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share" / package)
    # Without AMENT_PREFIX_PATH: the message package's Python module lives in
    # <prefix>/lib/pythonX.Y/site-packages/<package> (or local/lib/... on Debian
    # layouts); its share folder is a few levels up. find_spec does not import it.
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        module_dir = Path(next(iter(spec.submodule_search_locations)))
        for parent in list(module_dir.parents)[:6]:
            dirs.append(parent / "share" / package)
    return dirs


@functools.cache
def installed_msg_path(type_name: str) -> Path | None:
    """Path of the installed ``share/<pkg>/msg/<Type>.msg``, or None if ROS has none."""
    package, name = _split_type_name(type_name)
    for share in _share_dirs(package):
        candidate = share / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def _shipped_msg_path(type_name: str) -> Path:
    package, name = _split_type_name(type_name)
    return _SHIPPED_DIR / package / "msg" / f"{name}.msg"


def msg_text(type_name: str, source: str = "auto") -> str:
    """The ``.msg`` text of one type, exactly as in its file.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` or ``pkg/Type``.
    source : {"auto", "installed", "shipped"}
        ``"auto"`` prefers the ROS installation and falls back to the shipped copy.

    Raises
    ------
    ConfigurationError
        If no definition is available from the requested source.
    """
    if source not in _SOURCES:
        raise ConfigurationError(f"source must be one of {_SOURCES}, got {source!r}")
    path = installed_msg_path(type_name) if source in ("auto", "installed") else None
    if path is None and source in ("auto", "shipped"):
        shipped = _shipped_msg_path(type_name)
        path = shipped if shipped.is_file() else None
    if path is None:
        where = {"installed": "in the ROS installation", "shipped": "among camcal_ros's shipped definitions"}
        raise ConfigurationError(
            f"no .msg definition for {type_name} "
            f"{where.get(source, 'in the ROS installation or among the shipped definitions')}; "
            "source the ROS workspace that provides it (AMENT_PREFIX_PATH)"
        )
    # newline="" keeps the bytes as they are: the schema must match rosbag2's exactly.
    with open(path, encoding="utf-8", newline="") as stream:
        return stream.read()


def _dependencies(text: str, package: str) -> list[str]:
    """rosbag2's ``parse_msg_dependencies``: non-primitive field types, sorted, unique."""
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVE_TYPES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)  # std::set<std::string> order (byte-wise for ASCII)


@functools.cache
def message_definition(type_name: str, source: str = "auto") -> str:
    """The full ``ros2msg`` schema text rosbag2 writes for ``type_name``.

    Parameters
    ----------
    type_name : str
        Root type, ``pkg/msg/Type`` (``pkg/Type`` accepted).
    source : {"auto", "installed", "shipped"}
        Where the ``.msg`` texts come from (see :func:`msg_text`).

    Returns
    -------
    str
        E.g. 2232 characters for ``sensor_msgs/msg/Image``.
    """
    seen: set[str] = set()  # shared by the whole walk: each dependency appears once

    def append_recursive(name: str, depth: int) -> str:
        if depth <= 0:
            raise ConfigurationError(f"message definition of {type_name} nests too deeply")
        package, _ = _split_type_name(name)
        text = msg_text(name, source)
        parts = [text]
        for dependency in _dependencies(text, package):
            if dependency in seen:
                continue
            seen.add(dependency)
            parts.append(f"\n{SEPARATOR}\nMSG: {dependency}\n")
            parts.append(append_recursive(dependency, depth - 1))
        return "".join(parts)

    return append_recursive(type_name, 50)


@functools.cache
def type_hash(type_name: str) -> str | None:
    """RIHS01 type hash of ``type_name`` (``"RIHS01_<sha256 hex>"``), or None if unknown.

    Read from the installed type description (``share/<pkg>/msg/<Type>.json``,
    what the ROS type support itself reports) when available, else from the
    shipped table.
    """
    full_name = normalize_type_name(type_name)
    path = installed_msg_path(full_name)
    if path is not None and path.with_suffix(".json").is_file():
        try:
            with open(path.with_suffix(".json"), encoding="utf-8") as stream:
                hashes = json.load(stream).get("type_hashes", [])
            for entry in hashes:
                if entry.get("type_name") == full_name:
                    return str(entry["hash_string"])
        except (OSError, ValueError, KeyError, AttributeError):
            pass  # a damaged installation: fall back to the shipped value
    return _SHIPPED_TYPE_HASHES.get(full_name)
