"""Geometric consistency of refined lattice corners: find the gross ones, re-refine or drop them.

A corner that ``cornerSubPix`` pulled onto the wrong point (its window reached
into the neighbouring square on a blurred board of small squares, a specular
highlight, a fold in the paper) can sit several pixels off while looking like
any other corner. Its neighbours say where it should be: the board is flat,
so over a few squares the plane-to-image map is a homography up to lens
distortion, which bends the lattice only slowly.

For each corner ``i`` at lattice cell ``c_i = (col, row)``:

1. fit a homography ``H_i`` from the cells of its found neighbours within
   ``_REACH`` cells (a 5x5 block, the corner itself and already flagged
   corners left out; at least ``_MIN_NEIGHBOURS`` of them) to their image
   points: normalised DLT (Hartley-Zisserman alg. 4.2), cells taken relative
   to ``c_i`` and pixels relative to the corner, divided by the local spacing;
2. the residual ``r_i = |uv_i - H_i c_i|`` (px) is the corner's disagreement
   with its neighbours;
3. a corner is *gross* if ``r_i > max(_K_SIGMA * s, _FLOOR_FRACTION * spacing_i,
   _FLOOR_PX)``, with ``s`` the robust (1.4826 x median) scale of all residuals:
   the floor keeps distortion and noise of a good board from flagging anything.

Gross corners are flagged worst first, one round at a time (a gross corner
also spoils its neighbours' predictions, so the others are judged again
without it). Each flagged corner is then refined again by the caller, from the
predicted position with a smaller window; it is kept if it now agrees with its
neighbours, and dropped otherwise.

All positions are pixels ``(u, v)`` of the full-resolution image; ``cells`` are
``(M, 2)`` integer lattice coordinates ``(col, row)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .corner_refinement import _lattice_neighbour_distance

#: neighbours within this many lattice steps (a (2R+1)^2 block) predict a corner
_REACH = 2
#: fewest neighbours a prediction is made from (a homography needs 4; more
#: average the neighbours' own noise down)
_MIN_NEIGHBOURS = 6
#: a residual beyond this many robust sigmas of the board's residuals is gross ...
_K_SIGMA = 6.0
#: ... provided it is also beyond this fraction of the local corner spacing ...
_FLOOR_FRACTION = 0.02
#: ... and beyond this many pixels (noise and distortion of good boards stay below)
_FLOOR_PX = 0.3
#: at most this fraction of a board's corners are flagged: beyond it the board,
#: not some corners, is in doubt, and the corners are returned as found
_MAX_FLAGGED_FRACTION = 0.25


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


def _neighbour_table(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(index (M, K), present (M, K))`` of each corner's neighbours at :data:`_OFFSETS`."""
    cells = np.asarray(cells, dtype=np.int64)
    origin = cells.min(axis=0) - _REACH
    c, r = (cells - origin).T
    grid = np.full((r.max() + _REACH + 1, c.max() + _REACH + 1), -1, dtype=np.int64)
    grid[r, c] = np.arange(len(cells))
    index = grid[r[:, None] + _OFFSETS[None, :, 1], c[:, None] + _OFFSETS[None, :, 0]]
    present = index >= 0
    return np.where(present, index, 0), present


