"""Planar calibration targets: geometry, configuration and an analytic rendering.

Glossary
--------
Target frame
    The plane of the printed board, ``z = 0``, metres. ``x`` runs along a printed
    row (to the right when the board is read upright), ``y`` down the rows, and so
    ``z = x cross y`` points *into* the board, away from a camera that sees its
    printed side. A camera looking straight at the upright board therefore has
    ``R_camera_target ~ I``.
``object_points``
    ``(N, 3)`` float64 array of the feature points in the target frame; the index of
    a point is its *id*, and :class:`camcal_ros.core.detection.Detection` ``ids``
    index this array.
Extent
    ``extent_m = (x_min, y_min, x_max, y_max)`` is the printed sheet in the target
    frame: the pattern plus a white quiet zone (one square, or one circle spacing,
    wide) that the detectors need around it.

Each target is a frozen dataclass with ``object_points``, ``extent_m``,
``to_config()``, ``description`` and a vectorised, exact ``intensity_at(xy)`` so
that a renderer can map pixels back onto the board plane and supersample.
:func:`target_from_config` builds a target from a parameter dictionary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from ._arrays import frozen_copy
from .errors import ConfigurationError

#: Largest accepted square size / spacing; larger values are almost always
#: millimetres typed where metres are expected.
_MAX_FEATURE_SIZE_M = 2.0
#: Upper bound on feature count: far beyond any printable board, and it keeps
#: a typo (rows=600) from allocating and searching forever.
_MAX_POINTS = 10_000


def _check_count(owner: str, name: str, value: Any, minimum: int, meaning: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigurationError(
            f"{owner}.{name} must be an integer ({meaning}), got {value!r} of type {type(value).__name__}"
        )
    if value < minimum:
        raise ConfigurationError(f"{owner}.{name} must be >= {minimum} ({meaning}), got {value}")
    return int(value)


def _check_length(owner: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigurationError(f"{owner}.{name} must be a number in metres, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ConfigurationError(f"{owner}.{name} must be a positive length in metres, got {value!r}")
    if value > _MAX_FEATURE_SIZE_M:
        raise ConfigurationError(
            f"{owner}.{name} = {value} m is implausibly large: sizes are in metres (write 0.03 for 30 mm)"
        )
    return value


def _check_total(owner: str, count: int) -> None:
    if count > _MAX_POINTS:
        raise ConfigurationError(
            f"{owner} has {count} feature points, more than the supported {_MAX_POINTS}; check cols and rows"
        )


def _set_fields(target, **values: Any) -> None:
    """Store validated, normalised field values on a frozen dataclass from ``__post_init__``.

    ``frozen=True`` forbids plain assignment, so each goes through
    ``object.__setattr__`` (as :mod:`dataclasses` itself does), in the given order.
    """
    for name, value in values.items():
        object.__setattr__(target, name, value)


def _grid_indices(cols: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Column and row index ``(j, i)`` of the cells of a ``cols x rows`` grid, each
    (rows*cols,) int, row-major (``j`` runs fastest): the id order of every target."""
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    return j.ravel(), i.ravel()


