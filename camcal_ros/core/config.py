"""Session configuration: one frozen value built from the node's ROS parameters.

The defaults live here and only here; ``config/camcal.yaml`` mirrors
:meth:`SessionConfig.to_params` (a test checks they agree) and ``camcal synth``
writes recordings that fit them (topics, a 9x6 chessboard of 25 mm squares).

Parameters may come nested (as a YAML params file holds them) or dotted (as
``rclpy`` lists them: ``target.square_size``). :meth:`SessionConfig.from_params`
checks everything at once and raises one :class:`ConfigurationError` listing every
problem, so a user fixes the file in one go, before any image is collected.

Parameter reference (units in the names' docstrings below):

==========================  =====================================================
``image_topic``             sensor_msgs/Image topic
``pose_topic``              geometry_msgs/PoseStamped of the tracked target (known_pose)
``mode``                    ``known_pose`` (poses from motion capture) or ``planar``
``target.*``                pattern, cols, rows, square_size, marker_size, dictionary
``model``, ``fix``          distortion model and parameters held fixed
``pose_sync_tolerance_s``   max time from an image to each pose bracketing it
``gates.*``                 acceptance gates of a calibration result
``selection.*``             per-frame view acceptance
``output_dir``, ...         where files go and how the node behaves
==========================  =====================================================
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Union

from .errors import ConfigurationError, FileFormatError
from .intrinsics import DISTORTION_COEFFICIENTS, INTRINSIC_NAMES

#: Calibration target patterns (names as ROS' camera_calibration ``--pattern`` uses them).
PATTERNS: tuple[str, ...] = ("chessboard", "charuco", "circles", "acircles")

#: Calibration modes.
MODES: tuple[str, ...] = ("known_pose", "planar")

#: ROS-level parameters every node may carry; never an error, never used here.
_ROS_PARAMETERS: tuple[str, ...] = ("use_sim_time", "start_type_description_service")
_ROS_PARAMETER_PREFIXES: tuple[str, ...] = ("qos_overrides.",)


@dataclass(frozen=True)
class TargetConfig:
    """Calibration target.

    Attributes
    ----------
    pattern : str
        One of :data:`PATTERNS`.
    cols, rows : int
        Inner corners (chessboard), circles (circle grids) or squares (ChArUco)
        per row and per column.
    square_size : float
        Square side (circle spacing) in metres.
    marker_size : float
        ChArUco marker side in metres (ChArUco only).
    dictionary : str
        ChArUco ArUco dictionary, e.g. ``"DICT_5X5_100"`` (ChArUco only).
    """

    pattern: str = "chessboard"
    cols: int = 9
    rows: int = 6
    square_size: float = 0.025
    marker_size: float = 0.0
    dictionary: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The dict :func:`camcal_ros.core.targets.target_from_config` takes."""
        out: dict[str, Any] = {
            "pattern": self.pattern, "cols": self.cols, "rows": self.rows, "square_size": self.square_size,
        }
        if self.pattern == "charuco":
            out["marker_size"] = self.marker_size
            if self.dictionary:
                out["dictionary"] = self.dictionary
        return out


@dataclass(frozen=True)
class GateConfig:
    """A calibration is accepted only if it passes every gate.

    Attributes
    ----------
    max_rms_px : float
        Largest RMS reprojection error, pixels per 2-D point.
    max_rel_std_f : float
        Largest 1-sigma uncertainty of fx and fy relative to their values (0.01 = 1 %).
    min_coverage : float
        Smallest fraction of image grid cells that corners must have hit, 0..1.
    min_views : int
        Fewest accepted views.
    """

    max_rms_px: float = 1.0
    max_rel_std_f: float = 0.01
    min_coverage: float = 0.6
    min_views: int = 10


