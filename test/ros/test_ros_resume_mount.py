"""``camera_mount`` is journaled, and a resume with the other mount is refused, naming both.

A view of a wrist camera holds the pose of the camera's tracked frame, one of a
static camera that of the target's: solving one as the other gives a wrong
answer that does not look wrong, so a node must never mix them. The node runs
in-process over real DDS (views from test/ros/scene.py, played as in
test_ros_tf_child_frame), is destroyed, and is started again on its
``output_dir`` with ``resume: true``.
"""

from __future__ import annotations

import pytest
import ros_harness

ros_harness.require_ros()

import scene  # noqa: E402
from test_ros_tf_child_frame import _node, _play  # noqa: E402

from camcal_ros.bag.journal import journal_paths, load_journals, scan_journal  # noqa: E402
from camcal_ros.core.errors import ConfigurationError  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402


@pytest.fixture(scope="module")
def frames():
    return scene.make_frames()


def test_resume_with_the_other_camera_mount_is_refused_and_the_same_mount_resumes(ros, tmp_path, frames):
    first = _node(ros, tmp_path, camera_mount="tracked")
    _play(ros, first, frames[:8], min_views=6)  # a few views are enough to resume
    views = first.status()["session"]["views_accepted"]
    ros.remove(first)  # closes the journal

    (path,) = journal_paths(tmp_path / "out")
    assert scan_journal(path).metadata["camera_mount"] == "tracked"
    assert len(load_journals(tmp_path / "out").views) == views

    with pytest.raises(ConfigurationError) as refused:
        _node(ros, tmp_path, camera_mount="static", resume=True)
    message = str(refused.value)
    assert "camera_mount tracked" in message and "camera_mount static" in message, message
    assert "set camera_mount: tracked" in message  # what to do

    again = _node(ros, tmp_path, camera_mount="tracked", resume=True)
    assert isinstance(again, CalibrationNode)
    assert again.status()["session"]["views_accepted"] == views
