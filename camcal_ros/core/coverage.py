"""How well the accepted views cover what a calibration needs, and what to do next.

A calibration is only as good as its views: corners must reach the image
borders (distortion lives there), the board must be tilted (a fronto-parallel
board says nothing about the focal length; Zhang 2000) and seen at more than one
distance. This module measures each of these per *axis* as a progress value in
[0, 1] and turns shortfalls into advice a person holding the board can follow.

Per view it computes ROS camera_calibration's normalised view parameters
``(x, y, size, skew)`` (``camera_calibration/calibrator.py``, ``get_parameters``)
plus the board tilt, all from the board-to-image homography:

``x, y``
    Corner centroid, with the image shrunk by half the board's apparent size on
    each side so large boards can still reach 0 and 1.
``size``
    ``sqrt(area of the board's outer quadrilateral / image area)``.
``skew``
    ``min(1, 2 |pi/2 - angle at the board's top-right corner|)``.
``tilt_x_deg, tilt_y_deg``
    Board normal turned left/right (about the camera's y axis) and up/down
    (about its x axis), from the homography decomposed with a *guessed* camera
    matrix (principal point at the centre, focal length = image width unless
    given). Good to a few degrees: enough to tell a person to tilt more, not a
    measurement.

Axes: ``grid`` (fraction of image grid cells hit by a corner, relative to the
gate ``min_coverage``), ``tilt`` (tilt ranges), ``distance`` (range of apparent
size) and, with known poses, ``pose_spread`` (orientation spread of the tracked
frame).

Who moves
---------
The axes are relative (board in the camera frame), so they measure the same
thing whether the board moves in front of a fixed camera or a wrist camera
(``camera_mount: tracked``, :attr:`CoverageGoals.camera_moves`) moves around
a fixed board; only the advice changes: it tells the person or robot to move,
tilt and aim the *camera* rather than the board. With the camera on the
tracked frame the orientation spread of ``T_world_tracked`` is that of the
camera (a rigid offset does not change relative rotations).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import CalibrationError, DegenerateGeometryError

ImageSize = tuple[int, int]


@dataclass(frozen=True, eq=False)  # holds arrays
class ViewGeometry:
    """Where and how one view sees the board (see the module docstring).

    Attributes
    ----------
    x, y, size, skew : float
        ROS camera_calibration's view parameters, each in [0, 1].
    tilt_x_deg, tilt_y_deg : float
        Board tilt about the camera's y axis (left/right) and x axis (up/down), degrees.
    tilt_deg : float
        Angle between the board normal and the optical axis, degrees.
    outer_corners : ndarray, shape (4, 2)
        Pixels of the observed points' bounding rectangle on the board (top-left,
        top-right, bottom-right, bottom-left in target coordinates).
    """

    x: float
    y: float
    size: float
    skew: float
    tilt_x_deg: float
    tilt_y_deg: float
    tilt_deg: float
    outer_corners: np.ndarray = field(repr=False)

    @property
    def parameters(self) -> np.ndarray:
        """``(4,)`` array ``[x, y, size, skew]``."""
        return np.array([self.x, self.y, self.size, self.skew])


def _angle(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Angle at ``b`` of the triangle ``a b c``, radians."""
    ab, cb = a - b, c - b
    cos = float(ab @ cb) / max(float(np.linalg.norm(ab) * np.linalg.norm(cb)), 1e-300)
    return math.acos(min(1.0, max(-1.0, cos)))


