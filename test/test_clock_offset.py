"""The tracker's clock offset, estimated from the target's motion (core.clock_offset)."""

from __future__ import annotations

import numpy as np
import pytest

from camcal_ros.core.clock_offset import estimate_pose_lag


def _position(t: np.ndarray) -> np.ndarray:
    """A board waved by hand: metres in the camera frame, irregular but smooth."""
    return np.stack(
        [
            0.2 * np.sin(1.3 * t) + 0.05 * np.sin(4.1 * t),
            0.1 * np.cos(0.7 * t) + 0.04 * np.sin(3.3 * t + 1),
            1.0 + 0.05 * np.sin(2.1 * t),
        ],
        axis=-1,
    )


def _streams(lag_s: float, rng, still: bool = False):
    t_img = np.arange(0.0, 12.0, 1 / 30)  # a 30 Hz camera
    p = _position(t_img)
    centroids = p[:, :2] / p[:, 2:] * 600.0 + rng.normal(0.0, 0.3, (len(t_img), 2))  # px, pinhole f = 600
    t_pose = np.arange(0.0, 12.0, 1 / 100)  # a 100 Hz tracker whose stamp t describes t - lag
    positions = _position(t_pose - lag_s) + rng.normal(0.0, 5e-4, (len(t_pose), 3))
    if still:
        positions = np.tile([0.1, 0.2, 1.0], (len(t_pose), 1))
    return (t_img * 1e9).astype(np.int64), centroids, (t_pose * 1e9).astype(np.int64), positions


@pytest.mark.parametrize("lag_s", [0.3, 0.0, -0.15, 0.8])
def test_the_lag_is_found_to_the_grid_step(lag_s):
    lag = estimate_pose_lag(*_streams(lag_s, np.random.default_rng(3)))
    assert lag is not None and lag.correlation > 0.8
    assert lag.lag_s == pytest.approx(lag_s, abs=0.02)  # 10 ms grid, plus the projection's distortion of speed


def test_no_motion_or_too_few_samples_is_no_evidence():
    rng = np.random.default_rng(4)
    assert estimate_pose_lag(*_streams(0.3, rng, still=True)) is None
    t_img, c, t_pose, p = _streams(0.3, rng)
    assert estimate_pose_lag(t_img[:10], c[:10], t_pose, p) is None