@dataclass(frozen=True)
class SelectionConfig:
    """Per-frame view acceptance (see :mod:`camcal_ros.core.selection`).

    Attributes
    ----------
    min_sharpness : float
        Frames whose ``Detection.sharpness`` (``1 / edge_width_px``, 1/px; an
        in-focus board gives 0.5-1) is below this are rejected as blurred; the
        default 0.2 rejects edges wider than 5 px. 0 disables the test.
    max_motion_px : float
        Reject a frame whose corners moved more than this (mean, pixels) since the
        previous detection, when that detection is at most ``motion_window_s`` older.
    motion_window_s : float
        Detections further apart than this are not compared for motion.
    min_view_difference : float
        Smallest L1 distance, in ROS camera_calibration's normalised
        ``(x, y, size, skew)`` view parameters, to every accepted view.
    min_pose_translation_m, min_pose_rotation_deg : float
        known_pose mode: a view whose target pose is within both of these of an
        accepted view's pose is a duplicate.
    min_points : int
        Fewest detected points a view must have (partial ChArUco detections).
    max_views : int
        Stop accepting views beyond this many (bounded memory and solve time).
    """

    min_sharpness: float = 0.2
    max_motion_px: float = 2.0
    motion_window_s: float = 0.5
    min_view_difference: float = 0.15
    min_pose_translation_m: float = 0.02
    min_pose_rotation_deg: float = 2.0
    min_points: int = 6
    max_views: int = 200


