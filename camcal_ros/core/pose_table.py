"""Robot poses for a folder of images: a YAML, JSON or CSV table, image file name -> pose.

Hand-eye data is shared as images plus one robot pose per image
(industrial_calibration, easy_handeye exports, Tabb's datasets). This module
reads such a table for ``camcal calibrate-images DIR --poses FILE`` and
validates every row, naming the file and the row of each problem.

A pose is ``T_world_tracked`` (maps tracked-frame points into the world frame,
as ``geometry_msgs/Pose`` of the tracked frame in the world), given as

* seven numbers ``x y z qx qy qz qw`` (translation, then a unit quaternion in
  the order the table states; ``xyzw`` by default, ``wxyz`` for ``w x y z``),
* a 4x4 matrix (nested rows, or 16 numbers row-major), or
* in YAML/JSON, a mapping ``{position: {x, y, z}, orientation: {x, y, z, w}}``
  (geometry_msgs field names) or ``{translation: [x, y, z], rotation: [...]}``
  (rotation: a quaternion in the stated order, or a 3x3 matrix).

Units and quaternion order
--------------------------
Stated in the file (``units: mm``, ``quaternion_order: wxyz``; in CSV as
comment lines ``# units: mm``) or by the caller (``units=``,
``quaternion_order=``, the CLI's flags). Stated both ways, they must agree.
Stated nowhere: metres and ``xyzw`` (REP 103, geometry_msgs), and
:attr:`PoseTable.assumed` lists what was assumed, so the caller can say so.
(:mod:`camcal_ros.core.pose_checks` tests the poses against the images
whatever the table says.)

Layouts
-------
YAML / JSON::

    units: mm                 # m (default), cm, mm
    quaternion_order: wxyz    # xyzw (default), wxyz
    poses:                    # image file name -> pose; or a list of {image: ..., pose: ...}
      img_000.png: [412.0, -80.5, 633.1, 0.7071, 0.0, 0.7071, 0.0]
      img_001.png: {position: {x: ..., y: ..., z: ...}, orientation: {x: ..., y: ..., z: ..., w: ...}}

A bare mapping (no ``poses`` key) of image name -> pose works too.

CSV: a header row naming the image column (``image``, ``file``, ``filename``
or ``name``) and either ``x y z qx qy qz qw`` (``tx ty tz`` also accepted) or
``m00 m01 ... m33``; commas, semicolons or tabs; ``#`` comment lines may state
units and order.

Image names are matched by relative path, then by file name, then by file
name without extension (:meth:`PoseTable.pose_for`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FileFormatError
from .pose_validation import QUATERNION_NORM_TOLERANCE
from .transforms import quaternion_to_matrix

__all__ = ["PoseTable", "PoseTableError", "read_pose_table", "UNITS", "QUATERNION_ORDERS"]

#: Translation units and their size in metres.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: Quaternion orders a table may state.
QUATERNION_ORDERS = ("xyzw", "wxyz")
#: Largest ``|R^T R - I|`` accepted in a matrix row (float32-printed matrices pass).
ORTHONORMAL_TOLERANCE = 1e-4
#: Most row problems listed in one error.
MAX_LISTED = 10

_UNIT_ALIASES = {"m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
                 "cm": "cm", "centimeters": "cm", "centimetres": "cm",
                 "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm"}  # fmt: skip
_IMAGE_COLUMNS = ("image", "file", "filename", "file_name", "name", "image_name")
_QUATERNION_COLUMNS = (("x", "y", "z", "qx", "qy", "qz", "qw"), ("tx", "ty", "tz", "qx", "qy", "qz", "qw"))
_MATRIX_COLUMNS = tuple(f"m{r}{c}" for r in range(4) for c in range(4))


class PoseTableError(FileFormatError):
    """A pose table that cannot be used.

    Attributes
    ----------
    file : str
        The table's path.
    problems : tuple of str
        Every problem found, each naming its row ("row 7 (img_005.png): ...").
    """

    def __init__(self, file: str, problems: list[str]) -> None:
        self.file = str(file)
        self.problems = tuple(problems)
        listed = "; ".join(problems[:MAX_LISTED])
        more = f"; and {len(problems) - MAX_LISTED} more" if len(problems) > MAX_LISTED else ""
        super().__init__(f"pose table {self.file}: {listed}{more}")


@dataclass(frozen=True)
class PoseTable:
    """The poses of a table, validated.

    Attributes
    ----------
    file : str
    poses : dict of str -> ndarray (4, 4)
        Image name as written in the table -> ``T_world_tracked``, metres.
    units : str
        ``m``, ``cm`` or ``mm``: what the table's translations were in.
    quaternion_order : str
        ``xyzw`` or ``wxyz``.
    assumed : tuple of str
        ``"units"`` and/or ``"quaternion_order"`` when neither the file nor the
        caller stated them (defaults used).
    rows : dict of str -> str
        Image name -> where it is in the file ("row 7", "poses[3]",
        "poses.img_003.png"), for messages about single poses.
    """

    file: str
    poses: dict[str, np.ndarray]
    units: str = "m"
    quaternion_order: str = "xyzw"
    assumed: tuple[str, ...] = ()
    rows: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.poses)

    def pose_for(self, image_path) -> np.ndarray | None:
        """``T_world_tracked`` for an image: by relative path, file name, or stem; None if absent.

        Raises
        ------
        PoseTableError
            If the name is ambiguous (two table entries share its file name or stem).
        """
        text = str(image_path).replace("\\", "/")
        if text in self.poses:
            return self.poses[text]
        path = Path(text)
        for key in (lambda name: Path(name).name, lambda name: Path(name).stem):
            wanted = key(text)
            hits = [name for name in self.poses if key(name) == wanted]
            if len(hits) == 1:
                return self.poses[hits[0]]
            if len(hits) > 1:
                raise PoseTableError(
                    self.file,
                    [f"image {path.name} matches several entries ({', '.join(hits[:4])}): give relative paths"],
                )
        return None


def _unit(value: Any, where: str) -> str:
    unit = _UNIT_ALIASES.get(str(value).strip().lower())
    if unit is None:
        raise ValueError(f"{where}: units {value!r} unknown; use one of {', '.join(UNITS)}")
    return unit


def _order(value: Any, where: str) -> str:
    order = str(value).strip().lower().replace(" ", "").replace(",", "")
    if order not in QUATERNION_ORDERS:
        raise ValueError(f"{where}: quaternion_order {value!r} unknown; use xyzw (geometry_msgs) or wxyz")
    return order


def _settle(name: str, in_file: str | None, given: str | None, default: str, assumed: list[str]) -> str:
    if in_file is not None and given is not None and in_file != given:
        raise ValueError(f"the file states {name} {in_file} but {given} was asked for; remove one")
    if in_file is None and given is None:
        assumed.append(name)
        return default
    return in_file if in_file is not None else given  # type: ignore[return-value]


# --------------------------------------------------------------------------- one pose


def _numbers(values: Any, count: int) -> list[float] | None:
    try:
        flat = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        return None
    return [float(v) for v in flat] if flat.size == count else None


def _quaternion_pose(xyz: list[float], quaternion: list[float], order: str, unit: str) -> np.ndarray:
    if not all(math.isfinite(v) for v in xyz + quaternion):
        raise ValueError(f"has non-finite values {xyz + quaternion}")
    q = quaternion if order == "xyzw" else quaternion[1:] + quaternion[:1]
    norm = math.sqrt(sum(v * v for v in q))
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        shown = "qx qy qz qw" if order == "xyzw" else "qw qx qy qz"
        raise ValueError(
            f"quaternion ({shown}) = {quaternion} has norm {norm:.6g}, not 1; check the column order and that "
            f"these are quaternion values (quaternion_order: {order})"
        )
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(np.array(q) / norm)
    T[:3, 3] = np.array(xyz) * UNITS[unit]
    return T


def _matrix_pose(values: list[float], unit: str) -> np.ndarray:
    T = np.array(values, dtype=float).reshape(4, 4)
    if not np.all(np.isfinite(T)):
        raise ValueError("has non-finite values")
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-9:
        raise ValueError(f"4x4 matrix must end with the row [0, 0, 0, 1], got {T[3].tolist()} (transposed?)")
    R = T[:3, :3]
    error = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if error > ORTHONORMAL_TOLERANCE or np.linalg.det(R) <= 0:
        raise ValueError(
            f"the 3x3 rotation block is not a rotation (max |R^T R - I| = {error:.2g}, det {np.linalg.det(R):.3g}); "
            "print the matrices with more digits, or give x y z qx qy qz qw"
        )
    U, _, Vt = np.linalg.svd(R)
    T[:3, :3] = U @ Vt  # exactly orthonormal for the solver
    T[:3, 3] *= UNITS[unit]
    return T


def _pose(value: Any, order: str, unit: str) -> np.ndarray:
    """A pose from any accepted form; ValueError saying what is wrong."""
    if isinstance(value, Mapping):
        keys = {str(k).lower(): v for k, v in value.items()}
        if "matrix" in keys:
            return _pose(keys["matrix"], order, unit)
        if "position" in keys and "orientation" in keys:
            p, o = keys["position"], keys["orientation"]
            if not isinstance(p, Mapping) or not isinstance(o, Mapping):
                raise ValueError("position and orientation must be mappings {x, y, z} and {x, y, z, w}")
            try:
                xyz = [float(p[a]) for a in "xyz"]
                xyzw = [float(o[a]) for a in "xyzw"]
            except (KeyError, TypeError, ValueError):
                raise ValueError("position needs numbers x, y, z and orientation x, y, z, w") from None
            # geometry_msgs field names fix the order: reorder to the table's so one code path checks it
            return _quaternion_pose(xyz, xyzw if order == "xyzw" else xyzw[3:] + xyzw[:3], order, unit)
        if "translation" in keys and "rotation" in keys:
            translation = _numbers(keys["translation"], 3)
            if translation is None:
                raise ValueError("translation must be three numbers")
            xyz = translation
            rotation9 = _numbers(keys["rotation"], 9)
            if rotation9 is not None:
                return _matrix_pose(rotation9[:3] + xyz[:1] + rotation9[3:6] + xyz[1:2] + rotation9[6:] + xyz[2:]
                                    + [0.0, 0.0, 0.0, 1.0], unit)  # fmt: skip
            quaternion = _numbers(keys["rotation"], 4)
            if quaternion is None:
                raise ValueError("rotation must be a quaternion (4 numbers) or a 3x3 matrix")
            return _quaternion_pose(xyz, quaternion, order, unit)
        raise ValueError(
            f"a pose mapping needs position + orientation, translation + rotation, or matrix; got keys {sorted(keys)}"
        )
    seven = _numbers(value, 7)
    if seven is not None:
        return _quaternion_pose(seven[:3], seven[3:], order, unit)
    sixteen = _numbers(value, 16)
    if sixteen is not None:
        return _matrix_pose(sixteen, unit)
    shown = repr(value) if len(repr(value)) < 80 else repr(value)[:77] + "..."
    raise ValueError(f"a pose must be x y z qx qy qz qw (7 numbers) or a 4x4 matrix, got {shown}")


# --------------------------------------------------------------------------- files


def _entries_from_mapping(data: Any) -> tuple[list[tuple[str, Any, str]], Mapping]:
    """(entries (name, pose value, where), header mapping) of a parsed YAML/JSON document."""
    if isinstance(data, list):
        data = {"poses": data}
    if not isinstance(data, Mapping):
        raise ValueError(f"the top level must be a mapping (or a list of entries), got {type(data).__name__}")
    header = {k: v for k, v in data.items() if str(k).lower() in ("units", "unit", "quaternion_order", "poses")}
    poses = data.get("poses", None)
    if poses is None:
        poses = {k: v for k, v in data.items() if str(k).lower() not in ("units", "unit", "quaternion_order")}
    entries: list[tuple[str, Any, str]] = []
    if isinstance(poses, Mapping):
        for name, value in poses.items():
            entries.append((str(name), value, f"poses.{name}"))
    elif isinstance(poses, list):
        for k, item in enumerate(poses):
            where = f"poses[{k}]"
            if not isinstance(item, Mapping):
                entries.append(("", item, where))
                continue
            keys = {str(key).lower(): key for key in item}
            name_key = next((keys[c] for c in _IMAGE_COLUMNS if c in keys), None)
            name = str(item[name_key]) if name_key is not None else ""
            pose = item.get(keys["pose"]) if "pose" in keys else {k2: v for k2, v in item.items() if k2 != name_key}
            entries.append((name, pose, where))
    else:
        raise ValueError(f"'poses' must be a mapping of image name -> pose or a list, got {type(poses).__name__}")
    return entries, header


def _entries_from_csv(text: str) -> tuple[list[tuple[str, Any, str]], Mapping]:
    header: dict[str, str] = {}
    lines = text.splitlines()
    data_lines = []
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if stripped.startswith("#"):
            body = stripped.lstrip("#").strip()
            if ":" in body:
                key, value = (part.strip() for part in body.split(":", 1))
                if key.lower() in ("units", "unit", "quaternion_order"):
                    header[key.lower()] = value
            continue
        if stripped:
            data_lines.append((number, line))
    if not data_lines:
        raise ValueError("has no header row and no poses")
    sample = data_lines[0][1]
    delimiter = max((",", ";", "\t"), key=sample.count) if any(d in sample for d in ",;\t") else None
    rows = list(csv.reader(io.StringIO("\n".join(line for _, line in data_lines)), delimiter=delimiter or ","))
    if delimiter is None:
        rows = [line.split() for _, line in data_lines]
    columns = [c.strip().lower() for c in rows[0]]
    image_column = next((columns.index(c) for c in _IMAGE_COLUMNS if c in columns), None)
    if image_column is None:
        raise ValueError(
            f"row {data_lines[0][0]}: the header must name the image column ({', '.join(_IMAGE_COLUMNS[:4])}); "
            f"got {rows[0]}"
        )
    layout = None
    for names in (*_QUATERNION_COLUMNS, _MATRIX_COLUMNS):
        if all(n in columns for n in names):
            layout = [columns.index(n) for n in names]
            break
    if layout is None:
        raise ValueError(
            f"row {data_lines[0][0]}: the header needs columns x y z qx qy qz qw (in any order; the quaternion "
            f"order is then fixed by the names) or m00 ... m33; got {rows[0]}"
        )
    entries: list[tuple[str, Any, str]] = []
    named_quaternion = len(layout) == 7
    for (number, _), row in zip(data_lines[1:], rows[1:]):
        where = f"row {number}"
        if len(row) != len(columns):
            image = row[image_column].strip() if image_column < len(row) else ""
            entries.append((image, _RowError(f"has {len(row)} fields, the header has {len(columns)}"), where))
            continue
        try:
            values = [float(row[i]) for i in layout]
        except ValueError:
            entries.append((row[image_column].strip(), _RowError("has a field that is not a number"), where))
            continue
        entries.append((row[image_column].strip(), _NamedColumns(values) if named_quaternion else values, where))
    return entries, header


class _RowError:
    """A row already known to be bad (CSV parsing), carried to the per-row report."""

    def __init__(self, message: str) -> None:
        self.message = message


class _NamedColumns(list):
    """x y z qx qy qz qw read by column *name*: the order is known whatever the table states."""


def read_pose_table(path, *, units: str | None = None, quaternion_order: str | None = None) -> PoseTable:
    """Read and validate a pose table.

    Parameters
    ----------
    path : str or Path
        ``.yaml``/``.yml``, ``.json`` or ``.csv``/``.txt``.
    units : {"m", "cm", "mm"}, optional
        Translation unit if the file does not state it (must agree if it does).
    quaternion_order : {"xyzw", "wxyz"}, optional
        Quaternion order of 7-number poses, likewise.

    Returns
    -------
    PoseTable

    Raises
    ------
    PoseTableError
        Unreadable file, unknown layout, or bad rows: every problem found,
        each naming its row, in one error.
    """
    path = Path(path)
    name = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise PoseTableError(name, [f"cannot be read ({exc.strerror or exc})"]) from None
    except UnicodeDecodeError:
        raise PoseTableError(name, ["is not a text file (UTF-8)"]) from None
    suffix = path.suffix.lower()
    try:
        if suffix in (".csv", ".txt"):
            entries, header = _entries_from_csv(text)
        elif suffix in (".yaml", ".yml", ".json"):
            if suffix == ".json":
                data = json.loads(text)
            else:
                import yaml

                data = yaml.safe_load(text)
            entries, header = _entries_from_mapping(data)
        else:
            raise ValueError(f"has an unknown extension {path.suffix!r}: use .yaml, .json or .csv")
        lowered = {str(k).lower(): v for k, v in header.items()}
        file_unit = lowered.get("units", lowered.get("unit"))
        file_order = lowered.get("quaternion_order")
        assumed: list[str] = []
        unit = _settle(
            "units",
            _unit(file_unit, "the file") if file_unit is not None else None,
            _unit(units, "the units argument") if units is not None else None,
            "m",
            assumed,
        )
        order = _settle(
            "quaternion_order",
            _order(file_order, "the file") if file_order is not None else None,
            _order(quaternion_order, "the quaternion_order argument") if quaternion_order is not None else None,
            "xyzw",
            assumed,
        )
        if "quaternion_order" in assumed and any(isinstance(v, _NamedColumns) for _, v, _ in entries):
            assumed.remove("quaternion_order")  # CSV columns named qx qy qz qw state the order themselves
    except (ValueError, json.JSONDecodeError) as exc:
        raise PoseTableError(name, [str(exc)]) from None
    except Exception as exc:  # yaml.YAMLError: PyYAML is imported lazily
        if type(exc).__module__.startswith("yaml"):
            raise PoseTableError(name, [f"is not valid YAML ({str(exc).splitlines()[0]})"]) from None
        raise
    poses: dict[str, np.ndarray] = {}
    rows: dict[str, str] = {}
    problems = []
    for image, value, where in entries:
        label = f"{where} ({image})" if image else where
        if isinstance(value, _RowError):
            problems.append(f"{label}: {value.message}")
            continue
        if not image:
            problems.append(f"{where}: no image file name")
            continue
        if image in poses:
            problems.append(f"{label}: image {image} already has a pose ({rows[image]})")
            continue
        try:
            if isinstance(value, _NamedColumns):
                # columns named qx qy qz qw: read in that order, then checked as xyzw
                if "quaternion_order" not in assumed and order != "xyzw":
                    raise ValueError(
                        "the columns are named qx qy qz qw but quaternion_order says wxyz; rename the columns "
                        "or drop the order"
                    )
                T = _quaternion_pose(list(value[:3]), list(value[3:]), "xyzw", unit)
            else:
                T = _pose(value, order, unit)
        except ValueError as exc:
            problems.append(f"{label}: {exc}")
            continue
        poses[image] = T
        rows[image] = where
    if not poses and not problems:
        problems.append("holds no poses")
    if problems:
        raise PoseTableError(name, problems)
    return PoseTable(name, poses, unit, order, tuple(assumed), rows)