def predict_from_neighbours(
    uv: np.ndarray, cells: np.ndarray, usable: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Where each corner's lattice neighbours put it: ``(predicted (M, 2) px, residual (M,) px)``.

    ``usable`` (M,) bool: corners that may serve as neighbours (default all).
    Both are NaN where fewer than :data:`_MIN_NEIGHBOURS` usable neighbours
    are found or their cells fix no homography.
    """
    uv = np.asarray(uv, dtype=np.float64)
    m = len(uv)
    usable = np.ones(m, dtype=bool) if usable is None else np.asarray(usable, dtype=bool)
    index, present = _neighbour_table(cells)
    present &= usable[index]
    spacing = _lattice_neighbour_distance(uv, cells)  # (M,) px
    spacing = np.where(np.isfinite(spacing) & (spacing > 0), spacing, 1.0)
    # neighbours in a frame centred on the corner: cells relative, pixels relative / spacing
    k = len(_OFFSETS)
    a = np.broadcast_to(_OFFSETS.astype(np.float64), (m, k, 2))  # (M, K, 2) cells
    b = (uv[index] - uv[:, None, :]) / spacing[:, None, None]  # (M, K, 2)
    # DLT rows (Hartley-Zisserman eq. 4.3), zeroed for absent neighbours, solved
    # through the 9x9 normal matrix of each corner
    A = np.zeros((m, k, 2, 9))
    A[:, :, 0, 0:2], A[:, :, 0, 2] = a, 1.0
    A[:, :, 0, 6:8], A[:, :, 0, 8] = -b[..., :1] * a, -b[..., 0]
    A[:, :, 1, 3:5], A[:, :, 1, 5] = a, 1.0
    A[:, :, 1, 6:8], A[:, :, 1, 8] = -b[..., 1:] * a, -b[..., 1]
    A = (A * present[..., None, None]).reshape(m, 2 * k, 9)
    eigenvalues, vectors = np.linalg.eigh(np.einsum("mki,mkj->mij", A, A))
    h = vectors[:, :, 0].reshape(m, 3, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = h[:, :2, 2] / h[:, 2:3, 2] * spacing[:, None]  # H (0, 0, 1): the corner's own cell
    ok = (present.sum(axis=1) >= _MIN_NEIGHBOURS) & (eigenvalues[:, 1] > 1e-10 * eigenvalues[:, -1])
    ok &= np.all(np.isfinite(offset), axis=1)
    predicted = np.where(ok[:, None], uv + offset, np.nan)
    residual = np.where(ok, np.sqrt((offset**2).sum(axis=1)), np.nan)
    return predicted, residual


def check_corners(
    uv: np.ndarray,
    cells: np.ndarray,
    refine_again: Callable[[np.ndarray, np.ndarray], np.ndarray],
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
    """
    uv = np.asarray(uv, dtype=np.float64)
    m = len(uv)
    flagged = np.zeros(m, dtype=bool)
    spacing = _lattice_neighbour_distance(uv, cells)
    threshold = np.inf
    for _ in range(max(1, int(_MAX_FLAGGED_FRACTION * m))):
        _, r = predict_from_neighbours(uv, cells, ~flagged)
        good = np.isfinite(r) & ~flagged
        if not np.any(good):
            break
        scale = 1.4826 * float(np.median(r[good]))
        limit = np.maximum(max(_K_SIGMA * scale, _FLOOR_PX), _FLOOR_FRACTION * spacing)
        over = good & (r > limit)
        if not np.any(over):
            threshold = float(np.median(limit))
            break
        worst = int(np.argmax(np.where(over, r / limit, -np.inf)))
        flagged[worst] = True
        threshold = float(np.median(limit))
    if not np.any(flagged) or np.count_nonzero(flagged) > _MAX_FLAGGED_FRACTION * m:
        keep = np.ones(m, dtype=bool)
        empty = np.zeros(0, dtype=np.int64)
        return ConsistencyResult(uv, keep, empty, empty, threshold if np.isfinite(threshold) else float("nan"))
    rows = np.flatnonzero(flagged)
    seeds, _ = predict_from_neighbours(uv, cells, ~flagged)
    seeds = np.where(np.isfinite(seeds[rows]), seeds[rows], uv[rows])
    retried = np.asarray(refine_again(seeds, rows), dtype=np.float64).reshape(-1, 2)
    candidate = uv.copy()
    candidate[rows] = retried
    _, r = predict_from_neighbours(candidate, cells, ~flagged)
    limit = np.maximum(threshold, _FLOOR_FRACTION * spacing[rows])
    fixed = np.isfinite(r[rows]) & (r[rows] <= limit)
    out = uv.copy()
    out[rows[fixed]] = retried[fixed]
    keep = np.ones(m, dtype=bool)
    keep[rows[~fixed]] = False
    return ConsistencyResult(out[keep], keep, rows[fixed], rows[~fixed], threshold)