@dataclass(frozen=True)
class SessionConfig:
    """Everything a calibration session needs, validated.

    Attributes
    ----------
    image_topic, pose_topic : str
        Topics of the images and of the tracked target's pose.
    mode : str
        ``"known_pose"`` (target poses from motion capture; estimates intrinsics
        and ``T_camera_world``) or ``"planar"`` (Zhang; poses estimated per view).
    target : TargetConfig
    model : str
        Distortion model, a ``sensor_msgs/CameraInfo`` name.
    fix : tuple of str
        Parameters held at their initial value (``skew``, ``k3``, ...).
    pose_sync_tolerance_s : float
        An image gets a pose only if poses bracket its stamp and both are within
        this many seconds of it.
    pending_timeout_s : float
        How long an image waits for a pose that brackets it.
    no_pose_warning_s : float
        known_pose mode: after this long with images but no poses, status says so.
    gates : GateConfig
    selection : SelectionConfig
    output_dir : str
        Every file the session writes goes inside this directory (``~`` expanded).
    camera_name : str
        ``camera_name`` of the written YAML.
    queue_size : int
        Subscription depth of the node.
    optical_frame : str
        ``CameraInfo.header.frame_id``; empty: the image header's frame.
    world_frame : str
        Frame of the poses; empty: taken from the first pose's header.
    estimate_target_offset : bool
        known_pose mode: also estimate ``T_tracked_target`` (the board is not
        exactly where the tracked body's origin is).
    trust_poses : bool
        known_pose mode: treat the tracked poses as exact (True) or let the
        solver refine them (False).
    resume : bool
        Start from ``output_dir/observations.npz`` if it exists.
    """

    image_topic: str = "/camera/image_raw"
    pose_topic: str = "/target_pose"
    mode: str = "known_pose"
    target: TargetConfig = field(default_factory=TargetConfig)
    model: str = "plumb_bob"
    fix: tuple[str, ...] = ("skew",)
    pose_sync_tolerance_s: float = 0.05
    pending_timeout_s: float = 1.0
    no_pose_warning_s: float = 5.0
    gates: GateConfig = field(default_factory=GateConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    output_dir: str = "~/.ros/camcal"
    camera_name: str = "camera"
    queue_size: int = 5
    optical_frame: str = ""
    world_frame: str = ""
    estimate_target_offset: bool = False
    trust_poses: bool = True
    resume: bool = False

    @property
    def output_path(self) -> Path:
        """``output_dir`` with ``~`` expanded."""
        return Path(self.output_dir).expanduser()

    def validate(self) -> "SessionConfig":
        """Check a directly constructed config as :meth:`from_params` would; returns ``self``.

        Raises
        ------
        ConfigurationError
            Listing every problem found.
        """
        build_config(self.to_params())
        return self

    def to_params(self) -> dict[str, Any]:
        """Nested parameter dict (the ``ros__parameters`` of a params file)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if dataclasses.is_dataclass(value):
                out[f.name] = dataclasses.asdict(value)
            elif isinstance(value, tuple):
                out[f.name] = list(value)
            else:
                out[f.name] = value
        return out

    def to_flat_params(self) -> dict[str, Any]:
        """Dotted parameter names -> values (what a node declares)."""
        return flatten_params(self.to_params())

    @classmethod
    def from_params(cls, params: Mapping[str, Any], *, allow_unknown: Iterable[str] = ()) -> "SessionConfig":
        """Build and validate from nested or dotted parameters over the defaults.

        Parameters
        ----------
        params : mapping
            ``ros__parameters`` content; missing keys keep their defaults.
        allow_unknown : iterable of str
            Further dotted keys to ignore (a node's own parameters). ROS-level
            ones (``use_sim_time``, ``qos_overrides.*``) are always ignored.

        Raises
        ------
        ConfigurationError
            Listing every problem found.
        """
        return build_config(params, allow_unknown=allow_unknown)


# ----------------------------------------------------------------------------- schema

_SECTIONS: dict[str, type] = {"target": TargetConfig, "gates": GateConfig, "selection": SelectionConfig}


def _schema() -> dict[str, tuple[str, Any]]:
    """Dotted key -> (kind, default)."""
    schema: dict[str, tuple[str, Any]] = {}
    defaults = SessionConfig()
    for f in dataclasses.fields(SessionConfig):
        if f.name in _SECTIONS:
            section = getattr(defaults, f.name)
            for sf in dataclasses.fields(section):
                value = getattr(section, sf.name)
                schema[f"{f.name}.{sf.name}"] = (_kind(value), value)
        else:
            value = getattr(defaults, f.name)
            schema[f.name] = (_kind(value), value)
    return schema


def _kind(default: Any) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "float"
    if isinstance(default, str):
        return "str"
    if isinstance(default, tuple):
        return "str_list"
    raise TypeError(f"no parameter kind for {default!r}")  # programming error in the schema


def flatten_params(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"target": {"cols": 9}}`` -> ``{"target.cols": 9}``; dotted keys pass through."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, prefix=f"{name}."))
        else:
            flat[name] = value
    return flat


def _coerce(key: str, kind: str, value: Any, problems: list[str]) -> Any:
    """Convert a parameter value to its kind, or record why it cannot be."""
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        problems.append(f"{key}: must be true or false, got {value!r}")
    elif kind == "int":
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        if isinstance(value, numbers.Real) and not isinstance(value, bool) and float(value).is_integer():
            return int(value)
        problems.append(f"{key}: must be an integer, got {value!r}")
    elif kind == "float":
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            if math.isfinite(float(value)):
                return float(value)
            problems.append(f"{key}: must be finite, got {value!r}")
        else:
            problems.append(f"{key}: must be a number, got {value!r}")
    elif kind == "str":
        if isinstance(value, str):
            return value
        problems.append(f"{key}: must be a string, got {value!r}")
    elif kind == "str_list":
        # a list, or a comma-separated string (what a command line gives)
        if isinstance(value, str):
            return tuple(p.strip() for p in value.split(",") if p.strip())
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return tuple(v.strip() for v in value if v.strip())
        problems.append(f"{key}: must be a list of names or a comma-separated string, got {value!r}")
    return None


def _is_ros_parameter(key: str) -> bool:
    return key in _ROS_PARAMETERS or key.startswith(_ROS_PARAMETER_PREFIXES)


def build_config(params: Mapping[str, Any], *, allow_unknown: Iterable[str] = ()) -> SessionConfig:
    """See :meth:`SessionConfig.from_params`."""
    if not isinstance(params, Mapping):
        raise ConfigurationError(f"parameters must be a mapping, got {type(params).__name__}")
    schema = _schema()
    allowed_extra = set(allow_unknown)
    problems: list[str] = []
    values: dict[str, Any] = {key: default for key, (_kind_, default) in schema.items()}
    for key, value in flatten_params(params).items():
        if key not in schema:
            if not (_is_ros_parameter(key) or key in allowed_extra):
                close = difflib.get_close_matches(key, list(schema), n=1)
                hint = f"; did you mean {close[0]}?" if close else ""
                problems.append(f"{key}: unknown parameter{hint}")
            continue
        coerced = _coerce(key, schema[key][0], value, problems)
        if coerced is not None:
            values[key] = coerced
    problems.extend(_semantic_problems(values))
    if problems:
        raise ConfigurationError(
            f"{len(problems)} configuration problem{'s' if len(problems) > 1 else ''}:\n  - " + "\n  - ".join(problems)
        )
    sections = {
        name: cls(**{k.split(".", 1)[1]: v for k, v in values.items() if k.startswith(name + ".")})
        for name, cls in _SECTIONS.items()
    }
    top = {k: v for k, v in values.items() if "." not in k}
    return SessionConfig(**top, **sections)


#: ``fix`` entries beyond parameter names: the solver's groups plus "distortion" and "aspect".
_FIX_SPECIAL: tuple[str, ...] = ("distortion", "aspect")
#: Fixing these needs a known start value, which a session does not have.
_FIX_NEEDS_VALUE: tuple[str, ...] = ("fx", "fy", "focal")


def fixable_parameters(model: str) -> tuple[str, ...]:
    """Names ``fix`` may list for ``model``: the intrinsics, the model's coefficients,
    and the groups of :func:`camcal_ros.core.calibrate.calibrate_planar`."""
    from .calibrate import FIX_GROUPS

    names = INTRINSIC_NAMES + DISTORTION_COEFFICIENTS.get(model, ())
    groups = tuple(g for g, members in FIX_GROUPS.items() if set(members) <= set(names))
    return names + groups + _FIX_SPECIAL


def _semantic_problems(v: dict[str, Any]) -> list[str]:
    """Every problem with the (type-correct) values, in parameter order."""
    problems: list[str] = []

    def need(condition: bool, message: str) -> None:
        if not condition:
            problems.append(message)

    need(v["mode"] in MODES, f"mode: unknown mode {v['mode']!r}; use one of {', '.join(MODES)}")
    need(bool(v["image_topic"]), "image_topic: must not be empty")
    if v["mode"] == "known_pose":
        need(bool(v["pose_topic"]), "pose_topic: must not be empty in known_pose mode")

    pattern = v["target.pattern"]
    n_before = len(problems)
    need(pattern in PATTERNS, f"target.pattern: unknown pattern {pattern!r}; use one of {', '.join(PATTERNS)}")
    for key in ("target.cols", "target.rows"):
        need(v[key] >= 2, f"{key}: must be at least 2, got {v[key]}")
    square = v["target.square_size"]
    need(square > 0, f"target.square_size: must be positive (metres), got {square}")
    if pattern == "charuco":
        if not v["target.dictionary"]:
            problems.append("target.dictionary: ChArUco needs an ArUco dictionary, e.g. DICT_5X5_100")
        marker = v["target.marker_size"]
        if marker <= 0:
            problems.append(f"target.marker_size: ChArUco needs a positive marker size (metres), got {marker}")
    if len(problems) == n_before:
        # The target's own checks (minimum sizes, plausible metres, dictionary
        # known and large enough) have the last word; run them now, not at the first image.
        from .targets import target_from_config

        target = TargetConfig(**{k.split(".", 1)[1]: val for k, val in v.items() if k.startswith("target.")})
        try:
            target_from_config(target.to_dict())
        except ConfigurationError as exc:
            problems.append(f"target: {exc}")

    model = v["model"]
    if model not in DISTORTION_COEFFICIENTS:
        problems.append(f"model: unknown distortion model {model!r}; use one of {', '.join(DISTORTION_COEFFICIENTS)}")
    else:
        allowed = fixable_parameters(model)
        for name in v["fix"]:
            if name in _FIX_NEEDS_VALUE:
                problems.append(
                    f"fix: {name!r} needs a known value to hold, and a session starts from none; "
                    "remove it (or use 'aspect' to tie fy/fx)"
                )
            elif name not in allowed:
                hint = ""
                other = [m for m, names in DISTORTION_COEFFICIENTS.items() if name in names]
                if other:
                    hint = f" ({name} belongs to {', '.join(other)})"
                listed = " ".join(n for n in allowed if n not in _FIX_NEEDS_VALUE)
                problems.append(f"fix: {name!r} is not a parameter of model {model}{hint}; it has {listed}")

    for key in ("pose_sync_tolerance_s", "pending_timeout_s", "no_pose_warning_s"):
        need(v[key] > 0, f"{key}: must be positive (seconds), got {v[key]}")
    need(v["gates.max_rms_px"] > 0, f"gates.max_rms_px: must be positive, got {v['gates.max_rms_px']}")
    need(v["gates.max_rel_std_f"] > 0, f"gates.max_rel_std_f: must be positive, got {v['gates.max_rel_std_f']}")
    need(0.0 <= v["gates.min_coverage"] <= 1.0, f"gates.min_coverage: must be in [0, 1], got {v['gates.min_coverage']}")
    need(v["gates.min_views"] >= 1, f"gates.min_views: must be at least 1, got {v['gates.min_views']}")

    need(v["selection.min_sharpness"] >= 0, f"selection.min_sharpness: must be >= 0, got {v['selection.min_sharpness']}")
    need(v["selection.max_motion_px"] > 0, f"selection.max_motion_px: must be positive, got {v['selection.max_motion_px']}")
    need(v["selection.motion_window_s"] >= 0, f"selection.motion_window_s: must be >= 0, got {v['selection.motion_window_s']}")
    need(v["selection.min_view_difference"] >= 0,
         f"selection.min_view_difference: must be >= 0, got {v['selection.min_view_difference']}")
    need(v["selection.min_pose_translation_m"] >= 0,
         f"selection.min_pose_translation_m: must be >= 0, got {v['selection.min_pose_translation_m']}")
    need(v["selection.min_pose_rotation_deg"] >= 0,
         f"selection.min_pose_rotation_deg: must be >= 0, got {v['selection.min_pose_rotation_deg']}")
    need(v["selection.min_points"] >= 4, f"selection.min_points: must be at least 4 (a homography), got {v['selection.min_points']}")
    need(v["selection.max_views"] >= 1, f"selection.max_views: must be at least 1, got {v['selection.max_views']}")
    if v["selection.max_views"] >= 1 and v["gates.min_views"] > v["selection.max_views"]:
        problems.append(
            f"gates.min_views: {v['gates.min_views']} can never be reached with selection.max_views {v['selection.max_views']}"
        )

    need(bool(v["output_dir"]), "output_dir: must not be empty")
    need(bool(v["camera_name"]), "camera_name: must not be empty")
    need(v["queue_size"] >= 1, f"queue_size: must be at least 1, got {v['queue_size']}")
    if v["mode"] == "planar" and v["estimate_target_offset"]:
        problems.append("estimate_target_offset: only meaningful in known_pose mode; set it false or mode: known_pose")
    return problems


# ----------------------------------------------------------------------------- params files


def load_params_file(path: Union[str, Path], node_name: str = "camcal") -> dict[str, Any]:
    """The ``ros__parameters`` of ``node_name`` in a ROS 2 params file.

    Entries under ``/**`` (every node) are merged first, then those under
    ``node_name`` or ``/node_name`` (a node's own win).

    Raises
    ------
    FileFormatError
        If the file is not a params file or has no entry for the node.
    """
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise FileFormatError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise FileFormatError(f"{path}: expected '{node_name}: {{ros__parameters: ...}}' at the top level")
    merged: dict[str, Any] = {}
    found = False
    for key in ("/**", node_name, "/" + node_name.lstrip("/")):
        entry = doc.get(key)
        if entry is None:
            continue
        if not isinstance(entry, dict) or not isinstance(entry.get("ros__parameters"), dict):
            raise FileFormatError(f"{path}: '{key}' must hold a 'ros__parameters' mapping")
        found = True
        merged = _deep_merge(merged, entry["ros__parameters"])
    if not found:
        raise FileFormatError(
            f"{path}: no parameters for node '{node_name}' (top-level keys: {', '.join(map(str, doc))})"
        )
    return merged


def _deep_merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def load_config(
    path: Union[str, Path, None] = None,
    node_name: str = "camcal",
    overrides: Union[Mapping[str, Any], None] = None,
    *,
    allow_unknown: Iterable[str] = (),
) -> SessionConfig:
    """Defaults, then the params file (if given), then ``overrides`` (nested or dotted)."""
    params: dict[str, Any] = {}
    if path is not None:
        params = flatten_params(load_params_file(path, node_name))
    if overrides:
        params.update(flatten_params(overrides))
    return SessionConfig.from_params(params, allow_unknown=allow_unknown)


def format_params_file(config: SessionConfig, node_name: str = "camcal") -> str:
    """A ROS 2 params file holding every parameter of ``config``."""
    import yaml

    return yaml.safe_dump({node_name: {"ros__parameters": config.to_params()}}, sort_keys=False,
                          default_flow_style=False)