def _plane_points(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Read-only ``(N, 3)`` points ``(x, y, 0)`` of the target plane, metres, from (N,) ``x``, ``y``.

    Shared by every caller of a target's cached geometry, hence immutable.
    """
    points = np.zeros((len(x), 3))
    points[:, 0] = x
    points[:, 1] = y
    return frozen_copy(points)


def _as_xy(xy_target: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy_target, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ConfigurationError(f"xy_target must have shape (N, 2) in metres, got {xy.shape}")
    return xy


def _outside(xy: np.ndarray, extent: tuple[float, float, float, float]) -> np.ndarray:
    x_min, y_min, x_max, y_max = extent
    return (xy[:, 0] < x_min) | (xy[:, 0] > x_max) | (xy[:, 1] < y_min) | (xy[:, 1] > y_max)


def _mm(value_m: float) -> str:
    return f"{value_m * 1e3:g} mm"


@dataclass(frozen=True)
class Chessboard:
    """A chessboard of ``cols x rows`` *inner* corners (``(cols+1) x (rows+1)`` squares).

    Parameters
    ----------
    cols : int
        Inner corners along a printed row (OpenCV's ``patternSize.width``), >= 3.
    rows : int
        Inner corners along a printed column (``patternSize.height``), >= 3.
    square_size_m : float
        Side of one square, metres.

    Notes
    -----
    Target frame: origin at the first inner corner, so inner corner ``(row i,
    col j)`` is ``(j, i, 0) * square_size_m`` and has id ``i * cols + j`` (row
    index slow), the order ``cv2.findChessboardCorners`` reports. The square
    diagonally before corner 0 (towards ``-x, -y``) is black; squares alternate
    from there. The squares cover ``[-s, cols*s] x [-s, rows*s]`` and the white
    quiet zone adds one more square on every side.

    A board with one even and one odd count (e.g. 9 x 6) looks different when
    turned by 180 degrees, so the detector ties ids to physical corners; with
    both counts even or both odd it cannot (see :func:`~camcal_ros.core.detection.detect`).
    """

    cols: int
    rows: int
    square_size_m: float

    pattern: ClassVar[str] = "chessboard"

    def __post_init__(self) -> None:
        meaning = "inner corners, i.e. squares minus one"
        _set_fields(
            self,
            cols=_check_count("Chessboard", "cols", self.cols, 3, meaning),
            rows=_check_count("Chessboard", "rows", self.rows, 3, meaning),
            square_size_m=_check_length("Chessboard", "square_size_m", self.square_size_m),
        )
        _check_total("Chessboard", self.cols * self.rows)

    @property
    def pattern_size(self) -> tuple[int, int]:
        """``(cols, rows)`` as OpenCV's ``patternSize``."""
        return (self.cols, self.rows)

    @cached_property
    def object_points(self) -> np.ndarray:
        """``(cols*rows, 3)`` inner corners in the target frame, metres, row-major."""
        j, i = _grid_indices(self.cols, self.rows)
        return _plane_points(j * self.square_size_m, i * self.square_size_m)

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the sheet including the quiet zone, metres."""
        s = self.square_size_m
        return (-2.0 * s, -2.0 * s, (self.cols + 1) * s, (self.rows + 1) * s)

    @property
    def is_rotation_symmetric(self) -> bool:
        """True if the printed board maps onto itself under a 180-degree turn."""
        return (self.cols % 2) == (self.rows % 2)

    @property
    def description(self) -> str:
        return (
            f"chessboard {self.cols}x{self.rows} inner corners "
            f"({self.cols + 1}x{self.rows + 1} squares of {_mm(self.square_size_m)})"
        )

    def to_config(self) -> dict[str, Any]:
        """The dictionary :func:`target_from_config` turns back into this target."""
        return {"pattern": self.pattern, "cols": self.cols, "rows": self.rows, "square_size": self.square_size_m}

    def intensity_at(self, xy_target: np.ndarray, background: float = 1.0) -> np.ndarray:
        """Printed reflectance at points of the target plane.

        Parameters
        ----------
        xy_target : (N, 2) array_like
            Points ``(x, y)`` in the target frame, metres.
        background : float
            Value returned outside :attr:`extent_m` (white by default; pass
            ``np.nan`` to composite the board onto a scene).

        Returns
        -------
        (N,) float64
            1 white, 0 black; exact point samples (supersample to anti-alias).
        """
        xy = _as_xy(xy_target)
        s = self.square_size_m
        # square index with square (0, 0) the black one before corner 0
        a = np.floor(xy[:, 0] / s) + 1.0
        b = np.floor(xy[:, 1] / s) + 1.0
        on_squares = (a >= 0) & (a <= self.cols) & (b >= 0) & (b <= self.rows)
        black = on_squares & (np.mod(a + b, 2.0) == 0.0)
        out = np.where(black, 0.0, 1.0)
        out[_outside(xy, self.extent_m)] = background
        return out


@dataclass(frozen=True)
class Charuco:
    """A ChArUco board of ``squares_x x squares_y`` squares, ArUco markers in the white ones.

    Parameters
    ----------
    squares_x, squares_y : int
        Squares along a printed row / column (OpenCV's ``CharucoBoard((squares_x,
        squares_y), ...)``), each >= 2 and together >= 3.
    square_size_m, marker_size_m : float
        Side of a square and of a marker (including its black border), metres;
        ``marker_size_m < square_size_m``.
    dictionary : str or int
        A predefined ``cv2.aruco`` dictionary by name, e.g. ``"DICT_4X4_50"``
        (``"4x4_50"`` and any case accepted), or by OpenCV's id of it (``0`` for
        ``DICT_4X4_50``, ``5`` for ``DICT_5X5_100``, also as the text ``"5"``);
        stored as the name. It must hold at least one marker per white square.
    legacy_pattern : bool
        The board was made with OpenCV < 4.6 or by calib.io: the layout
        ``cv2.aruco.CharucoBoard.setLegacyPattern(True)`` describes (below).
        Only boards with an even ``squares_y`` differ; for an odd one the flag
        changes nothing.

    Notes
    -----
    The layout is OpenCV's (identical in 4.6 and >= 4.7): origin at the
    board's outer top-left corner, square ``(a, b)`` spans
    ``[a s, (a+1) s] x [b s, (b+1) s]`` and is black when ``a + b`` is even, and
    the white squares carry markers ``0, 1, 2, ...`` in row-major order, centred.
    ``object_points`` are the ``(squares_x-1) * (squares_y-1)`` inner corners
    ``((a+1) s, (b+1) s, 0)``, id ``b * (squares_x-1) + a`` -- OpenCV's
    ``charucoIds``. The quiet zone is one square wide.

    Legacy layout (``legacy_pattern=True`` with an even ``squares_y``): the
    colours are swapped -- square ``(a, b)`` is black when ``a + b`` is *odd* --
    so the top-left square is white and carries marker 0; markers still run
    row-major over the white squares. Corner positions and ids are the same as
    above (OpenCV's legacy board reports the same ``getChessboardCorners``), so
    the board frame keeps its origin at the outer top-left corner. A legacy board
    searched for as a current one (or the reverse) is recognised from the marker
    arrangement and reported (:class:`~camcal_ros.core.errors.DetectionError`
    naming ``legacy_pattern``) rather than given wrong corner ids.
    """

    squares_x: int
    squares_y: int
    square_size_m: float
    marker_size_m: float
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False

    pattern: ClassVar[str] = "charuco"

    def __post_init__(self) -> None:
        sx = _check_count("Charuco", "squares_x", self.squares_x, 2, "squares along a row")
        sy = _check_count("Charuco", "squares_y", self.squares_y, 2, "squares along a column")
        if sx * sy < 6:
            raise ConfigurationError(
                f"Charuco {sx}x{sy} squares has too few inner corners to calibrate with; use at least 3x2 squares"
            )
        _check_total("Charuco", (sx - 1) * (sy - 1))
        square = _check_length("Charuco", "square_size_m", self.square_size_m)
        marker = _check_length("Charuco", "marker_size_m", self.marker_size_m)
        if marker >= square:
            raise ConfigurationError(
                f"Charuco.marker_size_m ({marker} m) must be smaller than square_size_m ({square} m); "
                f"markers sit inside the white squares (typically 0.7-0.8 of the square)"
            )
        if not isinstance(self.legacy_pattern, (bool, np.bool_)):
            raise ConfigurationError(f"Charuco.legacy_pattern must be True or False, got {self.legacy_pattern!r}")
        dictionary = aruco_dictionary_name(self.dictionary)
        n_markers, _ = _aruco_dictionary_info(dictionary)
        n_white = (sx * sy) // 2
        if n_markers < n_white:
            raise ConfigurationError(
                f"Charuco {sx}x{sy} needs {n_white} distinct markers but {dictionary} has only "
                f"{n_markers}; choose a larger dictionary (e.g. DICT_5X5_250)"
            )
        _set_fields(
            self,
            squares_x=sx,
            squares_y=sy,
            square_size_m=square,
            marker_size_m=marker,
            dictionary=dictionary,
            legacy_pattern=bool(self.legacy_pattern),
        )

    @cached_property
    def object_points(self) -> np.ndarray:
        """``((squares_x-1)*(squares_y-1), 3)`` inner chessboard corners, metres."""
        a, b = _grid_indices(self.squares_x - 1, self.squares_y - 1)
        return _plane_points((a + 1) * self.square_size_m, (b + 1) * self.square_size_m)

    @property
    def num_markers(self) -> int:
        """Markers on the board (one per white square)."""
        return (self.squares_x * self.squares_y) // 2  # the legacy layout differs only when this is even

    @cached_property
    def marker_corners(self) -> np.ndarray:
        """``(num_markers, 4, 3)`` marker corners (top-left, top-right, bottom-right,
        bottom-left as printed), metres; marker ``k`` is row ``k`` (OpenCV's ``objPoints``)."""
        a, b = self._white_squares()
        offset = 0.5 * (self.square_size_m - self.marker_size_m)
        x0 = a * self.square_size_m + offset
        y0 = b * self.square_size_m + offset
        m = self.marker_size_m
        corners = np.zeros((len(a), 4, 3))
        corners[:, :, 0] = x0[:, None] + np.array([0.0, m, m, 0.0])
        corners[:, :, 1] = y0[:, None] + np.array([0.0, 0.0, m, m])
        return frozen_copy(corners)

    @property
    def black_parity(self) -> int:
        """``(a + b) % 2`` of the black squares: 0, or 1 for the legacy layout with an even ``squares_y``."""
        return 1 if (self.legacy_pattern and self.squares_y % 2 == 0) else 0

    @property
    def differs_from_legacy(self) -> bool:
        """Whether the legacy and the current layout of this board differ (an even ``squares_y``)."""
        return self.squares_y % 2 == 0

    @cached_property
    def marker_of_square(self) -> np.ndarray:
        """``(squares_y, squares_x)`` int: the marker id in square ``(a, b)`` at ``[b, a]``, -1 on black ones."""
        table = np.full((self.squares_y, self.squares_x), -1, dtype=np.int64)
        a, b = self._white_squares()
        table[b.astype(np.int64), a.astype(np.int64)] = np.arange(len(a))  # row-major rank among white squares
        table.setflags(write=False)
        return table

    def _white_squares(self) -> tuple[np.ndarray, np.ndarray]:
        a, b = _grid_indices(self.squares_x, self.squares_y)  # row-major: marker ids follow this order
        white = (a + b) % 2 != self.black_parity
        return a[white].astype(float), b[white].astype(float)

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the sheet including the quiet zone, metres."""
        s = self.square_size_m
        return (-s, -s, (self.squares_x + 1) * s, (self.squares_y + 1) * s)

    @property
    def description(self) -> str:
        legacy = ", legacy layout" if self.legacy_pattern else ""
        return (
            f"charuco {self.squares_x}x{self.squares_y} squares of {_mm(self.square_size_m)}, "
            f"{_mm(self.marker_size_m)} {self.dictionary} markers{legacy}"
        )

    def to_config(self) -> dict[str, Any]:
        """The dictionary :func:`target_from_config` turns back into this target."""
        return {
            "pattern": self.pattern,
            "cols": self.squares_x,
            "rows": self.squares_y,
            "square_size": self.square_size_m,
            "marker_size": self.marker_size_m,
            "dictionary": self.dictionary,
            "legacy_pattern": self.legacy_pattern,
        }

    @cached_property
    def _marker_cells(self) -> np.ndarray:
        """``(num_markers, n+2, n+2)`` marker cells, 1 white, border included."""
        _, bits = _aruco_dictionary_info(self.dictionary, bits_for=self.num_markers)
        n = bits.shape[1]
        cells = np.zeros((self.num_markers, n + 2, n + 2))
        cells[:, 1:-1, 1:-1] = bits
        return cells

    def intensity_at(self, xy_target: np.ndarray, background: float = 1.0) -> np.ndarray:
        """Printed reflectance at points of the target plane (see :meth:`Chessboard.intensity_at`).

        Marker bits come from the ``cv2.aruco`` dictionary with a one-cell black
        border, as ``cv2.aruco.CharucoBoard.generateImage`` draws them.
        """
        xy = _as_xy(xy_target)
        s = self.square_size_m
        a = np.floor(xy[:, 0] / s)
        b = np.floor(xy[:, 1] / s)
        on_squares = (a >= 0) & (a < self.squares_x) & (b >= 0) & (b < self.squares_y)
        out = np.ones(len(xy))
        parity = float(self.black_parity)
        out[on_squares & (np.mod(a + b, 2.0) == parity)] = 0.0

        white = on_squares & (np.mod(a + b, 2.0) != parity)
        if np.any(white):
            ai = a[white].astype(np.int64)
            bi = b[white].astype(np.int64)
            marker_id = self.marker_of_square[bi, ai]
            cells = self._marker_cells
            n_cells = cells.shape[1]
            offset = 0.5 * (s - self.marker_size_m)
            u = (xy[white, 0] - ai * s - offset) / self.marker_size_m * n_cells
            v = (xy[white, 1] - bi * s - offset) / self.marker_size_m * n_cells
            cu, cv = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
            inside = (cu >= 0) & (cu < n_cells) & (cv >= 0) & (cv < n_cells)
            values = np.ones(len(u))
            values[inside] = cells[marker_id[inside], cv[inside], cu[inside]]
            out[white] = values
        out[_outside(xy, self.extent_m)] = background
        return out


@dataclass(frozen=True)
class CircleGrid:
    """A grid of black circles on white, symmetric or asymmetric (OpenCV's conventions).

    Parameters
    ----------
    cols, rows : int
        Circles per row and number of rows (OpenCV's ``patternSize``), each >= 2
        (asymmetric: rows >= 3, cols >= 2).
    spacing_m : float
        Symmetric: centre distance between neighbours in a row or column.
        Asymmetric: the row pitch; circles in a row are ``2 * spacing_m`` apart and
        odd rows are shifted by ``spacing_m`` (OpenCV's ``acircles`` pattern).
    asymmetric : bool
        Asymmetric (staggered) grid.
    diameter_m : float or None
        Circle diameter, metres; used to render the board and to tune the blob
        detector. ``None`` means OpenCV's ``gen_pattern.py`` default of
        ``0.4 * spacing_m``.

    Notes
    -----
    Circle ``(row i, col j)`` has id ``i * cols + j`` and centre ``(j s, i s, 0)``
    (symmetric) or ``((2 j + i mod 2) s, i s, 0)`` (asymmetric), the order
    ``cv2.findCirclesGrid`` reports. The quiet zone reaches one spacing beyond the
    outermost centres.
    """

    cols: int
    rows: int
    spacing_m: float
    asymmetric: bool = False
    diameter_m: float | None = None

    pattern: ClassVar[str] = "circles"

    def __post_init__(self) -> None:
        if not isinstance(self.asymmetric, (bool, np.bool_)):
            raise ConfigurationError(f"CircleGrid.asymmetric must be True or False, got {self.asymmetric!r}")
        asym = bool(self.asymmetric)
        cols = _check_count("CircleGrid", "cols", self.cols, 2, "circles per row")
        rows = _check_count("CircleGrid", "rows", self.rows, 3 if asym else 2, "rows of circles")
        if cols * rows < 6:
            raise ConfigurationError(f"CircleGrid {cols}x{rows} has too few circles; use at least 6")
        _check_total("CircleGrid", cols * rows)
        spacing = _check_length("CircleGrid", "spacing_m", self.spacing_m)
        nearest = spacing * (math.sqrt(2.0) if asym else 1.0)
        if self.diameter_m is None:
            diameter = 0.4 * spacing
        else:
            diameter = _check_length("CircleGrid", "diameter_m", self.diameter_m)
            if diameter >= 0.8 * nearest:
                raise ConfigurationError(
                    f"CircleGrid.diameter_m ({diameter} m) must be below 0.8 x the nearest centre distance "
                    f"({nearest:.4g} m) or the blobs merge; use a smaller diameter or a larger spacing"
                )
        _set_fields(self, asymmetric=asym, cols=cols, rows=rows, spacing_m=spacing, diameter_m=diameter)

    @property
    def pattern_name(self) -> str:
        """``"acircles"`` or ``"circles"``, as :func:`target_from_config` spells it."""
        return "acircles" if self.asymmetric else "circles"

    @property
    def _diameter(self) -> float:
        """``diameter_m`` as ``__post_init__`` left it: always set (0.4 x spacing by default)."""
        assert self.diameter_m is not None
        return self.diameter_m

    @cached_property
    def radii_m(self) -> np.ndarray:
        """``(cols*rows,)`` circle radii, metres (all ``diameter_m / 2``)."""
        return frozen_copy(np.full(self.cols * self.rows, 0.5 * self._diameter))

    @property
    def pattern_size(self) -> tuple[int, int]:
        """``(cols, rows)`` as OpenCV's ``patternSize``."""
        return (self.cols, self.rows)

    @cached_property
    def object_points(self) -> np.ndarray:
        """``(cols*rows, 3)`` circle centres in the target frame, metres, row-major."""
        j, i = _grid_indices(self.cols, self.rows)
        column = 2 * j + i % 2 if self.asymmetric else j  # odd rows shifted by one spacing
        return _plane_points(column * self.spacing_m, i * self.spacing_m)

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the sheet including the quiet zone, metres."""
        s = self.spacing_m
        x_max = float(self.object_points[:, 0].max())
        y_max = float(self.object_points[:, 1].max())
        return (-s, -s, x_max + s, y_max + s)

    @property
    def description(self) -> str:
        kind = "asymmetric" if self.asymmetric else "symmetric"
        return (
            f"{kind} circle grid {self.cols}x{self.rows}, spacing {_mm(self.spacing_m)}, circles {_mm(self._diameter)}"
        )

    def to_config(self) -> dict[str, Any]:
        """The dictionary :func:`target_from_config` turns back into this target."""
        return {
            "pattern": self.pattern_name,
            "cols": self.cols,
            "rows": self.rows,
            "square_size": self.spacing_m,
            "circle_diameter": self.diameter_m,
        }

    def intensity_at(self, xy_target: np.ndarray, background: float = 1.0) -> np.ndarray:
        """Printed reflectance at points of the target plane (see :meth:`Chessboard.intensity_at`)."""
        xy = _as_xy(xy_target)
        s = self.spacing_m
        r2 = (0.5 * self._diameter) ** 2
        inside = np.zeros(len(xy), dtype=bool)
        # A point can only be covered by a circle of one of the two rows around it,
        # and within a row only by the nearest centre (diameter < 0.8 x spacing).
        row_below = np.floor(xy[:, 1] / s)
        for i in (row_below, row_below + 1.0):
            i = np.clip(i, 0, self.rows - 1)
            if self.asymmetric:
                shift = np.mod(i, 2.0)
                j = np.clip(np.round((xy[:, 0] / s - shift) / 2.0), 0, self.cols - 1)
                cx = (2.0 * j + shift) * s
            else:
                j = np.clip(np.round(xy[:, 0] / s), 0, self.cols - 1)
                cx = j * s
            inside |= (xy[:, 0] - cx) ** 2 + (xy[:, 1] - i * s) ** 2 <= r2
        out = np.where(inside, 0.0, 1.0)
        out[_outside(xy, self.extent_m)] = background
        return out


@dataclass(frozen=True)
class MarkedCircleGrid(CircleGrid):
    """A symmetric circle grid whose first circle, the origin, is larger ("circle_grid_marked").

    Industrial calibration tools use such boards (industrial_calibration's
    "modified circle grid": one large dot at the origin) because a plain
    symmetric grid has no printed orientation: its ids follow the image
    (:func:`~camcal_ros.core.detection.detect`) and swap when the board rolls by
    more than 45 or 90 degrees. Here the large circle is id 0 in every view.

    Parameters
    ----------
    cols, rows, spacing_m, diameter_m
        As :class:`CircleGrid` (symmetric only; ``asymmetric`` must stay False).
    marker_diameter_m : float or None
        Diameter of the origin circle, metres; ``None`` means 1.5 x ``diameter_m``.
        At least 1.3 x ``diameter_m``, so that the detector tells it apart under
        perspective, and below 0.8 x the spacing.

    Notes
    -----
    Geometry and ids as :class:`CircleGrid`: circle ``(row i, col j)`` has id
    ``i * cols + j`` and centre ``(j s, i s, 0)``; id 0, the large one, is the
    origin, ``+x`` runs along its row and ``+y`` down its column. A board whose
    large dot is printed in another corner is described by holding it so that
    the large dot is top-left: ``cols`` counts the circles along the top row then.
    """

    marker_diameter_m: float | None = None

    pattern: ClassVar[str] = "circle_grid_marked"

    def __post_init__(self) -> None:
        if self.asymmetric:
            raise ConfigurationError(
                "MarkedCircleGrid is a symmetric grid (asymmetric=False); an asymmetric grid with an odd "
                "number of rows already fixes its order (pattern 'acircles')"
            )
        super().__post_init__()
        diameter = self._diameter
        if self.marker_diameter_m is None:
            marker = 1.5 * diameter
        else:
            marker = _check_length("MarkedCircleGrid", "marker_diameter_m", self.marker_diameter_m)
        if marker < _MARKER_MIN_RATIO * diameter:
            raise ConfigurationError(
                f"MarkedCircleGrid.marker_diameter_m ({marker:g} m) must be at least {_MARKER_MIN_RATIO} x the "
                f"circle diameter ({diameter:g} m) for the origin circle to stand out; use the printed size"
            )
        if marker >= 0.8 * self.spacing_m:
            raise ConfigurationError(
                f"MarkedCircleGrid.marker_diameter_m ({marker:g} m) must be below 0.8 x the spacing "
                f"({self.spacing_m:g} m) or it merges with its neighbours; use a smaller marker or circles"
            )
        _set_fields(self, marker_diameter_m=marker)

    @property
    def pattern_name(self) -> str:
        return self.pattern

    @property
    def _marker_diameter(self) -> float:
        assert self.marker_diameter_m is not None  # set by __post_init__
        return self.marker_diameter_m

    @cached_property
    def radii_m(self) -> np.ndarray:
        """``(cols*rows,)`` circle radii, metres: the origin's larger, the others ``diameter_m / 2``."""
        radii = np.full(self.cols * self.rows, 0.5 * self._diameter)
        radii[0] = 0.5 * self._marker_diameter
        return frozen_copy(radii)

    @property
    def description(self) -> str:
        return (
            f"marked circle grid {self.cols}x{self.rows}, spacing {_mm(self.spacing_m)}, circles "
            f"{_mm(self._diameter)}, origin circle {_mm(self._marker_diameter)}"
        )

    def to_config(self) -> dict[str, Any]:
        """The dictionary :func:`target_from_config` turns back into this target."""
        config = super().to_config()
        config["marker_diameter"] = self.marker_diameter_m
        return config

    def intensity_at(self, xy_target: np.ndarray, background: float = 1.0) -> np.ndarray:
        """Printed reflectance at points of the target plane (see :meth:`Chessboard.intensity_at`)."""
        xy = _as_xy(xy_target)
        out = super().intensity_at(xy, background=background)
        marker = np.sum(xy**2, axis=1) <= (0.5 * self._marker_diameter) ** 2  # the origin circle, centred at 0
        out[marker] = 0.0
        return out


#: the origin circle of a MarkedCircleGrid is at least this many times the others' diameter
_MARKER_MIN_RATIO = 1.3

Target = Chessboard | Charuco | CircleGrid

#: pattern name -> (required keys, optional keys)
_CONFIG_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "chessboard": (("cols", "rows", "square_size"), ()),
    "charuco": (("cols", "rows", "square_size", "marker_size"), ("dictionary", "legacy_pattern")),
    "circles": (("cols", "rows", "square_size"), ("circle_diameter",)),
    "acircles": (("cols", "rows", "square_size"), ("circle_diameter",)),
    "circle_grid_marked": (("cols", "rows", "square_size"), ("circle_diameter", "marker_diameter")),
}


def target_from_config(config: dict[str, Any]) -> Target:
    """Build a target from a parameter dictionary (node parameters, YAML, CLI).

    Parameters
    ----------
    config : dict
        ``pattern``: one of ``"chessboard"``, ``"charuco"``, ``"circles"``,
        ``"acircles"``; then

        - chessboard: ``cols``, ``rows`` (inner corners), ``square_size`` (m);
        - charuco: ``cols``, ``rows`` (**squares**, as OpenCV's ``squaresX``,
          ``squaresY``), ``square_size``, ``marker_size`` (m), optional
          ``dictionary`` (a name or OpenCV's id; default ``"DICT_4X4_50"``) and
          ``legacy_pattern`` (boards of OpenCV < 4.6 and calib.io; default False);
        - circles / acircles: ``cols``, ``rows`` (circles), ``square_size`` (the
          circle spacing, m, as ROS ``camera_calibration``'s ``--square``),
          optional ``circle_diameter`` (m);
        - circle_grid_marked: as circles, and optional ``marker_diameter`` (m,
          the larger origin circle; :class:`MarkedCircleGrid`).

    Returns
    -------
    Chessboard, Charuco, CircleGrid or MarkedCircleGrid

    Raises
    ------
    ConfigurationError
        Unknown pattern, missing or unknown keys, or invalid values; the message
        names the key and what to change.
    """
    if not isinstance(config, dict):
        raise ConfigurationError(f"target config must be a dict, got {type(config).__name__}")
    valid = ", ".join(repr(name) for name in _CONFIG_KEYS)
    if "pattern" not in config:
        raise ConfigurationError(f"target config needs 'pattern' (one of {valid})")
    pattern = config["pattern"]
    if not isinstance(pattern, str) or pattern.strip().lower() not in _CONFIG_KEYS:
        raise ConfigurationError(f"unknown target pattern {pattern!r}; valid patterns are {valid}")
    pattern = pattern.strip().lower()
    required, optional = _CONFIG_KEYS[pattern]
    missing = [key for key in required if key not in config]
    if missing:
        raise ConfigurationError(f"{pattern} target config is missing {', '.join(missing)}")
    unknown = sorted(set(config) - set(required) - set(optional) - {"pattern"})
    if unknown:
        allowed = ", ".join(required + optional)
        raise ConfigurationError(
            f"{pattern} target config has unknown key(s) {', '.join(unknown)}; allowed: pattern, {allowed}"
        )
    if pattern == "chessboard":
        return Chessboard(config["cols"], config["rows"], config["square_size"])
    if pattern == "charuco":
        extra = {key: config[key] for key in ("dictionary", "legacy_pattern") if key in config}
        return Charuco(config["cols"], config["rows"], config["square_size"], config["marker_size"], **extra)
    if pattern == "circle_grid_marked":
        return MarkedCircleGrid(
            config["cols"],
            config["rows"],
            config["square_size"],
            diameter_m=config.get("circle_diameter"),
            marker_diameter_m=config.get("marker_diameter"),
        )
    return CircleGrid(
        config["cols"],
        config["rows"],
        config["square_size"],
        asymmetric=(pattern == "acircles"),
        diameter_m=config.get("circle_diameter"),
    )


def _aruco_module():
    import cv2  # deferred: constructing a chessboard should not load cv2

    aruco = getattr(cv2, "aruco", None)
    if aruco is None:
        raise ConfigurationError(
            "this OpenCV build has no cv2.aruco module; install opencv-python(-headless) >= 4.7 "
            "or opencv-contrib-python for ChArUco boards"
        )
    return aruco


def aruco_dictionaries() -> dict[int, str]:
    """``{OpenCV id: name}`` of the predefined ``cv2.aruco`` dictionaries of this OpenCV.

    The id is the value of the ``cv2.aruco.DICT_*`` constant (``DICT_4X4_50`` is
    0, ``DICT_5X5_100`` 5, ``DICT_APRILTAG_36H11`` 20). OpenCV spells some names
    in two cases (``DICT_APRILTAG_36h11``); the upper-case one is listed.
    """
    aruco = _aruco_module()
    names: dict[int, str] = {}
    for key in sorted(dir(aruco)):  # sorted: "...36H11" before "...36h11"
        value = getattr(aruco, key)
        if key.startswith("DICT_") and isinstance(value, int) and not isinstance(value, bool):
            names.setdefault(int(value), key.upper())
    return names


def aruco_dictionary_name(dictionary: Any) -> str:
    """The ``DICT_*`` name of a predefined ArUco dictionary given by name or by id.

    Parameters
    ----------
    dictionary : str or int
        A name in any case, with or without ``DICT_`` (``"5x5_100"``), or
        OpenCV's integer id of it (``5``, or the text ``"5"`` as a ROS string
        parameter carries it).

    Raises
    ------
    ConfigurationError
        An unknown name or id; the message lists the valid ones with their ids.
    """
    known = aruco_dictionaries()
    listing = ", ".join(f"{name} ({value})" for value, name in sorted(known.items()))
    if isinstance(dictionary, str) and dictionary.strip().isdigit():
        dictionary = int(dictionary.strip())
    if isinstance(dictionary, (int, np.integer)) and not isinstance(dictionary, (bool, np.bool_)):
        if int(dictionary) not in known:
            raise ConfigurationError(
                f"unknown ArUco dictionary id {int(dictionary)}; give a name or an id of one of {listing}"
            )
        return known[int(dictionary)]
    if not isinstance(dictionary, str):
        raise ConfigurationError(
            f"Charuco.dictionary must be a name such as 'DICT_4X4_50' or an integer id, got {dictionary!r}"
        )
    name = dictionary.strip().upper()
    if not name.startswith("DICT_"):
        name = "DICT_" + name
    if name not in known.values():
        raise ConfigurationError(f"unknown ArUco dictionary {dictionary!r}; choose a name or an id of one of {listing}")
    return name


def _aruco_dictionary_info(name: str, bits_for: int = 0):
    """``(number of markers, bits (bits_for, n, n) of markers 0.. with 1 = white, or
    None)`` of the predefined ``cv2.aruco`` dictionary ``name`` (as
    :func:`aruco_dictionary_name` returns it)."""
    aruco = _aruco_module()
    value = getattr(aruco, name)
    dictionary = aruco.getPredefinedDictionary(value)
    bytes_list = np.asarray(dictionary.bytesList)
    if bits_for <= 0:
        return len(bytes_list), None
    n = int(dictionary.markerSize)
    bits = np.stack([aruco.Dictionary_getBitsFromByteList(bytes_list[k : k + 1], n) for k in range(bits_for)]).astype(
        np.float64
    )
    return len(bytes_list), bits
