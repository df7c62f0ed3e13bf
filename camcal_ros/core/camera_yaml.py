"""Camera calibration files in the ``camera_calibration_parsers`` YAML format.

This is the file ``camera_info_manager`` loads (``file:///path/camera.yaml``) and
ROS' ``camera_calibration`` writes::

    image_width: 640
    image_height: 480
    camera_name: narrow_stereo
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [fx', 0, cx', 0, 0, fy', cy', 0, 0, 0, 1, 0]}

Numbers are written with ``repr`` precision (17 significant digits where
needed), so writing and reading a calibration gives back identical floats.

For a monocular camera ``R`` is the identity and ``P = [K' | 0]``, where ``K'``
is the camera matrix of the *undistorted* (rectified) image, as
``image_proc``/``image_geometry`` expect:

* ``plumb_bob`` / ``rational_polynomial``: ``cv2.getOptimalNewCameraMatrix``
  with ``alpha`` (0 = only valid pixels, no black border; ROS' default);
* ``equidistant``: ``cv2.fisheye.estimateNewCameraMatrixForUndistortRectify``
  with ``balance = alpha``;
* ``none``: ``K' = K`` exactly (nothing to undistort); written as ``plumb_bob``
  with five zeros, which is what ROS tools expect for an undistorted camera.

A file without ``distortion_model`` (old tools) is read as ``plumb_bob``, as
``camera_calibration_parsers`` does; :func:`parse_camera_yaml_with_warnings`
says so, and names ``binning_*`` / ``roi`` values it ignores.
"""

from __future__ import annotations

import functools
import math
import re
import reprlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import CalibrationError, FileFormatError, InvalidInputError
from .fileio import atomic_write
from .intrinsics import DISTORTION_COEFFICIENTS, Distortion, Intrinsics

_NAME_CHARACTER = re.compile(r"[^A-Za-z0-9_]")

#: Longest rendering of a file's value in an error message (a hostile file can
#: hold megabytes in one value; the message must stay readable and cheap to build).
MAX_SHOWN_CHARS = 80
#: Deepest YAML nesting read. A camera file is 3 levels deep (camera_matrix.data[i]);
#: the cap keeps PyYAML's recursive composer far from Python's recursion limit.
MAX_YAML_DEPTH = 32
#: CameraInfo.width and .height are uint32.
_MAX_IMAGE_SIDE = 2**32 - 1


