"""calibration_url resolves as camera_info_manager resolves it."""

from __future__ import annotations

from pathlib import Path

import pytest

import ros_harness

ros_harness.require_ros()

from camcal_ros.core.errors import ConfigurationError  # noqa: E402
from camcal_ros.ros.calibration_url import resolve_calibration_url  # noqa: E402


def test_file_url_with_substitutions(tmp_path):
    env = {"ROS_HOME": str(tmp_path)}
    path = resolve_calibration_url("file://${ROS_HOME}/camera_info/${NAME}.yaml", "front", env)
    assert path == tmp_path / "camera_info" / "front.yaml"
    assert resolve_calibration_url("file://${ROS_HOME}/x.yaml", "c", {}) == Path("~/.ros/x.yaml").expanduser()
    assert resolve_calibration_url("  ", "c") is None


def test_package_url_uses_the_ament_index():
    # std_msgs is an installed package in every environment that has rclpy
    path = resolve_calibration_url("package://std_msgs/msg/Header.msg")
    assert path.is_file() and path.parts[-3:] == ("std_msgs", "msg", "Header.msg")


@pytest.mark.parametrize("url, fragment", [
    ("http://example.invalid/cam.yaml", "unsupported scheme"),
    ("file://relative/cam.yaml", "absolute path"),
    ("file:///${HOME}/cam.yaml", "unknown substitution"),
    ("package://no_such_package_here/cam.yaml", "not found"),
    ("package://std_msgs", "package://PACKAGE/path"),
])
def test_bad_urls_are_configuration_errors(url, fragment):
    with pytest.raises(ConfigurationError, match=fragment):
        resolve_calibration_url(url)
