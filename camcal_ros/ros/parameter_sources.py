"""Where the node's parameter values come from, read from public inputs only.

rclpy resolves ``--ros-args -p NAME:=VALUE``, ``--params-file FILE`` and the
``parameter_overrides`` argument of ``Node`` into overrides it keeps privately
(``Node._parameter_overrides``, no public accessor), and applies one only when
a parameter of that name is declared. The node needs what rclpy ignores: an
override of a name it never declares is a typo (``target.col``), which rclpy
would drop silently. Declaring every override (``automatically_declare_
parameters_from_overrides``) is no way round: rclpy then fails the node's
construction on an empty list (``fix: []`` arrives as PARAMETER_NOT_SET), on
Jazzy and Kilted alike.

So this module reads the same sources rcl reads, from what the node is given
publicly: the ``parameter_overrides`` list and the command line (which
``main`` passes on). It also says what rcl does not: a params file none of
whose sections names this node (``camcal:`` after ``-r __node:=camcal_left``)
is applied to nothing. The values it returns are only used to name problems;
rclpy remains what applies the declared parameters.

Section matching follows rcl's params-file rules: ``/**`` is every node,
``/**/name`` and ``name`` (no namespace) a node of that name in any
namespace, ``/ns/name`` exactly, ``*`` one path element, ``**`` any number.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..core.config import flatten_params
from ..core.errors import ConfigurationError

__all__ = ["ParameterSources", "missing_params_files", "read_parameter_sources", "section_matches"]


@dataclass
class ParameterSources:
    """Parameter values given to one node, by name, and what could not be applied.

    Attributes
    ----------
    values : dict
        ``{dotted name: value}``: later sources win, as in rcl (params files in
        order, then ``-p``, then ``parameter_overrides``).
    unmatched_files : list of str
        Params files none of whose sections applies to this node, with their sections.
    """

    values: dict[str, Any] = field(default_factory=dict)
    unmatched_files: list[str] = field(default_factory=list)


def _section_regex(key: str) -> re.Pattern:
    """A params-file section name as a regex over a fully qualified node name."""
    key = key.strip()
    if not key.startswith("/"):
        key = "/**/" + key  # a bare name: any namespace (rcl)
    parts = []
    for token in key.strip("/").split("/"):
        if token == "**":
            parts.append("(?:/[^/]+)*")
        else:
            parts.append("/" + re.escape(token).replace(r"\*", "[^/]*"))
    return re.compile("^" + "".join(parts) + "$")


def section_matches(key: str, node_fqn: str) -> bool:
    """Whether params-file section ``key`` applies to the node ``node_fqn`` (``/ns/name``)."""
    return bool(_section_regex(str(key)).match(node_fqn))


def _read_params_file(path: Path, node_fqn: str, sources: ParameterSources) -> None:
    if not path.is_file():
        raise ConfigurationError(
            f"params file {path} does not exist (--params-file): check the path; "
            "the shipped one is config/camcal.yaml in the camcal_ros package"
        )
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError, ValueError) as exc:
        raise ConfigurationError(f"params file {path} is not readable YAML: {str(exc)[:300]}") from None
    if not isinstance(doc, dict):
        raise ConfigurationError(f"params file {path}: expected '/**: {{ros__parameters: ...}}' at the top level")
    matched = False
    # rcl applies the sections in file order; a later one wins
    for key, entry in doc.items():
        if not section_matches(str(key), node_fqn):
            continue
        matched = True
        params = entry.get("ros__parameters") if isinstance(entry, dict) else None
        if isinstance(params, dict):
            sources.values.update(flatten_params(params))
    if not matched:
        sections = ", ".join(f"'{k}'" for k in doc) or "none"
        sources.unmatched_files.append(
            f"params file {path} has no section for node {node_fqn} (sections: {sections}), so none of its "
            "parameters applies: key it '/**:' (every node) or by this node's name"
        )


def _ros_args(command_line: Sequence[str]) -> list[str]:
    """The tokens inside ``--ros-args ... [--]`` sections of a command line."""
    out: list[str] = []
    inside = False
    for token in command_line:
        if token == "--ros-args":
            inside = True
        elif token == "--" and inside:
            inside = False
        elif inside:
            out.append(token)
    return out


def missing_params_files(command_line: Sequence[str]) -> str:
    """What is wrong with the ``--params-file`` arguments of ``command_line`` ("" if they all exist)."""
    args = _ros_args(command_line)
    missing = [args[i + 1] for i, token in enumerate(args[:-1]) if token == "--params-file"]
    missing = [path for path in missing if not Path(path).is_file()]
    if not missing:
        return ""
    return (
        f"params file {', '.join(missing)} does not exist (--params-file): check the path; "
        "the shipped one is config/camcal.yaml in the camcal_ros package"
    )


def read_parameter_sources(
    node_fqn: str, command_line: Sequence[str] = (), overrides: Iterable[Any] = ()
) -> ParameterSources:
    """What values ``node_fqn`` is given: params files and ``-p`` of ``command_line``, then ``overrides``.

    Parameters
    ----------
    node_fqn : str
        The node's fully qualified name (``/ns/name``), after remapping.
    command_line : sequence of str
        ``sys.argv``-like; only its ``--ros-args`` sections are read.
    overrides : iterable of rclpy.parameter.Parameter
        The ``parameter_overrides`` passed to the node.

    Raises
    ------
    ConfigurationError
        A params file that does not exist or is not YAML (rcl's own error is a
        bare RCLError traceback).
    """
    sources = ParameterSources()
    args = _ros_args(command_line)
    files: list[Path] = []
    assignments: list[str] = []
    for i, token in enumerate(args):
        following = args[i + 1] if i + 1 < len(args) else None
        if token == "--params-file" and following is not None:
            files.append(Path(following))
        elif token in ("-p", "--param") and following is not None:
            assignments.append(following)
    for path in files:
        _read_params_file(path, node_fqn, sources)
    for assignment in assignments:
        name, sep, text = assignment.partition(":=")
        if not sep:
            continue
        if ":" in name:  # node:name:=value, only for that node
            target, _, name = name.rpartition(":")
            if not section_matches(target, node_fqn):
                continue
        try:
            sources.values[name] = yaml.safe_load(text)
        except yaml.YAMLError:
            sources.values[name] = text
    for parameter in overrides:
        sources.values[parameter.name] = parameter.value
    return sources