def sanitize_camera_name(name: str) -> str:
    """Make ``name`` acceptable to ``camera_info_manager``.

    ``camera_info_manager`` accepts only ASCII letters, digits and ``_`` and
    refuses an empty name. Every other character becomes ``_`` (so
    ``"/stereo/left"`` becomes ``"_stereo_left"``); an empty name becomes
    ``"camera"``.
    """
    cleaned = _NAME_CHARACTER.sub("_", str(name))
    return cleaned or "camera"


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=np.float64, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """What a ``sensor_msgs/CameraInfo`` carries for a calibrated camera.

    Attributes
    ----------
    image_size : tuple of int
        ``(width, height)`` in pixels.
    camera_name : str
        Stored sanitised (see :func:`sanitize_camera_name`).
    K : ndarray, shape (3, 3)
        Camera matrix of the raw (distorted) image, pixels.
    distortion : Distortion
        Lens distortion of the raw image.
    R : ndarray, shape (3, 3)
        Rectification rotation (identity for a monocular camera).
    P : ndarray, shape (3, 4)
        Projection matrix of the rectified image, ``[K' | 0]`` for a monocular camera.
    """

    image_size: tuple[int, int]
    camera_name: str
    K: np.ndarray
    distortion: Distortion
    R: np.ndarray
    P: np.ndarray

    def __post_init__(self) -> None:
        try:
            width, height = (int(v) for v in self.image_size)
        except (TypeError, ValueError):
            raise InvalidInputError(f"image_size must be (width, height), got {_shown(self.image_size)}") from None
        if width <= 0 or height <= 0:
            raise InvalidInputError(f"image_size must be positive, got {(width, height)}")
        if not isinstance(self.distortion, Distortion):
            raise InvalidInputError(f"distortion must be a Distortion, got {type(self.distortion).__name__}")
        object.__setattr__(self, "image_size", (width, height))
        object.__setattr__(self, "camera_name", sanitize_camera_name(self.camera_name))
        for name, shape in (("K", (3, 3)), ("R", (3, 3)), ("P", (3, 4))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape:
                raise InvalidInputError(f"{name} must have shape {shape}, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise InvalidInputError(f"{name} must be finite, got {value.tolist()}")
            object.__setattr__(self, name, _read_only(value))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraCalibration):
            return NotImplemented
        return (
            self.image_size == other.image_size
            and self.camera_name == other.camera_name
            and self.distortion == other.distortion
            and all(np.array_equal(getattr(self, n), getattr(other, n)) for n in ("K", "R", "P"))
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays

    @property
    def intrinsics(self) -> Intrinsics:
        """:class:`Intrinsics` of the raw image (from ``K``)."""
        return Intrinsics.from_K(self.K)

    @classmethod
    def from_intrinsics(
        cls,
        intrinsics: Intrinsics,
        distortion: Distortion,
        image_size: tuple[int, int],
        camera_name: str = "camera",
        alpha: float = 0.0,
    ) -> CameraCalibration:
        """A monocular calibration: ``R = I`` and ``P = [K' | 0]``.

        Parameters
        ----------
        intrinsics, distortion
            The raw image's camera model.
        image_size : tuple of int
            ``(width, height)`` in pixels.
        camera_name : str
            Sanitised with :func:`sanitize_camera_name`.
        alpha : float
            0 keeps only valid pixels in the rectified image (ROS' default),
            1 keeps every source pixel (black borders). For ``equidistant``
            it is the fisheye ``balance``.
        """
        K_new = new_camera_matrix(intrinsics, distortion, image_size, alpha=alpha)
        P = np.hstack([K_new, np.zeros((3, 1))])
        return cls(image_size, camera_name, intrinsics.K, distortion, np.eye(3), P)

    @classmethod
    def from_result(cls, result: Any, camera_name: str = "camera", alpha: float = 0.0) -> CameraCalibration:
        """From a :class:`~camcal_ros.core.result.CalibrationResult` (monocular)."""
        return cls.from_intrinsics(result.intrinsics, result.distortion, tuple(result.image_size), camera_name, alpha)


def new_camera_matrix(
    intrinsics: Intrinsics, distortion: Distortion, image_size: tuple[int, int], alpha: float = 0.0
) -> np.ndarray:
    """Camera matrix ``K'`` (3, 3) of the undistorted image, as ROS' camera_calibration computes it.

    ``alpha`` (0..1): 0 crops to valid pixels only, 1 keeps all source pixels.
    See the module docstring for the per-model choice.
    """
    import cv2  # local: YAML reading must not pay for cv2

    if not 0.0 <= float(alpha) <= 1.0:
        raise InvalidInputError(f"alpha must be in [0, 1], got {alpha}")
    K = intrinsics.K
    size = (int(image_size[0]), int(image_size[1]))
    if distortion.model == "none" or not np.any(distortion.as_array()):
        return K.copy()
    D = distortion.as_array()
    if distortion.model == "equidistant":
        K_new = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
            K, D.reshape(4, 1), size, np.eye(3), balance=float(alpha)
        )
    else:
        K_new, _roi = cv2.getOptimalNewCameraMatrix(K, D, size, float(alpha), size)
    K_new = np.asarray(K_new, dtype=np.float64)
    if not np.all(np.isfinite(K_new)) or K_new[0, 0] <= 0 or K_new[1, 1] <= 0:
        raise CalibrationError(
            "could not compute the rectified camera matrix: the distortion is too strong for the image "
            f"({distortion.model} {distortion.coefficients}); check the calibration"
        )
    return K_new


# ----------------------------------------------------------------------------- writing


def _format_float(value: float) -> str:
    """Shortest text that reads back as exactly ``value``, in a form YAML 1.1 resolves as a float.

    PyYAML's float pattern needs a ``.`` in the mantissa, so ``repr``'s
    ``1e-05`` is written ``1.0e-05`` (a plain ``1e-05`` would load as a string).
    """
    text = repr(float(value))
    if "e" in text:
        mantissa, exponent = text.split("e")
        if "." not in mantissa:
            mantissa += ".0"
        if exponent[0] not in "+-":
            exponent = "+" + exponent
        text = f"{mantissa}e{exponent}"
    return text


def _format_matrix(name: str, matrix: np.ndarray) -> str:
    rows, cols = matrix.shape
    data = ", ".join(_format_float(v) for v in matrix.ravel())
    return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]\n"


