"""A camera rig live: a replayed stereo recording calibrated by the node equals ``camcal calibrate --image-topics``.

Real rclpy + Fast DDS on loopback (isolated domain, see conftest). ``camcal synth
--rig stereo`` renders the recording (right camera's stamps jittered by up to
1 ms, inside the default ``rig_sync_tolerance_s`` of 5 ms); the node runs with
``image_topics`` and is fed by :class:`BagPlayer`. Checked:

* every frame of both cameras reached the rig session, none dropped;
* ``~/calibrate`` publishes, and the node's numbers equal the offline command's
  on the same recording to 1e-9 (the same session code paired and accepted the
  same frames);
* ``~/left/camera_info`` and ``~/right/camera_info`` are latched (a subscriber
  that joins after the calibration gets them) and form the rectified pair;
* ``/tf_static`` carries ``left_optical_frame -> right_optical_frame`` equal to
  the offline ``T_left_right``;
* ``~/save`` writes each camera's YAML and ``~/commit`` sends each driver its own CameraInfo;
* bad rig parameters stop the node at start-up with the parameter named.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
import ros_harness

ros_harness.require_ros()

from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402
from sensor_msgs.srv import SetCameraInfo  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from camcal_ros.cli import main  # noqa: E402
from camcal_ros.commands.replay import BagPlayer  # noqa: E402
from camcal_ros.core.camera_yaml import read_camera_yaml  # noqa: E402
from camcal_ros.core.errors import ConfigurationError  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import LATCHED_QOS, STATIC_TF_QOS  # noqa: E402
from camcal_ros.ros.tf_publisher import tf_message_type  # noqa: E402

TOPICS = ("/left/image_raw", "/right/image_raw")
#: Recorded 2.5 frames/s per camera; replayed 4x (20 frames/s into the node, whose queue holds 100).
NODE_RATE = 4.0


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rig_replay") / "stereo.mcap"
    code, _, err = run_cli(
        "synth", "--output", path, "--rig", "stereo", "--views", 18, "--seed", 8, "--fps", 2.5,
        "--pose-rate", 10, "--dwell-frames", 2, "--supersample", 2, "--background", "gray",
        "--rig-stamp-jitter-ms", 1, "--pose-noise-mm", 0, "--pose-noise-deg", 0,
    )  # fmt: skip
    assert code == 0, err
    return path


def _rig_node(ros, tmp_path: Path, **extra) -> CalibrationNode:
    overrides = [
        Parameter("output_dir", value=str(tmp_path / "node")),
        Parameter("mode", value="planar"),
        Parameter("image_topics", value=list(TOPICS)),
        Parameter("image_reliability", value="reliable"),
        Parameter("queue_size", value=100),
        *(Parameter(k, value=v) for k, v in extra.items()),
    ]
    return ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))


def test_node_calibrates_a_replayed_rig_as_the_offline_command(ros, recording, tmp_path):
    node = _rig_node(ros, tmp_path)
    player = BagPlayer(ros.node("rig_player"), recording)
    for topic in TOPICS:
        ros_harness.wait_for(
            lambda topic=topic: player.publishers[topic].get_subscription_count() > 0, what=f"{topic} to match"
        )
    stats = player.play(rate=NODE_RATE)
    n_images = {t.split("/")[1]: stats.per_topic[t] for t in TOPICS}

    def done() -> bool:
        status = node.status()
        cams = status["cameras"]
        return status["queued_frames"] == 0 and all(cams[n]["frames_seen"] >= k for n, k in n_images.items())

    ros_harness.wait_for(done, timeout_s=90.0, what=f"the rig node to take {n_images} images")
    status = node.status()
    assert status["dropped_frames"] == 0 and status["rejected_total"] == 0, status
    assert status["received"] == n_images
    assert status["rig"]["refused_views"] == 0 and 0 < status["rig"]["stamp_spread_max_s"] <= 0.001

    client = ros.node("rig_calibrate_client").create_client(Trigger, "/camcal/calibrate")
    response = ros.call(client, Trigger.Request(), timeout_s=120.0)
    assert response.success, response.message

    # latched: subscribers that join after the calibration still get each camera's CameraInfo
    listener = ros.node("rig_listener")
    infos = {}
    for name in ("left", "right"):
        infos[name] = ros_harness.MessageCollector()
        listener.create_subscription(CameraInfo, f"/camcal/{name}/camera_info", infos[name], LATCHED_QOS)
    live = {name: collector.wait(what=f"/camcal/{name}/camera_info") for name, collector in infos.items()}
    assert live["left"].header.frame_id == "left_optical_frame"

    out, report_path = tmp_path / "offline", tmp_path / "rig.json"
    code, stdout, err = run_cli(
        "calibrate", recording, "--image-topics", ",".join(TOPICS), "--mode", "planar",
        "--output-dir", out, "--report", report_path,
    )  # fmt: skip
    assert code == 0, err + stdout
    report = json.loads(report_path.read_text())
    # the same frames became views, paired alike
    node_status = node.status()
    for name in ("left", "right"):
        assert node_status["cameras"][name]["views_accepted"] == report["source"]["accepted"][name]
        assert node_status["cameras"][name]["rejected"] == report["source"]["rejected"][name]
    assert node_status["rig"]["rig_views"] == report["pairing"]["rig_views"]
    # hence the same numbers: K, D, R, P of each camera (a rectified pair: P_right[0, 3] = -f' B)
    for name in ("left", "right"):
        offline = read_camera_yaml(out / f"{name}.yaml")
        info = live[name]
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), offline.K, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(info.d, offline.distortion.coefficients, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.reshape(info.r, (3, 3)), offline.R, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.reshape(info.p, (3, 4)), offline.P, rtol=1e-9, atol=1e-9)
    assert live["right"].p[3] < 0

    # /tf_static: left optical frame -> right optical frame is the offline T_left_right
    if tf_message_type() is None:
        pytest.fail("tf2_msgs missing: run scripts/build_tf2_msgs.sh")
    tf = ros_harness.MessageCollector()
    listener.create_subscription(tf_message_type(), "/tf_static", tf, STATIC_TF_QOS)
    message = tf.wait(what="/tf_static")
    edges = {(t.header.frame_id, t.child_frame_id): t for t in message.transforms}
    edge = edges[("left_optical_frame", "right_optical_frame")]
    offline_T = np.asarray(report["transforms"][0]["T"])
    np.testing.assert_allclose(conv.transform_to_matrix(edge), offline_T, atol=1e-9)
    assert list(edges) == [("left_optical_frame", "right_optical_frame")]  # planar: the rig alone

    # ~/save writes each camera's YAML beside the rig report
    saver = ros.node("rig_save_client").create_client(Trigger, "/camcal/save")
    response = ros.call(saver, Trigger.Request(), timeout_s=30.0)
    assert response.success, response.message
    saved = read_camera_yaml(tmp_path / "node" / "right.yaml")
    np.testing.assert_allclose(saved.P, read_camera_yaml(out / "right.yaml").P, rtol=1e-9, atol=1e-9)

    # ~/commit sends each camera its own CameraInfo, to /<name>/set_camera_info (the default)
    received = {}
    drivers = ros.node("rig_drivers")
    for name in ("left", "right"):

        def handle(request, response, name=name):
            received[name] = request.camera_info
            response.success, response.status_message = True, f"{name} stored"
            return response

        drivers.create_service(SetCameraInfo, f"/{name}/set_camera_info", handle)
    committer = ros.node("rig_commit_client").create_client(Trigger, "/camcal/commit")
    response = ros.call(committer, Trigger.Request(), timeout_s=30.0)
    assert response.success, response.message
    for name in ("left", "right"):
        np.testing.assert_array_equal(received[name].p, live[name].p)
    player.close()


def test_bad_rig_parameters_stop_the_node_with_the_parameter_named(ros, tmp_path):
    with pytest.raises(ConfigurationError, match="camera_names: 3 names for 2 image_topics"):
        _rig_node(ros, tmp_path, camera_names=["a", "b", "c"])
    with pytest.raises(ConfigurationError, match="at least two topics"):
        CalibrationNode(context=ros.context, parameter_overrides=[Parameter("image_topics", value=["/left/image_raw"])])


def test_known_pose_rig_puts_both_cameras_in_the_world_through_camera_0(ros, tmp_path):
    """A back-to-back pair (never seen together) in known-pose mode: world -> front and front -> back on
    /tf_static, equal to the offline command's T_camera_world and T_front_back."""
    path = tmp_path / "pair.mcap"
    code, _, err = run_cli(
        "synth", "--output", path, "--rig", "pair-nonoverlapping", "--views", 24, "--seed", 2, "--fps", 2.5,
        "--pose-rate", 10, "--dwell-frames", 2, "--supersample", 2, "--background", "gray",
        "--pose-noise-mm", 0, "--pose-noise-deg", 0,
    )  # fmt: skip
    assert code == 0, err
    topics = ("/front/image_raw", "/back/image_raw")
    overrides = [
        Parameter("output_dir", value=str(tmp_path / "node")),
        Parameter("mode", value="known_pose"),
        Parameter("image_topics", value=list(topics)),
        Parameter("image_reliability", value="reliable"),
        Parameter("pose_reliability", value="reliable"),
        Parameter("queue_size", value=100),
    ]
    node = ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))
    player = BagPlayer(ros.node("pair_player"), path)
    for topic in (*topics, "/target_pose"):
        ros_harness.wait_for(
            lambda topic=topic: player.publishers[topic].get_subscription_count() > 0, what=f"{topic} to match"
        )
    stats = player.play(rate=NODE_RATE)
    n_images = {t.split("/")[1]: stats.per_topic[t] for t in topics}

    def done() -> bool:
        status = node.status()
        cams = status["cameras"]
        return (
            status["queued_frames"] == 0
            and all(cams[n]["frames_seen"] >= k and cams[n]["frames_pending"] == 0 for n, k in n_images.items())
            and cams["front"]["poses_received"] >= stats.per_topic["/target_pose"]
        )

    ros_harness.wait_for(done, timeout_s=90.0, what=f"the rig node to take {n_images} images and the poses")
    client = ros.node("pair_calibrate_client").create_client(Trigger, "/camcal/calibrate")
    response = ros.call(client, Trigger.Request(), timeout_s=120.0)
    assert response.success, response.message

    report_path = tmp_path / "pair.json"
    code, stdout, err = run_cli(
        "calibrate", path, "--image-topics", ",".join(topics), "--mode", "known_pose",
        "--output-dir", tmp_path / "offline", "--report", report_path,
    )  # fmt: skip
    assert code == 0, err + stdout
    report = json.loads(report_path.read_text())
    tf = ros_harness.MessageCollector()
    ros.node("pair_tf_listener").create_subscription(tf_message_type(), "/tf_static", tf, STATIC_TF_QOS)
    edges = {(t.header.frame_id, t.child_frame_id): t for t in tf.wait(what="/tf_static").transforms}
    assert set(edges) == {("world", "front_optical_frame"), ("front_optical_frame", "back_optical_frame")}
    T_front_world = np.asarray(report["T_camera_world"]["front"])
    np.testing.assert_allclose(
        conv.transform_to_matrix(edges[("world", "front_optical_frame")]), np.linalg.inv(T_front_world), atol=1e-9
    )
    np.testing.assert_allclose(
        conv.transform_to_matrix(edges[("front_optical_frame", "back_optical_frame")]),
        np.asarray(report["transforms"][0]["T"]),
        atol=1e-9,
    )
    # the chain gives the back camera's place in the world: the offline T_back_world
    T_world_back = conv.transform_to_matrix(edges[("world", "front_optical_frame")]) @ conv.transform_to_matrix(
        edges[("front_optical_frame", "back_optical_frame")]
    )
    np.testing.assert_allclose(T_world_back, np.linalg.inv(report["T_camera_world"]["back"]), atol=1e-8)
    player.close()
