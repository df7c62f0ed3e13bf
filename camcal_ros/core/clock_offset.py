"""How far the tracker's clock is from the camera's, estimated from the data.

A tracker whose stamps run late by ``d`` seconds (another clock, a transport
delay stamped on arrival) pairs each image with the pose of ``d`` seconds
before: harmless while the target is held still, wrong while it moves, and the
solver then sees poses that disagree with the images far beyond tracker noise.
The target's motion shows the offset: its speed in the image (mean corner
motion, px/s) and its speed in the world (tracked position, m/s) rise and fall
together, so the lag that best aligns the two speed profiles is the offset.

:func:`estimate_pose_lag` resamples both speeds on a common grid (10 ms) and
takes the lag of the highest normalised cross-correlation within
``max_lag_s``. Units differ (px/s against m/s) and the image speed depends on
depth, but the *shape* over time is what the correlation compares. It needs
motion: with the target still, or too few samples, it says nothing (None).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["PoseLag", "estimate_pose_lag"]

#: Resampling step of the speed profiles, seconds.
GRID_S = 0.01
#: Lowest normalised correlation taken as evidence (below: motions unrelated, or none).
MIN_CORRELATION = 0.6
#: Fewest samples of each stream to try at all.
MIN_SAMPLES = 30


class PoseLag(NamedTuple):
    """``lag_s``: pose stamps minus image stamps for one instant (positive: poses are stamped late)."""

    lag_s: float
    correlation: float


def _speed(stamps_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t_s, speed)`` at the midpoints of consecutive samples (stamps strictly increasing)."""
    t = stamps_ns.astype(np.float64) * 1e-9
    dt = np.diff(t)
    keep = dt > 0
    speed = np.linalg.norm(np.diff(values, axis=0), axis=1)[keep] / dt[keep]
    return (0.5 * (t[1:] + t[:-1]))[keep], speed


def estimate_pose_lag(
    image_stamps_ns: np.ndarray,
    image_centroids_px: np.ndarray,
    pose_stamps_ns: np.ndarray,
    pose_positions_m: np.ndarray,
    max_lag_s: float = 1.0,
) -> PoseLag | None:
    """The lag of the pose stamps behind the image stamps, or None without evidence.

    Parameters
    ----------
    image_stamps_ns : (N,) int
        Stamps of images in which the target was detected, increasing.
    image_centroids_px : (N, 2) float
        Mean detected corner of each, pixels ``(u, v)``.
    pose_stamps_ns : (M,) int
        Stamps of the tracked poses, increasing.
    pose_positions_m : (M, 3) float
        Tracked positions (world frame), metres.
    max_lag_s : float
        Largest lag looked for, either way, seconds.

    Returns
    -------
    PoseLag or None
        ``lag_s`` rounded to the grid (10 ms); None when either stream has fewer
        than :data:`MIN_SAMPLES` samples, the target hardly moved, or no lag
        correlates above :data:`MIN_CORRELATION`.
    """
    image_stamps_ns = np.asarray(image_stamps_ns)
    pose_stamps_ns = np.asarray(pose_stamps_ns)
    if len(image_stamps_ns) < MIN_SAMPLES or len(pose_stamps_ns) < MIN_SAMPLES:
        return None
    t_img, v_img = _speed(image_stamps_ns, np.asarray(image_centroids_px, dtype=np.float64))
    t_pose, v_pose = _speed(pose_stamps_ns, np.asarray(pose_positions_m, dtype=np.float64))
    if len(t_img) < MIN_SAMPLES or len(t_pose) < MIN_SAMPLES:
        return None
    start, stop = max(t_img[0], t_pose[0]), min(t_img[-1], t_pose[-1])
    if stop - start < 4 * max_lag_s:
        return None
    grid = np.arange(start, stop, GRID_S)
    a = np.interp(grid, t_img, v_img)
    b = np.interp(grid, t_pose, v_pose)
    a, b = a - a.mean(), b - b.mean()
    if not (np.std(a) > 0 and np.std(b) > 0):
        return None  # no motion in one of them
    n_lag = int(round(max_lag_s / GRID_S))
    best = (-np.inf, 0)
    for k in range(-n_lag, n_lag + 1):
        # pose speed at t + lag against image speed at t
        if k >= 0:
            x, y = a[: len(a) - k], b[k:]
        else:
            x, y = a[-k:], b[: len(b) + k]
        if len(x) < MIN_SAMPLES:
            continue
        denom = np.linalg.norm(x) * np.linalg.norm(y)
        score = float(np.dot(x, y) / denom) if denom > 0 else -np.inf
        if score > best[0]:
            best = (score, k)
    correlation, k = best
    if not correlation >= MIN_CORRELATION:
        return None
    return PoseLag(round(k * GRID_S, 3), correlation)