def _format_name(name: str) -> str:
    import yaml

    # A sanitised name can still look like a number or boolean to YAML ("123", "yes").
    return name if yaml.safe_load(name) == name else f"'{name}'"


def camera_info_distortion(distortion: Distortion) -> tuple[str, tuple[float, ...]]:
    """``(distortion_model, D)`` as a ``CameraInfo`` or camera YAML carries ``distortion``.

    ``none`` is not a model ROS knows: ``image_geometry`` and
    ``camera_calibration_parsers`` expect ``plumb_bob`` with five zeros for an
    undistorted camera, so that is what ``none`` becomes. Other models pass through.
    """
    if distortion.model == "none":
        return "plumb_bob", (0.0,) * len(DISTORTION_COEFFICIENTS["plumb_bob"])
    return distortion.model, tuple(float(c) for c in distortion.coefficients)


def format_camera_yaml(calib: CameraCalibration) -> str:
    """The YAML text of ``calib``, laid out as ``camera_calibration_parsers`` writes it.

    A distortion-free camera is written ``plumb_bob`` with zeros (see
    :func:`camera_info_distortion`); it reads back as that.
    """
    width, height = calib.image_size
    model, values = camera_info_distortion(calib.distortion)
    coefficients = np.asarray(values, dtype=np.float64).reshape(1, -1)
    return (
        f"image_width: {width}\n"
        f"image_height: {height}\n"
        f"camera_name: {_format_name(calib.camera_name)}\n"
        + _format_matrix("camera_matrix", calib.K)
        + f"distortion_model: {model}\n"
        + _format_matrix("distortion_coefficients", coefficients)
        + _format_matrix("rectification_matrix", calib.R)
        + _format_matrix("projection_matrix", calib.P)
    )


def write_camera_yaml(path: str | Path, calib: CameraCalibration) -> Path:
    """Write ``calib`` to ``path`` atomically (see :func:`~camcal_ros.core.fileio.atomic_write`)."""
    if not isinstance(calib, CameraCalibration):
        raise InvalidInputError(f"write_camera_yaml needs a CameraCalibration, got {type(calib).__name__}")
    return atomic_write(path, format_camera_yaml(calib))


# ----------------------------------------------------------------------------- reading


class _ShortRepr(reprlib.Repr):
    """``reprlib`` limits, plus huge integers shown by size (``repr`` refuses > 4300 digits)."""

    def __init__(self) -> None:
        super().__init__()
        self.maxlevel = 3
        self.maxlist = self.maxtuple = self.maxdict = self.maxset = 6
        self.maxstring = self.maxother = self.maxlong = 40

    def repr_int(self, x: int, level: int) -> str:
        if x.bit_length() > 128:
            return f"<integer of about {int(x.bit_length() * math.log10(2)) + 1} digits>"
        return super().repr_int(x, level)


_SHORT_REPR = _ShortRepr()


def _shown(value: Any) -> str:
    """``repr(value)`` cut to :data:`MAX_SHOWN_CHARS`, without building the full repr first."""
    return _clip(_SHORT_REPR.repr(value), MAX_SHOWN_CHARS)


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Refused(Exception):
    """Internal: the YAML text holds something a camera file never needs (message names the key)."""


def _key_path(keys: list) -> str:
    """``["camera_matrix", "data", "[3]"]`` -> ``"camera_matrix.data[3]"``."""
    return "".join(k if k.startswith("[") or i == 0 else "." + k for i, k in enumerate(keys)) or "<document>"


