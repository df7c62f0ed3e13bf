"""The node checks the tracked poses against the images before a known-pose calibration, as offline.

``camcal synth`` recordings (PoseStamped on ``/target_pose``, static camera) are
replayed over Fast DDS into a node with the shipped parameters, then
``~/calibrate`` is called:

* poses inverted (flange -> base, as a driver publishing the wrong transform
  does): the calibration fails with the pose check's message naming the fix,
  in the service response and in ``~/status`` ``last_calibration``, never a
  solver "not converged";
* a board printed 3 % larger than ``target.square_size`` and two poses rotated
  by 3 degrees: the calibration succeeds, the response names the two views
  left out (by stamp), and ``~/status`` warns about the board's measured size.

The same session code runs offline (``test_session_pose_checks``), so the texts are the same.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import ros_harness

ros_harness.require_ros()

from rclpy.parameter import Parameter  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from test_cli_calibrate_bag import run_cli  # noqa: E402
from test_session_pose_checks import rewrite_poses  # noqa: E402

from camcal_ros.bag.reader import BagReader  # noqa: E402
from camcal_ros.commands.replay import BagPlayer  # noqa: E402
from camcal_ros.core.transforms import invert_transform  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402

IMAGE_TOPIC, POSE_TOPIC = "/camera/image_raw", "/target_pose"
SQUARE = 0.025  # the shipped params' target.square_size
#: frames 0.4 s apart (the second frame of a key pose is confirmed still), 14 key poses at 640x480
SYNTH = ["--views", "14", "--seed", "12", "--fps", "2.5", "--dwell-frames", "2", "--motion-frames", "0"]
RATE = 5.0


def _synth(path: Path, square: float) -> Path:
    code, _, err = run_cli("synth", "--output", path, *SYNTH, "--square-size", str(square), "--supersample", "2")
    assert code == 0, err
    return path


def _replay_and_calibrate(ros, tmp_path: Path, recording: Path):
    overrides = [
        Parameter("output_dir", value=str(tmp_path / "node")),
        Parameter("image_reliability", value="reliable"),
        Parameter("pose_reliability", value="reliable"),
    ]
    node = ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))
    player = BagPlayer(ros.node("pose_check_player"), recording, topics=[IMAGE_TOPIC, POSE_TOPIC])
    for topic in (IMAGE_TOPIC, POSE_TOPIC):
        readers = [s for s in node.subscriptions if s.topic_name == topic]
        ros_harness.wait_for(
            lambda topic=topic, readers=readers: (
                player.publishers[topic].get_subscription_count() >= len(readers) > 0
                and all(s.get_publisher_count() > 0 for s in readers)
            ),
            what=f"{topic} to match",
        )
    stats = player.play(rate=RATE)
    n_images, n_poses = stats.per_topic[IMAGE_TOPIC], stats.per_topic[POSE_TOPIC]

    ros_harness.wait_until_taken(node, n_images, n_poses, timeout_s=90.0)
    client = ros.node("pose_check_client").create_client(Trigger, "/camcal/calibrate")
    response = ros.call(client, Trigger.Request(), timeout_s=90.0)
    player.close()
    return node, response


def test_inverted_poses_fail_the_node_calibration_with_the_fix_named(ros, tmp_path):
    recording = _synth(tmp_path / "arm.mcap", SQUARE)
    inverted = tmp_path / "inverted.mcap"
    rewrite_poses(recording, inverted, lambda T, stamp: invert_transform(T))
    node, response = _replay_and_calibrate(ros, tmp_path, inverted)
    assert not response.success
    assert "the poses look like flange→base: invert them" in response.message, response.message
    assert "set camera_mount: tracked" in response.message
    assert "not converged" not in response.message
    last = node.status()["last_calibration"]
    assert last["message"] == response.message and last["success"] is False


def test_a_larger_board_warns_and_two_bad_poses_are_named_by_the_node(ros, tmp_path):
    recording = _synth(tmp_path / "larger.mcap", SQUARE * 1.03)
    keys = [k for k in BagReader(recording).ground_truth()["key_poses"] if k["in_view"]]
    intervals = [(k["dwell_start_ns"], k["dwell_end_ns"]) for k in (keys[2], keys[8])]
    R_error = Rotation.from_rotvec(np.radians([2.0, -2.0, 1.0])).as_matrix()  # 3 deg

    def corrupt(T: np.ndarray, stamp: int) -> np.ndarray:
        if not any(start - 10**8 <= stamp <= end + 10**8 for start, end in intervals):
            return T
        out = T.copy()
        out[:3, :3] = T[:3, :3] @ R_error
        return out

    corrupted = tmp_path / "corrupted.mcap"
    rewrite_poses(recording, corrupted, corrupt)
    node, response = _replay_and_calibrate(ros, tmp_path, corrupted)
    status = node.status()
    warnings = status["session"]["warnings"]
    assert any("the board measures 3.0 % larger than target.square_size (0.0250 m)" in w for w in warnings), warnings
    assert any("far above the tracker's spec" in w for w in warnings), warnings
    # the ~/calibrate answer itself carries them: a user reads the answer, not only ~/status
    assert response.success, response.message
    assert "warning: the board measures 3.0 % larger" in response.message, response.message
    rejected = status["last_calibration"]["rejected_views"]
    named = [r["stamp_ns"] for r in rejected if "disagrees with the other views" in r["reason"]]
    assert named, (response.message, rejected)
    for start, end in intervals:
        assert any(start <= stamp <= end for stamp in named), (start, end, named)
    assert all(any(start <= s <= end for start, end in intervals) for s in named)
    assert "disagrees with the other views" in response.message