def _polygon_area(corners: np.ndarray) -> float:
    x, y = corners[:, 0], corners[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def view_geometry(
    image_points: np.ndarray,
    object_points: np.ndarray,
    image_size: ImageSize,
    focal_guess_px: float | None = None,
) -> ViewGeometry:
    """Measure one view of a planar target.

    Parameters
    ----------
    image_points : ndarray, shape (N, 2)
        Pixels ``(u, v)``; N >= 4, not collinear.
    object_points : ndarray, shape (N, 3)
        The same points in the target frame (``z = 0``), metres.
    image_size : tuple of int
        ``(width, height)``.
    focal_guess_px : float, optional
        Focal length for the tilt estimate; default the image width
        (a 53-degree horizontal field of view).

    Raises
    ------
    CalibrationError
        (a subclass) for fewer than 4 or collinear points.
    """
    from .zhang import estimate_homography, poses_from_homographies

    image_points = np.asarray(image_points, dtype=np.float64)
    object_xy = np.asarray(object_points, dtype=np.float64)[:, :2]
    width, height = float(image_size[0]), float(image_size[1])
    H = estimate_homography(object_xy, image_points, refine=False)

    lo, hi = object_xy.min(axis=0), object_xy.max(axis=0)
    rectangle = np.array([[lo[0], lo[1], 1.0], [hi[0], lo[1], 1.0], [hi[0], hi[1], 1.0], [lo[0], hi[1], 1.0]])
    mapped = rectangle @ H.T
    outer = mapped[:, :2] / mapped[:, 2:3]

    area = _polygon_area(outer)
    border = math.sqrt(area)
    mean_u, mean_v = image_points.mean(axis=0)
    # as ROS camera_calibration: shrink the image by half the board size all round
    x = min(1.0, max(0.0, (mean_u - border / 2.0) / max(width - border, 1e-9)))
    y = min(1.0, max(0.0, (mean_v - border / 2.0) / max(height - border, 1e-9)))
    size = math.sqrt(area / (width * height))
    skew = min(1.0, 2.0 * abs(math.pi / 2.0 - _angle(outer[0], outer[1], outer[2])))

    f = float(focal_guess_px) if focal_guess_px else width
    K_guess = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    R, _t = poses_from_homographies(H[None], K_guess)
    normal = R[0][:, 2]  # target z axis in the camera frame
    if normal[2] < 0:
        normal = -normal
    tilt_x = math.degrees(math.atan2(normal[0], normal[2]))
    tilt_y = math.degrees(math.atan2(normal[1], normal[2]))
    tilt = math.degrees(math.acos(min(1.0, abs(normal[2]))))
    values = (x, y, size, skew, tilt_x, tilt_y, tilt)
    if not (all(math.isfinite(v) for v in values) and np.all(np.isfinite(outer))):
        raise DegenerateGeometryError("the view's homography is degenerate (points nearly collinear or at infinity)")
    return ViewGeometry(x, y, min(1.0, size), skew, tilt_x, tilt_y, tilt, outer)


@dataclass(frozen=True)
class CoverageGoals:
    """What counts as full progress on each axis.

    Attributes
    ----------
    grid : tuple of int
        ``(columns, rows)`` of the image grid.
    min_grid_fraction : float
        Fraction of cells to hit for full ``grid`` progress (the session passes
        its ``gates.min_coverage``).
    tilt_range_deg : float
        Range of ``tilt_x_deg`` and of ``tilt_y_deg`` for full ``tilt`` progress
        (40: e.g. -20..+20 degrees).
    size_range : float
        Range of apparent ``size`` for full ``distance`` progress (0.2: e.g. a
        board spanning 25 % of the image at its farthest and 45 % at its closest).
    near_size : float
        Short of that range, advise coming closer if the board never spans this much ...
    far_size : float
        ... or moving away if it never spans less than this.
    pose_rotation_spread_deg : float
        Spread of tracked orientations for full ``pose_spread`` progress.
    camera_moves : bool
        The camera is on the tracked frame (eye-in-hand), the board fixed: the
        advice says how to move the camera.
    """

    grid: tuple[int, int] = (6, 4)
    min_grid_fraction: float = 0.6
    tilt_range_deg: float = 40.0
    size_range: float = 0.2
    near_size: float = 0.4
    far_size: float = 0.3
    pose_rotation_spread_deg: float = 30.0
    camera_moves: bool = False


@dataclass(frozen=True, eq=False)  # holds arrays
class Coverage:
    """Coverage of a set of views.

    Attributes
    ----------
    n_views : int
    grid_hits : ndarray, shape (rows, cols)
        Corners that fell in each image cell (numpy row/column order).
    grid_fraction : float
        Fraction of cells with at least one corner.
    tilt_x_range_deg, tilt_y_range_deg : float
    size_min, size_max : float
    pose_rotation_spread_deg, pose_translation_spread_m : float or None
        Known-pose mode only: largest angle between two tracked orientations
        (approximated as twice the largest angle from their mean) and the
        diagonal of the tracked positions' bounding box.
    progress : dict
        Axis name -> progress in [0, 1].
    advice : tuple of str
        What to do next, most useful first.
    """

    n_views: int
    grid_hits: np.ndarray
    grid_fraction: float
    tilt_x_range_deg: float
    tilt_y_range_deg: float
    size_min: float
    size_max: float
    pose_rotation_spread_deg: float | None
    pose_translation_spread_m: float | None
    progress: dict
    advice: tuple

    @property
    def complete(self) -> bool:
        """Every axis at full progress."""
        return all(p >= 1.0 for p in self.progress.values())

    def to_dict(self) -> dict:
        """JSON-able summary."""
        return {
            "n_views": self.n_views,
            "grid_fraction": self.grid_fraction,
            "grid_hits": self.grid_hits.tolist(),
            "tilt_x_range_deg": self.tilt_x_range_deg,
            "tilt_y_range_deg": self.tilt_y_range_deg,
            "size_min": self.size_min,
            "size_max": self.size_max,
            "pose_rotation_spread_deg": self.pose_rotation_spread_deg,
            "pose_translation_spread_m": self.pose_translation_spread_m,
            "progress": dict(self.progress),
            "advice": list(self.advice),
        }


def grid_hits(image_points: Sequence[np.ndarray], image_size: ImageSize, grid: tuple[int, int] = (6, 4)) -> np.ndarray:
    """Corner count per image cell, ``(rows, cols)`` array for a ``(cols, rows)`` grid."""
    cols, rows = grid
    width, height = image_size
    hits = np.zeros((rows, cols), dtype=np.int64)
    if not len(image_points):
        return hits
    uv = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in image_points])
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < height - 0.5)
    uv = uv[inside]
    c = np.clip(((uv[:, 0] + 0.5) * cols / width).astype(np.int64), 0, cols - 1)
    r = np.clip(((uv[:, 1] + 0.5) * rows / height).astype(np.int64), 0, rows - 1)
    np.add.at(hits, (r, c), 1)
    return hits