@functools.cache
def _loader() -> type:
    """PyYAML's SafeLoader without aliases, deep nesting or unreadable integers.

    * Aliases (``*name``) are refused: a camera file never needs them, and
      nine levels of nine aliases ("billion laughs") make a 500-byte file
      expand to 9**9 values for whatever walks it.
    * Nesting beyond :data:`MAX_YAML_DEPTH` is refused before PyYAML's
      recursive composer hits the recursion limit.
    * An integer too long for ``int()`` (Python's 4300-digit limit) is refused
      by name instead of a bare ``ValueError``.
    """
    import yaml

    class CameraYamlLoader(yaml.SafeLoader):
        def __init__(self, stream: Any) -> None:
            super().__init__(stream)
            self._keys: list = []  # path to the node being composed

        def compose_node(self, parent: Any, index: Any) -> Any:
            if isinstance(parent, yaml.MappingNode):
                # index is None while the key itself is composed, else the key node
                label = (
                    "<key>"
                    if index is None
                    else (_clip(str(index.value), 40) if isinstance(index, yaml.ScalarNode) else "<complex key>")
                )
            elif isinstance(parent, yaml.SequenceNode):
                label = f"[{index}]"
            else:
                label = None  # the document root
            if label is not None:
                self._keys.append(label)
            try:
                where = _key_path(self._keys)
                if self.check_event(yaml.AliasEvent):
                    event = self.peek_event()
                    raise _Refused(
                        f"'{where}' is a YAML alias (*{_clip(str(event.anchor), 40)}, line "
                        f"{event.start_mark.line + 1}); a camera calibration file needs none: write the values out"
                    )
                if len(self._keys) > MAX_YAML_DEPTH:
                    raise _Refused(f"'{_clip(where, 200)}' is nested more than {MAX_YAML_DEPTH} levels deep")
                node = super().compose_node(parent, index)
                node.camcal_key = where  # named by construction errors
                return node
            finally:
                if label is not None:
                    self._keys.pop()

        def construct_bounded_int(self, node: Any) -> int:
            try:
                return self.construct_yaml_int(node)
            except ValueError:  # Python refuses int() of more than 4300 digits
                raise _Refused(
                    f"'{getattr(node, 'camcal_key', '?')}' is an integer of {len(node.value)} characters, "
                    "too long to read"
                ) from None

    CameraYamlLoader.add_constructor("tag:yaml.org,2002:int", CameraYamlLoader.construct_bounded_int)
    return CameraYamlLoader


def _is_number(value: Any) -> bool:
    # YAML booleans load as bool, a subclass of int: "data: [true, ...]" is not a matrix
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _positive_int(doc: dict, key: str, source: str) -> int:
    if key not in doc:
        raise FileFormatError(f"{source}: missing key '{key}'")
    value = doc[key]
    if not isinstance(value, int) or isinstance(value, bool) or not 0 < value <= _MAX_IMAGE_SIDE:
        raise FileFormatError(
            f"{source}: '{key}' must be a positive integer (at most {_MAX_IMAGE_SIDE}, CameraInfo's uint32), "
            f"got {_shown(value)}"
        )
    return value


