"""CI fails, instead of skipping, when ROS or ../shared is required and missing (availability.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from availability import REQUIRE_ROS, REQUIRE_SHARED_DATA, require_module, skip_or_fail
from conftest import REPO_ROOT


@pytest.mark.parametrize("variable", [REQUIRE_ROS, REQUIRE_SHARED_DATA])
def test_skip_becomes_a_failure_only_when_required(monkeypatch, variable):
    monkeypatch.delenv(variable, raising=False)
    with pytest.raises(pytest.skip.Exception, match="thing missing"):
        skip_or_fail("thing missing", variable)
    monkeypatch.setenv(variable, "0")
    with pytest.raises(pytest.skip.Exception):
        skip_or_fail("thing missing", variable)
    monkeypatch.setenv(variable, "1")
    with pytest.raises(pytest.fail.Exception, match=f"thing missing \\({variable}=1: this environment is required"):
        skip_or_fail("thing missing", variable)


def test_a_missing_module_fails_under_camcal_require_ros(monkeypatch):
    monkeypatch.setenv(REQUIRE_ROS, "1")
    with pytest.raises(pytest.fail.Exception, match="no_such_ros_package"):
        require_module("no_such_ros_package")
    monkeypatch.delenv(REQUIRE_ROS)
    with pytest.raises(pytest.skip.Exception):
        require_module("no_such_ros_package")


@pytest.mark.slow
def test_a_real_image_test_fails_in_ci_when_shared_data_is_missing(tmp_path):
    """The shared_data fixture end to end: a pytest run with the data pointed away."""
    env = {k: v for k, v in os.environ.items() if k != REQUIRE_SHARED_DATA}
    env["CAMCAL_SHARED_DATA"] = str(tmp_path / "absent")
    target = "test/test_selection.py::test_default_blur_threshold_separates_real_sharp_and_blurred_images"
    command = [sys.executable, "-m", "pytest", target, "-q", "-p", "no:cacheprovider"]
    skipped = subprocess.run(command, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert skipped.returncode == 0 and "1 skipped" in skipped.stdout, skipped.stdout[-500:]
    env[REQUIRE_SHARED_DATA] = "1"
    failed = subprocess.run(command, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert failed.returncode == 1 and "real-image data not available" in failed.stdout, failed.stdout[-500:]