def _region_advice(covered: np.ndarray, camera_moves: bool = False) -> list[tuple[float, str]]:
    """(fraction covered, advice) for each third of the image that is mostly empty."""
    verb = "aim the camera so the board covers" if camera_moves else "cover"
    rows, cols = covered.shape
    col_centres = (np.arange(cols) + 0.5) / cols
    row_centres = (np.arange(rows) + 0.5) / rows
    regions = []
    for name, mask in (
        ("left third", col_centres < 1 / 3),
        ("right third", col_centres > 2 / 3),
        ("middle third (left to right)", (col_centres >= 1 / 3) & (col_centres <= 2 / 3)),
    ):
        if mask.any():
            regions.append((float(covered[:, mask].mean()), f"{verb} the {name} of the image"))
    for name, mask in (
        ("top third", row_centres < 1 / 3),
        ("bottom third", row_centres > 2 / 3),
        ("middle third (top to bottom)", (row_centres >= 1 / 3) & (row_centres <= 2 / 3)),
    ):
        if mask.any():
            regions.append((float(covered[mask, :].mean()), f"{verb} the {name} of the image"))
    return sorted(r for r in regions if r[0] < 0.5)


def _pose_spread(poses: Sequence[np.ndarray]) -> tuple[float, float]:
    from scipy.spatial.transform import Rotation

    rotations = Rotation.from_matrix(np.stack([np.asarray(T)[:3, :3] for T in poses]))
    mean = rotations.mean()
    radius = float(np.max((mean.inv() * rotations).magnitude()))
    positions = np.stack([np.asarray(T)[:3, 3] for T in poses])
    diagonal = float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0)))
    return math.degrees(2.0 * radius), diagonal