def _matrix(doc: dict, key: str, rows: int, cols: int | None, source: str) -> np.ndarray:
    """Read ``{rows, cols, data}`` under ``key``; ``cols=None`` accepts any column count."""
    if key not in doc:
        raise FileFormatError(f"{source}: missing key '{key}'")
    node = doc[key]
    if not isinstance(node, dict):
        raise FileFormatError(f"{source}: '{key}' must be a mapping with rows, cols, data; got {_shown(node)}")
    for sub in ("rows", "cols", "data"):
        if sub not in node:
            raise FileFormatError(f"{source}: '{key}' is missing '{sub}'")
    n_rows, n_cols, data = node["rows"], node["cols"], node["data"]
    for sub, value in (("rows", n_rows), ("cols", n_cols)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise FileFormatError(f"{source}: '{key}.{sub}' must be a non-negative integer, got {_shown(value)}")
    if n_rows != rows or (cols is not None and n_cols != cols):
        want = f"{rows}x{cols}" if cols is not None else f"{rows}xN"
        raise FileFormatError(f"{source}: '{key}' must be {want}, got rows {_shown(n_rows)}, cols {_shown(n_cols)}")
    if not isinstance(data, list):
        raise FileFormatError(f"{source}: '{key}.data' must be a list of numbers, got {_shown(data)}")
    if len(data) != n_rows * n_cols:
        raise FileFormatError(
            f"{source}: '{key}.data' has {len(data)} values but rows x cols = {_shown(n_rows * n_cols)}"
        )
    for i, value in enumerate(data):
        if not _is_number(value):
            raise FileFormatError(f"{source}: '{key}.data[{i}]' is not a number: {_shown(value)}")
        try:
            finite = math.isfinite(float(value))
        except OverflowError:  # an integer beyond float64's range (~1.8e308)
            finite = False
        if not finite:
            raise FileFormatError(f"{source}: '{key}.data[{i}]' is not a finite float64: {_shown(value)}")
    return np.array(data, dtype=np.float64).reshape(n_rows, n_cols)


def parse_camera_yaml(text: str, source: str = "<camera yaml>") -> CameraCalibration:
    """Parse and validate camera YAML text (:func:`parse_camera_yaml_with_warnings` without the warnings).

    Raises
    ------
    FileFormatError
        Naming the key and what is wrong with it.
    """
    return parse_camera_yaml_with_warnings(text, source)[0]


def parse_camera_yaml_with_warnings(text: str, source: str = "<camera yaml>") -> tuple[CameraCalibration, list[str]]:
    """Parse and validate camera YAML text; also say what was assumed or ignored.

    Parameters
    ----------
    text : str
        File content.
    source : str
        Name used in error messages (usually the path).

    Returns
    -------
    calibration : CameraCalibration
    warnings : list of str
        One sentence each, starting with ``source``: a missing
        ``distortion_model`` read as ``plumb_bob`` (as ``camera_calibration_parsers``
        assumes for files of old tools); ``binning_x``/``binning_y``/``roi`` with
        values that change the geometry, which this reader ignores. The library
        never prints: the caller logs them.

    Raises
    ------
    FileFormatError
        Naming the key and what is wrong with it. Other unknown keys are ignored
        silently, as ``camera_calibration_parsers`` ignores them.
    """
    warnings: list[str] = []
    import yaml  # PyYAML; a SafeLoader only: a calibration file must never run code

    try:
        doc = yaml.load(text, Loader=_loader())
    except _Refused as exc:
        raise FileFormatError(f"{source}: {exc}") from None
    except yaml.YAMLError as exc:
        raise FileFormatError(f"{source}: not valid YAML: {_clip(str(exc), 500)}") from None
    if not isinstance(doc, dict):
        raise FileFormatError(
            f"{source}: expected a mapping with image_width, image_height, camera_matrix, ...; got {type(doc).__name__}"
        )

    width = _positive_int(doc, "image_width", source)
    height = _positive_int(doc, "image_height", source)

    name = doc.get("camera_name", "camera")
    if isinstance(name, bool) or not isinstance(name, (str, int)):
        raise FileFormatError(f"{source}: 'camera_name' must be a string, got {_shown(name)}")

    K = _matrix(doc, "camera_matrix", 3, 3, source)
    if K[2, 2] != 1.0 or K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0:
        raise FileFormatError(f"{source}: 'camera_matrix' must be upper triangular with K[2,2] = 1, got {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FileFormatError(
            f"{source}: 'camera_matrix' has non-positive focal lengths fx={K[0, 0]}, fy={K[1, 1]}: "
            "the camera is not calibrated"
        )

    if "distortion_model" in doc:
        model = doc["distortion_model"]
    else:
        model = "plumb_bob"  # camera_calibration_parsers' assumption for files without the key
        warnings.append(
            f"{source}: no 'distortion_model'; read as plumb_bob (k1 k2 p1 p2 k3), as camera_calibration_parsers does"
        )
    if not isinstance(model, str) or model not in DISTORTION_COEFFICIENTS:
        raise FileFormatError(
            f"{source}: 'distortion_model' {_shown(model)} is not one of {sorted(DISTORTION_COEFFICIENTS)}"
        )
    D = _matrix(doc, "distortion_coefficients", 1, None, source).ravel()
    # camera_calibration_parsers writes rows 1, cols 0, data [] for no distortion; accept it.
    try:
        distortion = Distortion(model, tuple(D))
    except (InvalidInputError, ValueError) as exc:
        raise FileFormatError(
            f"{source}: 'distortion_coefficients' do not fit {model}: {_clip(str(exc), 300)}"
        ) from None

    R = _matrix(doc, "rectification_matrix", 3, 3, source)
    # 1e-4: files written with 6 decimals (ROS 1's camera_calibration) are orthonormal to ~1e-6 only.
    # Entries beyond 1 are checked first: R @ R.T of a 1e200 entry overflows (a RuntimeWarning).
    if np.max(np.abs(R)) > 1.0 + 1e-4 or np.max(np.abs(R @ R.T - np.eye(3))) > 1e-4 or np.linalg.det(R) <= 0:
        raise FileFormatError(f"{source}: 'rectification_matrix' is not a rotation: {R.tolist()}")

    P = _matrix(doc, "projection_matrix", 3, 4, source)
    if P[2, 0] != 0.0 or P[2, 1] != 0.0 or P[2, 2] != 1.0 or P[2, 3] != 0.0:
        raise FileFormatError(f"{source}: 'projection_matrix' last row must be [0, 0, 1, 0], got {P[2].tolist()}")
    if P[0, 0] <= 0 or P[1, 1] <= 0:
        raise FileFormatError(f"{source}: 'projection_matrix' has non-positive focal lengths {P[0, 0]}, {P[1, 1]}")

    warnings.extend(_ignored_geometry(doc, source))
    return CameraCalibration((width, height), str(name), K, distortion, R, P), warnings


def _ignored_geometry(doc: dict, source: str) -> list[str]:
    """Warnings for ``binning_*`` / ``roi`` values that would change the geometry (ignored here).

    Binning 0 or 1 and an all-zero ROI (or the full image) mean "full
    resolution", as camera_info_manager publishes a loaded file: nothing is lost.
    """
    out = []
    for key in ("binning_x", "binning_y"):
        value = doc.get(key)
        if value is not None and value not in (0, 1):
            out.append(f"{source}: '{key}' {_shown(value)} is ignored: the calibration is read at full resolution")
    roi = doc.get("roi")
    if roi is not None:
        fields = roi if isinstance(roi, dict) else {}
        offsets_and_size = [fields.get(k, 0) for k in ("x_offset", "y_offset", "width", "height")]
        full = offsets_and_size[:2] == [0, 0] and offsets_and_size[2:] in (
            [0, 0],
            [doc.get("image_width"), doc.get("image_height")],
        )
        if not isinstance(roi, dict) or not full or fields.get("do_rectify", False):
            out.append(f"{source}: 'roi' {_shown(roi)} is ignored: the calibration is read for the full image")
    return out


def read_camera_yaml(path: str | Path) -> CameraCalibration:
    """Read a ``camera_calibration_parsers`` YAML file (:func:`read_camera_yaml_with_warnings` without the warnings).

    Raises
    ------
    FileFormatError
        If the file is malformed (message names the key); ``OSError`` if it cannot be read.
    """
    return read_camera_yaml_with_warnings(path)[0]


def read_camera_yaml_with_warnings(path: str | Path) -> tuple[CameraCalibration, list[str]]:
    """Read a camera YAML file; ``(calibration, warnings)`` as :func:`parse_camera_yaml_with_warnings`.

    Raises
    ------
    FileFormatError
        If the file is malformed (message names the key); ``OSError`` if it cannot be read.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{path}: not UTF-8 text ({exc})") from None
    return parse_camera_yaml_with_warnings(text, source=str(path))
