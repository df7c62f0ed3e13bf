"""Order the found features so that their ids follow the printed target.

OpenCV returns a chessboard's corners and a circle grid's centres in one of
the orderings the pattern allows (mirrored, or turned by half or quarter
turns). The functions here pick the ordering stated in the Notes of
:func:`camcal_ros.core.detection.detect`: right-handed (seen from the printed
side, image ``x cross y`` > 0 with ``v`` pointing down), the turn fixed by
a chessboard's square colours or an asymmetric circle grid's lattice where
they tell the turns apart, else by the target's ``+x`` axis pointing most to
the right of the image.

Grids are ``(rows, cols, 2)`` arrays of pixels ``(u, v)``; the flat forms are
``(rows*cols, 2)``, row-major.
"""

from __future__ import annotations

import functools

import numpy as np

from .corner_refinement import _fit_homography, _homography_jacobian
from .targets import Chessboard, CircleGrid


def _right_handed(grid: np.ndarray) -> np.ndarray:
    """Flip the columns of a ``(rows, cols, 2)`` grid whose ordering is mirrored.

    The target frame (x along a row, y down the rows, z into the board) seen from
    its printed side has image ``x cross y`` > 0 (image v points down).
    """
    ex = (grid[:, -1] - grid[:, 0]).sum(axis=0)
    ey = (grid[-1, :] - grid[0, :]).sum(axis=0)
    if ex[0] * ey[1] - ex[1] * ey[0] < 0:
        return grid[:, ::-1]
    return grid


def _turns(grid: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """The re-orderings of a ``(rows, cols, ...)`` grid by quarter turns that keep its shape."""
    ks = (0, 1, 2, 3) if grid.shape[0] == grid.shape[1] else (0, 2)
    # np.rot90 with k turns the index grid counter-clockwise (as printed, y down: clockwise)
    return [(k, np.rot90(grid, k, axes=(0, 1))) for k in ks]


def _x_axis_rightness(grid: np.ndarray) -> float:
    ex = np.mean(grid[:, -1] - grid[:, 0], axis=0)
    return float(ex[0] / (np.hypot(ex[0], ex[1]) + 1e-12))


_OFFSETS_3x3 = np.array([(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1)], dtype=np.int64).T


def _sample(gray: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Mean grey value in a 3x3 neighbourhood of each point (clipped to the image)."""
    h, w = gray.shape
    at = np.rint(uv).astype(np.int64)
    np.clip(at, 1, (w - 2, h - 2), out=at)
    flat = at[:, 1] * w + at[:, 0]
    return np.ascontiguousarray(gray).ravel()[flat[:, None] + (_OFFSETS_3x3[0] * w + _OFFSETS_3x3[1])].mean(axis=1)


@functools.lru_cache(maxsize=16)
def _square_colour_weights(rows: int, cols: int) -> tuple[tuple[int, ...], np.ndarray]:
    """``(turns, W (K, (rows-1)*(cols-1)))``: ``W[k] @ colour`` is the darkness test of turn ``k``.

    In the ordering turned by ``k`` quarter turns the square after inner corner
    ``(i, j)`` is black when ``i + j`` is even: ``W[k]`` averages the squares
    that should be white minus those that should be black, in the unturned order.
    """
    turns = (0, 1, 2, 3) if rows == cols else (0, 2)
    index = np.arange((rows - 1) * (cols - 1)).reshape(rows - 1, cols - 1)
    weights = np.zeros((len(turns), index.size))
    for n, k in enumerate(turns):
        turned = np.rot90(index, k, axes=(0, 1))
        i, j = np.indices(turned.shape)
        white = (i + j) % 2 == 1
        weights[n, turned[white]] = 1.0 / np.count_nonzero(white)
        weights[n, turned[~white]] = -1.0 / np.count_nonzero(~white)
    weights.setflags(write=False)
    return turns, weights


def _orient_chessboard(gray: np.ndarray, corners: np.ndarray, board: Chessboard) -> np.ndarray:
    """Reorder OpenCV's ``(rows*cols, 2)`` corners to the guarantee stated in
    :func:`~camcal_ros.core.detection.detect`."""
    grid = _right_handed(corners.reshape(board.rows, board.cols, 2))
    # colour of each inner square, sampled at the mean of its four corners
    centres = 0.25 * (grid[:-1, :-1] + grid[:-1, 1:] + grid[1:, :-1] + grid[1:, 1:])
    colour = _sample(gray, centres.reshape(-1, 2))
    turns, weights = _square_colour_weights(board.rows, board.cols)
    darkness = weights @ colour
    # orderings whose colours fit as well as the best one are indistinguishable
    best = darkness.max()
    tied = [n for n in range(len(turns)) if darkness[n] >= best - 1e-6 * (abs(best) + 1)]
    if len(tied) == 1:
        chosen = np.rot90(grid, turns[tied[0]], axes=(0, 1))
    else:
        chosen = max((np.rot90(grid, turns[n], axes=(0, 1)) for n in tied), key=_x_axis_rightness)
    return chosen.reshape(-1, 2)


def _orient_circles(centres: np.ndarray, grid_target: CircleGrid) -> np.ndarray | None:
    """Make a circle grid's ordering right-handed and, where the pattern is
    symmetric, pick the turn whose ``+x`` axis points most to the right.
    None if an asymmetric grid's ordering cannot be made right-handed."""
    rows, cols = grid_target.rows, grid_target.cols
    grid = centres.reshape(rows, cols, 2)
    if not grid_target.asymmetric:
        grid = _right_handed(grid)
        return max(_turns(grid), key=lambda kt: _x_axis_rightness(kt[1]))[1].reshape(-1, 2)
    # Asymmetric: the object point lattice itself fixes the ordering up to a
    # half turn when rows is even; check handedness with the true geometry.
    obj = grid_target.object_points[:, :2]
    candidates = [grid.reshape(-1, 2)]
    if rows % 2 == 0:
        candidates.append(grid[::-1, ::-1].reshape(-1, 2))
    good = []
    for cand in candidates:
        H = _fit_homography(obj, cand)
        if H is None:
            continue
        # orientation-preserving plane-to-image map: det of the 2x2 affine part
        # evaluated at the board centre is positive
        J = _homography_jacobian(H, obj.mean(axis=0))
        if np.linalg.det(J) > 0:
            good.append(cand)
    if not good:
        return None  # a mirrored ordering would give a pose behind the board
    return max(good, key=lambda c: _x_axis_rightness(c.reshape(rows, cols, 2)))