#: Advice when the board moves (a static camera) ...
_BOARD_MOVES = {
    "borders": "move the board so its corners reach the image borders and corners",
    "tilt_x": "tilt the board more: turn it left and right (about its vertical axis)",
    "tilt_y": "tilt the board more: tip it towards and away from the camera (about its horizontal axis)",
    "closer": "move the board closer",
    "farther": "move the board farther away",
    "distances": "show the board at more distances, near and far",
    "rotate": "rotate the tracked target more",
}
#: ... and when the camera moves around a fixed board (camera_mount: tracked).
_CAMERA_MOVES = {
    "borders": "aim the camera so the board's corners reach the image borders and corners",
    "tilt_x": "tilt the camera more: look at the board from its left and from its right",
    "tilt_y": "tilt the camera more: look at the board from above and from below",
    "closer": "move the camera closer to the board",
    "farther": "move the camera farther from the board",
    "distances": "view the board from more distances, near and far",
    "rotate": "rotate the camera (the tracked frame) more",
}


def compute_coverage(
    image_size: ImageSize,
    image_points: Sequence[np.ndarray],
    geometries: Sequence[ViewGeometry],
    poses: Sequence[np.ndarray] | None = None,
    goals: CoverageGoals = CoverageGoals(),
) -> Coverage:
    """Coverage and advice for the views of one image size.

    Parameters
    ----------
    image_size : tuple of int
        ``(width, height)``.
    image_points : sequence of (N_i, 2) arrays
        Corners of each accepted view.
    geometries : sequence of ViewGeometry
        :func:`view_geometry` of each view (the session caches them).
    poses : sequence of (4, 4) arrays, optional
        ``T_world_tracked`` of each view (known-pose mode); adds the
        ``pose_spread`` axis.
    goals : CoverageGoals
    """
    hits = grid_hits(image_points, image_size, goals.grid)
    covered = hits > 0
    grid_fraction = float(covered.mean())
    n = len(geometries)
    advice: list[str] = []
    progress: dict[str, float] = {}

    progress["grid"] = min(1.0, grid_fraction / goals.min_grid_fraction) if goals.min_grid_fraction > 0 else 1.0
    if n == 0:
        empty = Coverage(
            0,
            hits,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            None,
            None,
            {"grid": 0.0, "tilt": 0.0, "distance": 0.0, **({"pose_spread": 0.0} if poses is not None else {})},
            ("point the camera at the whole target",)
            if goals.camera_moves
            else ("show the whole target to the camera",),
        )
        return empty
    words = _CAMERA_MOVES if goals.camera_moves else _BOARD_MOVES
    if progress["grid"] < 1.0:
        advice.extend(text for _fraction, text in _region_advice(covered, goals.camera_moves)[:2])
        if not advice:
            advice.append(words["borders"])

    tilt_x = np.array([g.tilt_x_deg for g in geometries])
    tilt_y = np.array([g.tilt_y_deg for g in geometries])
    range_x = float(tilt_x.max() - tilt_x.min())
    range_y = float(tilt_y.max() - tilt_y.min())
    progress["tilt"] = 0.5 * (min(1.0, range_x / goals.tilt_range_deg) + min(1.0, range_y / goals.tilt_range_deg))
    if range_x < goals.tilt_range_deg:
        advice.append(words["tilt_x"])
    if range_y < goals.tilt_range_deg:
        advice.append(words["tilt_y"])

    sizes = np.array([g.size for g in geometries])
    size_min, size_max = float(sizes.min()), float(sizes.max())
    progress["distance"] = min(1.0, (size_max - size_min) / goals.size_range)
    if progress["distance"] < 1.0:
        if size_max < goals.near_size:
            advice.append(
                f"{words['closer']} (it spans at most {100 * size_max:.0f} % of the image; "
                f"aim for {100 * goals.near_size:.0f} %)"
            )
        elif size_min > goals.far_size:
            advice.append(
                f"{words['farther']} (it spans at least {100 * size_min:.0f} % of the image; "
                f"aim for {100 * goals.far_size:.0f} %)"
            )
        else:
            advice.append(words["distances"])

    rotation_spread = translation_spread = None
    if poses is not None:
        if len(poses) >= 1:
            rotation_spread, translation_spread = _pose_spread(poses)
        progress["pose_spread"] = min(1.0, (rotation_spread or 0.0) / goals.pose_rotation_spread_deg)
        if progress["pose_spread"] < 1.0:
            advice.append(
                f"{words['rotate']} (its orientations span {rotation_spread or 0.0:.0f} degrees; "
                f"aim for {goals.pose_rotation_spread_deg:.0f})"
            )
    return Coverage(
        n,
        hits,
        grid_fraction,
        range_x,
        range_y,
        size_min,
        size_max,
        rotation_spread,
        translation_spread,
        progress,
        tuple(advice),
    )


