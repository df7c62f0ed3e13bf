"""``pose_type: tf`` in the node: a simulated arm's ``/tf`` and ``/tf_static`` replayed over Fast DDS.

Recordings of ``camcal synth --pose-type tf --camera-mount tracked`` (and
``static``) are replayed (``camcal replay``'s player, recorded QoS: ``/tf_static``
latched) into a node with ``pose_type: tf``, ``world_frame: world``,
``tracked_frame: tool0``, ``camera_mount`` as recorded. Every TF message reaches
the session, the same frames become views as offline, and the published
calibration equals ``camcal calibrate``'s on the same recording to 1e-9 (the
same session code, fed the same messages in the same order); eye-in-hand,
``~/extrinsic`` and ``/tf_static`` carry ``tool0 -> optical`` (T_tracked_camera) and ``world ->
target``.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
import ros_harness
from availability import REQUIRE_ROS, skip_or_fail

ros_harness.require_ros()

from geometry_msgs.msg import TransformStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from camcal_ros.cli import main  # noqa: E402
from camcal_ros.commands.replay import BagPlayer  # noqa: E402
from camcal_ros.core.camera_yaml import read_camera_yaml  # noqa: E402
from camcal_ros.core.transforms import invert_transform  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import LATCHED_QOS, STATIC_TF_QOS  # noqa: E402
from camcal_ros.ros.tf_publisher import tf_message_type  # noqa: E402

TFMessage = tf_message_type()
if TFMessage is None:
    skip_or_fail(
        "tf2_msgs is not installed; build it with scripts/build_tf2_msgs.sh VENV_DIR", REQUIRE_ROS, module_level=True
    )

IMAGE_TOPIC, TF_TOPIC, TF_STATIC_TOPIC = "/camera/image_raw", "/tf", "/tf_static"
#: Replayed 5x faster: 100 Hz /tf becomes 500 messages/s, within the /tf subscription's 500-deep history.
NODE_RATE = 5.0
TF_ARGS = ["--pose-type", "tf", "--world-frame", "world", "--tracked-frame", "tool0"]


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module", params=["tracked", "static"])
def recording(request, tmp_path_factory) -> tuple[str, Path]:
    mount = request.param
    path = tmp_path_factory.mktemp(f"tf_replay_{mount}") / "arm.mcap"
    # frames 0.4 s apart (within selection.motion_window_s: the second frame of a key pose is
    # confirmed still), /tf at 100 Hz, 14 key poses at 640x480
    code, _, err = run_cli(
        "synth", "--output", path, "--pose-type", "tf", "--camera-mount", mount, "--views", "14",
        "--seed", "4", "--fps", "2.5", "--tf-rate", "100", "--dwell-frames", "2", "--motion-frames", "0",
        "--supersample", "2",
    )  # fmt: skip
    assert code == 0, err
    return mount, path


def test_node_with_pose_type_tf_calibrates_as_offline_in_both_mounts(ros, recording, tmp_path):
    mount, recording = recording
    overrides = [
        Parameter("output_dir", value=str(tmp_path / "node")),
        Parameter("image_reliability", value="reliable"),
        Parameter("pose_reliability", value="reliable"),
        Parameter("pose_type", value="tf"),
        Parameter("world_frame", value="world"),
        Parameter("tracked_frame", value="tool0"),
        Parameter("camera_mount", value=mount),
    ]
    node = ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))
    listener = ros.node("tf_pose_listener")
    camera_info, extrinsic, tf_static = (ros_harness.MessageCollector() for _ in range(3))
    listener.create_subscription(CameraInfo, "/camcal/camera_info", camera_info, LATCHED_QOS)
    listener.create_subscription(TransformStamped, "/camcal/extrinsic", extrinsic, LATCHED_QOS)
    listener.create_subscription(TFMessage, TF_STATIC_TOPIC, tf_static, STATIC_TF_QOS)

    player = BagPlayer(ros.node("tf_player"), recording)
    for topic in (IMAGE_TOPIC, TF_TOPIC):
        readers = [s for s in node.subscriptions if s.topic_name == topic]
        ros_harness.wait_for(
            lambda topic=topic, readers=readers: (
                player.publishers[topic].get_subscription_count() >= len(readers) > 0
                and all(s.get_publisher_count() > 0 for s in readers)
            ),
            what=f"{topic} to match",
        )
    stats = player.play(rate=NODE_RATE)
    n_images = stats.per_topic[IMAGE_TOPIC]
    n_tf = stats.per_topic[TF_TOPIC] + stats.per_topic.get(TF_STATIC_TOPIC, 0)

    ros_harness.wait_until_taken(node, n_images, n_tf, timeout_s=90.0, poses="TF messages")
    status = node.status()
    assert status["session"]["frames_seen"] == n_images
    assert status["dropped_frames"] == 0 and status["rejected_total"] == 0, status

    client = ros.node("tf_calibrate_client").create_client(Trigger, "/camcal/calibrate")
    response = ros.call(client, Trigger.Request(), timeout_s=60.0)
    assert response.success, response.message
    info = camera_info.wait(what="/camcal/camera_info")

    code, _, stderr = run_cli(
        "calibrate",
        recording,
        *TF_ARGS,
        "--camera-mount",
        mount,
        "--output",
        tmp_path / "camera.yaml",
        "--report",
        tmp_path / "report.json",
    )
    assert code == 0, stderr
    report = json.loads((tmp_path / "report.json").read_text())
    offline = read_camera_yaml(tmp_path / "camera.yaml")
    session = node.status()["session"]
    assert session["views_accepted"] == len(report["views"]["observations"])
    assert session["rejected"] == report["views"]["frames_rejected"]
    np.testing.assert_allclose(np.reshape(info.k, (3, 3)), offline.K, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(info.d, offline.distortion.coefficients, rtol=1e-9, atol=1e-12)

    sent = extrinsic.wait(what="/camcal/extrinsic")
    if mount == "static":  # eye-to-hand: world -> optical, as with a pose topic
        assert (sent.header.frame_id, sent.child_frame_id) == ("world", "camera_optical_frame")
        T_world_camera = invert_transform(np.asarray(report["T_camera_world"]))
        np.testing.assert_allclose(conv.transform_to_matrix(sent), T_world_camera, atol=1e-9)
        player.close()
        return
    # eye-in-hand outputs: tool0 -> optical (T_tracked_camera) on ~/extrinsic and /tf_static, world -> target
    T_tracked_camera = invert_transform(np.asarray(report["T_camera_tracked"]))
    assert (sent.header.frame_id, sent.child_frame_id) == ("tool0", "camera_optical_frame")
    np.testing.assert_allclose(conv.transform_to_matrix(sent), T_tracked_camera, atol=1e-9)

    def ours() -> list:  # the node's /tf_static (the player's carries the arm's static edges)
        return [
            m for m in list(tf_static.messages) if "camera_optical_frame" in {t.child_frame_id for t in m.transforms}
        ]

    ros_harness.wait_for(ours, what="/tf_static with the calibration")
    latest = ours()[-1]
    by_child = {t.child_frame_id: t for t in latest.transforms}
    assert by_child["camera_optical_frame"].header.frame_id == "tool0"
    target = by_child["calibration_target"]
    assert target.header.frame_id == "world"
    np.testing.assert_allclose(conv.transform_to_matrix(target), np.asarray(report["T_world_target"]), atol=1e-9)
    player.close()
