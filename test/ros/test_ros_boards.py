"""The node takes the new board parameters: a legacy ChArUco board by dictionary id, a marked circle grid.

Real rclpy (no DDS traffic needed: the parameters are declared and validated at start).
"""

from __future__ import annotations

import ros_harness

ros_harness.require_ros()

import pytest  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from camcal_ros.core.errors import ConfigurationError  # noqa: E402
from camcal_ros.core.targets import Charuco, MarkedCircleGrid  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402

CHARUCO = {"target.pattern": "charuco", "target.cols": 6, "target.rows": 4, "target.square_size": 0.04}


def _node(ros, tmp_path, **params) -> CalibrationNode:
    params = {"output_dir": str(tmp_path / "out"), **params}
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    return ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))


def test_the_node_takes_a_legacy_charuco_board_by_dictionary_id(ros, tmp_path):
    # a ROS string parameter carries the id as text
    node = _node(ros, tmp_path, **CHARUCO, **{"target.marker_size": 0.03, "target.dictionary": "0"})
    node_legacy = _node(
        ros,
        tmp_path,
        **CHARUCO,
        **{"target.marker_size": 0.03, "target.dictionary": "DICT_4X4_50", "target.legacy_pattern": True},
    )
    assert node.session.target == Charuco(6, 4, 0.04, 0.03, "DICT_4X4_50")
    assert node_legacy.session.target == Charuco(6, 4, 0.04, 0.03, "DICT_4X4_50", legacy_pattern=True)
    assert node_legacy.get_parameter("target.legacy_pattern").value is True


def test_the_node_takes_a_marked_circle_grid_and_names_a_bad_dictionary(ros, tmp_path):
    grid = {"target.pattern": "circle_grid_marked", "target.cols": 7, "target.rows": 5, "target.square_size": 0.03}
    assert _node(ros, tmp_path, **grid).session.target == MarkedCircleGrid(7, 5, 0.03)
    with pytest.raises(ConfigurationError, match="unknown ArUco dictionary id 99"):
        _node(ros, tmp_path, **CHARUCO, **{"target.marker_size": 0.03, "target.dictionary": "99"})