# ----------------------------------------------------------------------------- rendering

_UNCOVERED_RGB = np.array([96, 24, 24], dtype=np.uint8)
_COVERED_RGB = np.array([16, 48, 16], dtype=np.uint8)
_GRID_RGB = (90, 90, 90)
_OUTLINE_RGB = (60, 140, 200)
_CORNER_RGB = np.array([255, 230, 40], dtype=np.uint8)


def render_coverage_image(
    image_size: ImageSize,
    views: Sequence,
    downscale: int = 4,
    grid: tuple[int, int] = (6, 4),
    geometries: Sequence[ViewGeometry] | None = None,
) -> np.ndarray:
    """A picture of the coverage, for the node's ``~/coverage`` image topic.

    Uncovered grid cells are shaded red, covered ones dark green; every accepted
    corner is a yellow dot and each view's board outline a blue quadrilateral.

    Parameters
    ----------
    image_size : tuple of int
        ``(width, height)`` of the camera image.
    views : sequence
        Objects with ``image_points`` ``(N, 2)`` (e.g. :class:`~camcal_ros.core.observations.View`).
    downscale : int
        Output is ``ceil(height / downscale) x ceil(width / downscale)`` (1 = full size).
    grid : tuple of int
        ``(columns, rows)`` of the coverage grid.
    geometries : sequence of ViewGeometry, optional
        Board outlines to draw (skipped if not given).

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        RGB (``rgb8``), numpy row/column order.
    """
    import cv2

    if int(downscale) < 1:
        raise CalibrationError(f"downscale must be >= 1, got {downscale}")
    scale = 1.0 / int(downscale)
    width, height = int(image_size[0]), int(image_size[1])
    out_w, out_h = max(1, math.ceil(width * scale)), max(1, math.ceil(height * scale))
    cols, rows = grid
    hits = grid_hits([v.image_points for v in views], (width, height), grid)

    # cell shading: expand the (rows, cols) table to pixels by index lookup
    cell_r = np.minimum((np.arange(out_h) * rows) // out_h, rows - 1)
    cell_c = np.minimum((np.arange(out_w) * cols) // out_w, cols - 1)
    covered = (hits > 0)[cell_r[:, None], cell_c[None, :]]
    image = np.where(covered[..., None], _COVERED_RGB, _UNCOVERED_RGB).astype(np.uint8)

    for c in range(1, cols):
        x = int(round(c * out_w / cols))
        cv2.line(image, (x, 0), (x, out_h - 1), _GRID_RGB, 1)
    for r in range(1, rows):
        y = int(round(r * out_h / rows))
        cv2.line(image, (0, y), (out_w - 1, y), _GRID_RGB, 1)

    if geometries:
        quads = [
            np.round((g.outer_corners + 0.5) * scale - 0.5).astype(np.int32).reshape(-1, 1, 2)
            for g in geometries
            if np.all(np.isfinite(g.outer_corners))
        ]
        if quads:
            cv2.polylines(image, quads, True, _OUTLINE_RGB, 1)

    if views:
        uv = np.concatenate([np.asarray(v.image_points, dtype=np.float64).reshape(-1, 2) for v in views])
        px = np.round((uv + 0.5) * scale - 0.5).astype(np.int64)
        keep = (px[:, 0] >= 0) & (px[:, 0] < out_w) & (px[:, 1] >= 0) & (px[:, 1] < out_h)
        image[px[keep, 1], px[keep, 0]] = _CORNER_RGB
    return image
