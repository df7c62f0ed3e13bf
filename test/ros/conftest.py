"""Fixtures of the ROS tests: DDS isolation (see ros_harness) and the ``ros`` harness.

Importing ``ros_harness`` here, before any test module, sets the DDS
isolation environment before rclpy is first initialised in this process.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import ros_harness
from availability import REQUIRE_ROS, skip_or_fail

_HERE = Path(__file__).resolve().parent
REPO_ROOT = _HERE.parents[1]  # also in test/conftest.py: `from conftest import REPO_ROOT` may get either


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _HERE in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.ros)


@pytest.fixture
def ros():
    """A fresh rclpy context with a spinning multi-threaded executor (NodeExecutor); closed after the test."""
    if ros_harness.ROS_UNAVAILABLE:
        skip_or_fail(ros_harness.ROS_UNAVAILABLE, REQUIRE_ROS)  # a failure under CAMCAL_REQUIRE_ROS=1
    harness = ros_harness.RosHarness()
    try:
        yield harness
    finally:
        harness.close()
