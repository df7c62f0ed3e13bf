"""Geometric consistency of refined lattice corners: find the gross ones, re-refine or drop them.

A corner that ``cornerSubPix`` pulled onto the wrong point (its window reached
into the neighbouring square on a blurred board of small squares, a specular
highlight, a fold in the paper) can sit several pixels off while looking like
any other corner. Its neighbours say where it should be: the board is flat,
so over a few squares the plane-to-image map is a homography up to lens
distortion, which bends the lattice only slowly.

For each corner ``i`` at lattice cell ``c_i = (col, row)``:

1. fit a quadratic map from the cells of its found neighbours within
   ``_REACH`` cells (a 5x5 block, the corner itself and already flagged
   corners left out; at least ``_MIN_NEIGHBOURS`` of them), taken relative to
   ``c_i``, to their image points (least squares, 6 terms per coordinate). On
   the symmetric block the odd (cubic) terms of perspective and distortion
   cancel at the centre, so the prediction errs only at fourth order; a
   homography over the same block misses the lens's curvature (0.6 px median
   on the OpenCV sample images, against 0.25 px for the quadratic, about
   what their corner noise alone gives);
2. the residual ``r_i = |uv_i - q_i(c_i)|`` (px) is the corner's disagreement
   with its neighbours;
3. a corner is *gross* if ``r_i > max(_K_SIGMA * s, _FLOOR_FRACTION * spacing_i,
   _FLOOR_PX)``, with ``s`` the robust (1.4826 x median) scale of all residuals,
   capped at ``_MAX_SCALE_PER_SPACING`` x the spacing (a board most of whose
   corners are off must not raise its own threshold): the floor keeps
   distortion and noise of a good board from flagging anything.

Gross corners are flagged in rounds, in each the worst corner of every
neighbourhood only (a gross corner also spoils its neighbours' predictions, so
they are judged again without it in the next round). Each flagged corner is then refined again by the caller, from the
predicted position with a smaller window; it is kept if it now agrees with its
neighbours, and dropped otherwise.

All positions are pixels ``(u, v)`` of the full-resolution image; ``cells`` are
``(M, 2)`` integer lattice coordinates ``(col, row)``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .corner_refinement import _lattice_neighbour_distance, _median

#: neighbours within this many lattice steps (a (2R+1)^2 block) predict a corner
_REACH = 2
#: fewest neighbours a prediction is made from (the quadratic has 6 terms; a
#: board corner has 8 in its quarter of the block)
_MIN_NEIGHBOURS = 8
#: a residual beyond this many robust sigmas of the board's residuals is gross ...
_K_SIGMA = 4.5
#: ... provided it is also beyond this fraction of the local corner spacing ...
_FLOOR_FRACTION = 0.02
#: ... and beyond this many pixels (noise and distortion of good boards stay below)
_FLOOR_PX = 0.3
#: the robust sigma is capped at this fraction of the corner spacing: the
#: residuals of good boards stay below it (OpenCV samples: 0.01 of the spacing,
#: the fisheye webcam's paper board 0.036), those of a board whose corners
#: cornerSubPix dragged into the neighbouring squares reach 0.4
_MAX_SCALE_PER_SPACING = 0.05
#: rounds of flagging (each flags the worst corner of every neighbourhood)
_MAX_ROUNDS = 8


@dataclass(frozen=True)
class ConsistencyResult:
    """Outcome of :func:`check_corners`: ``uv`` (M', 2) and ``keep`` (M,) bool
    (the rows of the input kept, in input order), the input rows ``rerefined``
    (refined again and kept) and ``dropped``, and the residual threshold used (px)."""

    uv: np.ndarray
    keep: np.ndarray
    rerefined: np.ndarray
    dropped: np.ndarray
    threshold_px: float


def _block_offsets(reach: int) -> np.ndarray:
    d = np.arange(-reach, reach + 1)
    dc, dr = np.meshgrid(d, d)
    off = np.column_stack([dc.ravel(), dr.ravel()])
    return off[np.any(off != 0, axis=1)]  # (K, 2), the centre left out


_OFFSETS = _block_offsets(_REACH)
#: (K, 6) quadratic basis [1, c, r, c^2, c r, r^2] at the neighbour offsets (cells)
_BASIS = np.column_stack(
    [
        np.ones(len(_OFFSETS)),
        _OFFSETS[:, 0],
        _OFFSETS[:, 1],
        _OFFSETS[:, 0] ** 2,
        _OFFSETS[:, 0] * _OFFSETS[:, 1],
        _OFFSETS[:, 1] ** 2,
    ]
).astype(np.float64)
_BASIS_OUTER = np.einsum("ki,kj->kij", _BASIS, _BASIS).reshape(len(_OFFSETS), 36)
#: (K, 2R+1) one-hot column and row offsets of the neighbours
_COLUMN_OF = (_OFFSETS[:, 0:1] == np.arange(-_REACH, _REACH + 1)).astype(np.float64)
_ROW_OF = (_OFFSETS[:, 1:2] == np.arange(-_REACH, _REACH + 1)).astype(np.float64)


@functools.lru_cache(maxsize=64)
def _cached_neighbour_table(cells_bytes: bytes, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(index (M, K), present (M, K))`` of each corner's neighbours at :data:`_OFFSETS`
    (cached, read-only: a board's cells are the same in every view)."""
    cells = np.frombuffer(cells_bytes, dtype=np.int64).reshape(m, 2)
    origin = cells.min(axis=0) - _REACH
    c, r = (cells - origin).T
    grid = np.full((r.max() + _REACH + 1, c.max() + _REACH + 1), -1, dtype=np.int64)
    grid[r, c] = np.arange(len(cells))
    index = grid[r[:, None] + _OFFSETS[None, :, 1], c[:, None] + _OFFSETS[None, :, 0]]
    present = index >= 0
    index = np.where(present, index, 0)
    index.setflags(write=False)
    present.setflags(write=False)
    return index, present


def predict_from_neighbours(
    uv: np.ndarray, cells: np.ndarray, usable: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Where each corner's lattice neighbours put it: ``(predicted (M, 2) px, residual (M,) px)``.

    ``usable`` (M,) bool: corners that may serve as neighbours (default all).
    Both are NaN where fewer than :data:`_MIN_NEIGHBOURS` usable neighbours
    are found or they fix no quadratic (collinear).
    """
    uv = np.asarray(uv, dtype=np.float64)
    if usable is not None:
        usable = np.asarray(usable, dtype=bool)
        if np.all(usable):
            usable = None
    return _predict(uv, _cells_key(cells), usable)


def _cells_key(cells: np.ndarray) -> bytes:
    """The cache key of a board's lattice cells."""
    return np.ascontiguousarray(cells, dtype=np.int64).tobytes()


def _predict(uv: np.ndarray, key: bytes, usable: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`predict_from_neighbours` for ``uv`` (M, 2) float64, cells given by their
    ``key``, ``usable`` (M,) bool or None for all."""
    m = len(uv)
    if usable is None:
        columns, weights = _cached_full_operator(key, m)
    else:
        index, present = _cached_neighbour_table(key, m)
        columns, weights = _prediction_operator(index, present & usable[index])
    predicted = np.einsum("mk,mkd->md", weights, uv[columns])  # NaN rows where no prediction
    d = predicted - uv
    return predicted, np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)


def _prediction_operator(index: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The neighbours' prediction as a linear map: ``(columns (M, K+1), weights (M, K+1))``
    with ``predicted[i] = sum_k weights[i, k] uv[columns[i, k]]``.

    The least-squares quadratic's value at the corner's own cell (its constant
    term) is a fixed combination of the neighbours' offsets ``uv[j] - uv[i]``:
    row 0 of ``N^-1 B^T W`` (``N = B^T W B`` the normal matrix, ``B`` the
    quadratic basis at the cell offsets, ``W`` the 0/1 weights of the usable
    neighbours). The weights depend on which neighbours are usable, never on
    where they are imaged, so one map serves every view of a board. The last
    column is the corner itself (weight ``1 - sum`` of the others); rows
    without a well-posed quadratic are NaN.
    """
    m = len(index)
    w = present.astype(np.float64)  # (M, K) weights: 1 for a usable neighbour
    N = (w @ _BASIS_OUTER).reshape(m, 6, 6)
    # a well-posed quadratic needs its neighbours on 3 or more columns and rows
    ok = present.sum(axis=1) >= _MIN_NEIGHBOURS
    ok &= ((w @ _COLUMN_OF) > 0).sum(axis=1) >= 3
    ok &= ((w @ _ROW_OF) > 0).sum(axis=1) >= 3
    N[~ok] = np.eye(6)
    first_row = np.linalg.solve(N, np.broadcast_to(_UNIT_CONSTANT, (m, 6, 1)))[:, :, 0]  # (M, 6), N symmetric
    c = w * (first_row @ _BASIS.T)  # (M, K) weights of the neighbours' offsets
    weights = np.empty((m, c.shape[1] + 1))
    weights[:, :-1] = c
    weights[:, -1] = 1.0 - c.sum(axis=1)
    weights[~ok] = np.nan
    columns = np.empty(weights.shape, dtype=np.int64)
    columns[:, :-1] = index
    columns[:, -1] = np.arange(m)
    return columns, weights


_UNIT_CONSTANT = np.eye(6)[:, :1]  # (6, 1): selects the constant term of the quadratic


@functools.lru_cache(maxsize=64)
def _cached_full_operator(cells_bytes: bytes, m: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_prediction_operator` with every corner usable (cached, read-only):
    the map every clean view of a board uses."""
    index, present = _cached_neighbour_table(cells_bytes, m)
    columns, weights = _prediction_operator(index, present)
    columns.setflags(write=False)
    weights.setflags(write=False)
    return columns, weights


def check_corners(
    uv: np.ndarray,
    cells: np.ndarray,
    refine_again: Callable[[np.ndarray, np.ndarray], np.ndarray],
    spacing_px: np.ndarray | None = None,
) -> ConsistencyResult:
    """Flag corners that disagree with their lattice neighbours; re-refine or drop them.

    Parameters
    ----------
    uv : (M, 2) float64
        Refined corners, pixels.
    cells : (M, 2) int
        Their lattice cells ``(col, row)``.
    refine_again : callable
        ``refine_again(seeds (K, 2) px, rows (K,) int) -> (K, 2) px``: the corners
        ``rows`` refined again from ``seeds`` (their predicted positions), with
        a smaller window than the first time.
    spacing_px : (M,) float64, optional
        Each corner's distance to its nearest lattice neighbour, px
        (:func:`~camcal_ros.core.corner_refinement._lattice_neighbour_distance`
        of ``uv``; computed here if None).
    """
    uv = np.asarray(uv, dtype=np.float64)
    m = len(uv)
    key = _cells_key(cells)
    flagged = np.zeros(m, dtype=bool)
    spacing = _lattice_neighbour_distance(uv, cells) if spacing_px is None else np.asarray(spacing_px)
    median_spacing = _median(spacing)
    index, present = _cached_neighbour_table(key, m)
    threshold = float("nan")
    for round_ in range(_MAX_ROUNDS):
        _, r = _predict(uv, key, ~flagged if round_ else None)  # nothing flagged before round 1
        good = np.isfinite(r)
        if round_:
            good &= ~flagged
        if not np.any(good):
            break
        # robust sigma of the residuals, but no larger than a usable board's: when
        # most corners are off, the median says nothing about the good ones
        scale = 1.4826 * _median(r[good])
        scale = min(scale, _MAX_SCALE_PER_SPACING * median_spacing)
        limit = np.maximum(max(_K_SIGMA * scale, _FLOOR_PX), _FLOOR_FRACTION * spacing)
        threshold = _median(limit)
        ratio = np.where(good, r / limit, 0.0)
        over = ratio > 1.0
        if not np.any(over):
            break  # the clean view's way out: one prediction, no corner beyond its limit
        # flag, per round, the corners that are worst among their neighbours: a
        # gross corner inflates its neighbours' residuals, which are judged again
        # without it in the next round
        neighbour_worst = np.where(present & ~flagged[index], ratio[index], 0.0).max(axis=1)
        flagged |= over & (ratio >= neighbour_worst)
    if not np.any(flagged):
        empty = np.zeros(0, dtype=np.int64)
        return ConsistencyResult(uv, np.ones(m, dtype=bool), empty, empty, threshold)
    rows = np.flatnonzero(flagged)
    seeds, _ = _predict(uv, key, ~flagged)
    seeds = np.where(np.isfinite(seeds[rows]), seeds[rows], uv[rows])
    retried = np.asarray(refine_again(seeds, rows), dtype=np.float64).reshape(-1, 2)
    candidate = uv.copy()
    candidate[rows] = retried
    _, r = _predict(candidate, key, ~flagged)
    limit = np.maximum(threshold, _FLOOR_FRACTION * spacing[rows])
    fixed = np.isfinite(r[rows]) & (r[rows] <= limit)
    out = uv.copy()
    out[rows[fixed]] = retried[fixed]
    keep = np.ones(m, dtype=bool)
    keep[rows[~fixed]] = False
    return ConsistencyResult(out[keep], keep, rows[fixed], rows[~fixed], threshold)
