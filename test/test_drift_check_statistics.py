"""The drift check's false-alarm rate and power, by Monte-Carlo (a small version of bench/drift_power.py).

Each trial draws a calibration (new noise, new board poses) *and* new views, so
the rate is over what a user meets: a deployed calibration that is itself off
by its own error. The check runs at ``alpha = 0.05`` (more false alarms per
trial than the default 0.01, so a handful of trials resolve the rate).

Binomial tolerance: with a true rate of 0.05, 60 trials give 11 or more false
alarms with probability 0.0011 and 12 or more with 0.0003; a check whose
false-alarm control were broken (say 0.15) would exceed 11 with probability
0.3 per test and, the five null tests together, almost surely. The trials are
seeded, so the outcome is deterministic; the bound says how surprising a
failure would be for a correct check.
"""

from __future__ import annotations

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, K_TRUE
from test_drift_check import T_CAMERA_WORLD, eye_to_hand, moved

from camcal_ros.core import calibrate_known_poses, calibrate_planar
from camcal_ros.core.drift_check import DEFAULT_NOISE_TOLERANCE, DeployedCalibration, Verdict, check_drift
from camcal_ros.core.transforms import make_transform, rodrigues_to_matrix

ALPHA = 0.05
TRIALS = 60
#: P(Binomial(60, 0.05) > 11) = 0.0003
MAX_FALSE_ALARMS = 11


def noisy_poses(rng, poses, sigma_m, sigma_rad):
    """Tracker noise: each pose right-multiplied by a random motion (tracked frame)."""
    out = []
    for T in poses:
        dT = make_transform(rodrigues_to_matrix(rng.normal(0, sigma_rad, 3)), rng.normal(0, sigma_m, 3))
        out.append(T @ dT)
    return out


def trial(
    seed,
    mode,
    n_calibration=20,
    n_check=8,
    K=K_TRUE,
    T_camera_world=T_CAMERA_WORLD,
    pose_sigma=None,
    auto=False,
    check_noise_px=0.3,
    noise_tolerance=DEFAULT_NOISE_TOLERANCE,
):
    rng = np.random.default_rng(seed)
    o, i, T = eye_to_hand(rng, n_calibration)
    noise = {}
    if pose_sigma is not None:
        T = noisy_poses(rng, T, *pose_sigma)
        noise = {"pose_sigma_m": pose_sigma[0], "pose_sigma_rad": pose_sigma[1]}
        if auto:  # the node's default: the calibration estimates the tracker noise
            noise = {"pose_sigma_m": "auto", "pose_sigma_rad": "auto"}
    if mode == "planar":
        deployed = DeployedCalibration.from_result(calibrate_planar(o, i, IMAGE_SIZE))
    else:
        deployed = DeployedCalibration.from_result(calibrate_known_poses(o, i, T, IMAGE_SIZE, **noise))
    o, i, T = eye_to_hand(rng, n_check, K=K, T_camera_world=T_camera_world, noise_px=check_noise_px)
    if pose_sigma is not None:
        T = noisy_poses(rng, T, *pose_sigma)
    return check_drift(deployed, o, i, None if mode == "planar" else T, alpha=ALPHA, noise_tolerance=noise_tolerance)


@pytest.mark.parametrize(
    ("mode", "kwargs"),
    [
        ("known_poses", {}),
        ("planar", {}),
        # tracked poses with 0.2 mm / 0.02 deg noise, modelled at calibration time
        ("known_poses", {"pose_sigma": (2e-4, np.radians(0.02))}),
        # the same noise estimated by the calibration (pose_noise: auto)
        ("known_poses", {"pose_sigma": (2e-4, np.radians(0.02)), "auto": True, "n_calibration": 30}),
        # a calibration from 6 views: its own uncertainty is large, and must be
        # propagated into the predicted residuals or the check would cry wolf
        ("known_poses", {"n_calibration": 6}),
    ],
    ids=["known_poses", "planar", "pose_noise", "pose_noise_auto", "weak_calibration"],
)
def test_unchanged_camera_false_alarms_at_the_stated_level(mode, kwargs):
    # the strict test (noise_tolerance 1): the same corner noise in calibration and check
    results = [trial(1000 + s, mode, noise_tolerance=1.0, **kwargs) for s in range(TRIALS)]
    assert all(r.verdict is not Verdict.CANNOT_TELL for r in results)
    false_alarms = sum(r.verdict is Verdict.DRIFT for r in results)
    assert false_alarms <= MAX_FALSE_ALARMS, [r.message for r in results if r.verdict is Verdict.DRIFT]
    # the residual test is calibrated, not merely conservative: its p-values average ~0.5
    p = np.array([r.test("residuals").p_value for r in results])
    assert 0.35 < p.mean() < 0.65  # mean of 60 U(0,1): std 0.037, so +-4 std


def test_new_views_with_somewhat_noisier_corners_are_not_drift_by_default():
    """Corner noise varies with the views (distance, tilt, light): 15 % more of it on the new
    views alarms the strict test nearly always, and the default tolerance (1.25) not more
    often than alpha allows; the camera itself did not change."""
    strict = [trial(4000 + s, "known_poses", check_noise_px=0.345, noise_tolerance=1.0) for s in range(20)]
    assert sum(r.verdict is Verdict.DRIFT for r in strict) >= 15, [r.message for r in strict]
    default = [trial(4000 + s, "known_poses", check_noise_px=0.345) for s in range(TRIALS)]
    false_alarms = sum(r.verdict is Verdict.DRIFT for r in default)
    assert false_alarms <= MAX_FALSE_ALARMS, [r.message for r in default if r.verdict is Verdict.DRIFT]


def test_camera_moved_2mm_is_caught():
    shifted = moved(T_CAMERA_WORLD, dx_m=0.002)
    results = [trial(2000 + s, "known_poses", T_camera_world=shifted) for s in range(20)]
    caught = [r for r in results if r.verdict is Verdict.DRIFT and "the camera moved" in r.message]
    assert len(caught) >= 19, [r.message for r in results]


def test_focal_change_of_0_3_percent_is_caught():
    K = K_TRUE.copy()
    K[:2, :2] *= 1.003
    results = [trial(3000 + s, "known_poses", K=K, n_check=15) for s in range(20)]
    # named as the change, or (when the residuals catch it first) as the largest suspect
    caught = [r for r in results if r.verdict is Verdict.DRIFT and "focal" in r.message]
    assert len(caught) >= 19, [r.message for r in results]
    named = [r for r in results if r.message.startswith("recalibrate: the focal length changed")]
    assert len(named) >= 15, [r.message for r in results]
