"""Realistic tracked-pose faults end in a typed error that names the likely cause,
or in a robust solve (issue 11 item 3, issue 13).

Before the fix, pose noise "auto" (the default) crashed with ``AttributeError:
'NoneType' object has no attribute 'Vb'`` on a clock offset, on "tracking lost"
identity poses and on millimetre translations. Scenes as in
test_calibrate_known_poses: a 9x6 board, 30 views, exact poses, 0.3 px noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE
from test_calibrate_known_poses import T_CAMERA_WORLD, T_TRACKED_TARGET, tracked_scene

from camcal_ros.core import CalibrationError, calibrate_known_poses

POSE_NOISE = {
    "auto": {"pose_sigma_m": "auto", "pose_sigma_rad": "auto"},
    "exact": {"pose_sigma_m": None, "pose_sigma_rad": None},
}


@pytest.fixture(scope="module")
def scene():
    return tracked_scene(np.random.default_rng(50), 30)


def identity_every_10th(X):
    out = [T.copy() for T in X]
    for k in range(0, len(out), 10):
        out[k] = np.eye(4)
    return out


def clock_offset(X):
    # each image gets the pose of the previous station: poses lag the images by more
    # than a dwell (the tracker-camera clock offset of >= 0.25 s on the demo)
    return X[-1:] + X[:-1]


def millimetres(X):
    out = [T.copy() for T in X]
    for T in out:
        T[:3, 3] *= 1000.0
    return out


def outcome(obj, img, X, **options):
    """The message of the error, or of the result with whether a gate must reject it:
    not converged, pose noise at its ceiling, or RMS above 2 px (the default gate
    max_rms_px; the renders have 0.3 px of noise)."""
    try:
        result = calibrate_known_poses(obj, img, X, IMAGE_SIZE, T_tracked_target=T_TRACKED_TARGET, **options)
    except CalibrationError as exc:
        return str(exc), True
    bad = not result.success or bool(result.variance_components.get("at_ceiling")) or result.rms_px > 2.0
    return result.message, bad


@pytest.mark.parametrize("noise", sorted(POSE_NOISE))
@pytest.mark.parametrize(
    "fault, cause",
    [
        (identity_every_10th, "3 of 30 tracked poses are exactly the identity (views 0, 10, 20)"),
        (clock_offset, "clock offset between the tracker and the camera"),
        (millimetres, "divide them by 1000"),
    ],
)
def test_a_pose_fault_is_named_and_never_passes(scene, fault, cause, noise):
    """Every fault ends in a CalibrationError or a result that the gates reject,
    and either way the message names the cause."""
    obj, img, X, _ = scene
    message, rejected = outcome(obj, img, fault(X), **POSE_NOISE[noise])
    assert rejected and cause in message, message


@pytest.mark.parametrize("noise", sorted(POSE_NOISE))
def test_a_few_stale_poses_are_rejected_by_the_robust_solve(scene, noise):
    """10 % of the poses replaced by the previous one (a stalled tracker): outlier
    rejection drops those views and the camera is right (fx within 1 px of 800)."""
    obj, img, X, _ = scene
    stale = [T.copy() for T in X]
    for k in (4, 11, 23):
        stale[k] = X[k - 1].copy()
    result = calibrate_known_poses(
        obj, img, stale, IMAGE_SIZE, T_tracked_target=T_TRACKED_TARGET, outlier_k_sigma=4.0, **POSE_NOISE[noise]
    )
    assert result.success
    assert {4, 11, 23} <= {v for v, _ in result.views_rejected}
    assert abs(result.intrinsics.fx - 800.0) < 1.0
    np.testing.assert_allclose(result.T_camera_world[:3, 3], T_CAMERA_WORLD[:3, 3], atol=2e-3)


@pytest.mark.parametrize("noise", sorted(POSE_NOISE))
@pytest.mark.parametrize("jump_m", [1e300, 1000.0])
def test_an_absurd_pose_is_dropped_at_the_door(scene, jump_m, noise):
    """A 1 km or 1e300 m tracker glitch on one view gave "M contains NaN" or
    "nearly coplanar" for the whole set; the view is now rejected with its reason
    and the others calibrate (fx within 1 px of the true 800)."""
    obj, img, X, _ = scene
    glitched = [T.copy() for T in X]
    glitched[7][:3, 3] += jump_m
    result = calibrate_known_poses(
        obj, img, glitched, IMAGE_SIZE, T_tracked_target=T_TRACKED_TARGET, **POSE_NOISE[noise]
    )
    assert result.success and 7 not in result.views_used
    assert [reason for v, reason in result.views_rejected if v == 7][0].endswith("(a tracker glitch?)")
    assert abs(result.intrinsics.fx - 800.0) < 1.0
