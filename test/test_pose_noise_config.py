"""The session's tracked-pose noise parameters (``pose_noise``, ``pose_sigma_m``,
``pose_sigma_deg``) and what they hand to ``calibrate_known_poses``."""

from __future__ import annotations

import math

import pytest

from camcal_ros.core.config import SessionConfig, load_config
from camcal_ros.core.errors import ConfigurationError


def test_the_default_estimates_the_pose_noise():
    config = SessionConfig()
    assert config.pose_noise == "auto"
    assert config.pose_noise_options == {"pose_sigma_m": "auto", "pose_sigma_rad": "auto"}


def test_fixed_noise_is_passed_in_si_units_and_exact_turns_it_off():
    fixed = SessionConfig.from_params({"pose_noise": "fixed", "pose_sigma_m": 0.0005, "pose_sigma_deg": 0.05})
    assert fixed.pose_noise_options == {"pose_sigma_m": 0.0005, "pose_sigma_rad": pytest.approx(math.radians(0.05))}
    exact = SessionConfig.from_params({"pose_noise": "exact"})
    assert exact.pose_noise_options == {"pose_sigma_m": None, "pose_sigma_rad": None}
    # a params file (dotted or nested, as from rclpy) gives the same
    assert load_config(overrides={"pose_noise": "fixed", "pose_sigma_deg": 0.1}).pose_sigma_deg == 0.1


@pytest.mark.parametrize("params, message", [
    ({"pose_noise": "estimated"}, "pose_noise: unknown"),
    ({"pose_noise": "fixed"}, "fixed needs pose_sigma_m or pose_sigma_deg"),
    ({"pose_noise": "fixed", "pose_sigma_m": 0.2}, "millimetres typed as metres"),
    ({"pose_sigma_deg": -0.1}, "pose_sigma_deg: must be in"),
    ({"pose_sigma_m": "auto"}, "pose_sigma_m: must be a number"),
])
def test_bad_pose_noise_parameters_fail_at_start_with_the_reason(params, message):
    with pytest.raises(ConfigurationError, match=message):
        SessionConfig.from_params(params)
