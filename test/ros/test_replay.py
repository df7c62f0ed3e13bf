"""``camcal replay``: a recording published over real Fast DDS (loopback, isolated domain).

* every image and pose arrives, in recorded order, none before its time
  ``start + (log_time - first) / rate`` (a lower bound that holds by
  construction; the only upper bound is a loose one on the whole run);
* ``--loop`` starts over (stamps jump back) and the stop event ends it;
* Ctrl-C stops the command cleanly with exit status 0;
* replayed into the calibration node, ``/camcal/calibrate`` publishes a
  CameraInfo that agrees with the ground truth within the uncertainty and with
  ``camcal calibrate`` on the same recording to 1e-9: the same session code
  accepted the same views.
"""

from __future__ import annotations

import contextlib
import io
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import ros_harness

ros_harness.require_ros()

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from camcal_ros.bag.messages import pose_stamped_message, stamp_to_ns  # noqa: E402
from camcal_ros.bag.reader import BagReader  # noqa: E402
from camcal_ros.bag.writer import BagWriter, QosProfile  # noqa: E402
from camcal_ros.cli import main  # noqa: E402
from camcal_ros.commands.replay import BagPlayer, replay_bag, topic_qos  # noqa: E402
from camcal_ros.core.camera_yaml import read_camera_yaml  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import LATCHED_QOS  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
IMAGE_TOPIC, POSE_TOPIC = "/camera/image_raw", "/target_pose"
# Deep enough to hold the whole recording: nothing may be dropped by the subscriber's history.
RECEIVE_ALL = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE)
# Recorded 1 frame/s: replayed 10x faster for transport, 5x into the node, whose
# detection takes up to ~0.2 s on a frame without the board (no frame may be dropped).
RATE = 10.0
NODE_RATE = 5.0


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "synth.mcap"
    # Poses at 10 Hz (frames every 0.4 s get an exact pose stamp): replayed
    # 5x that is 50 poses/s. At 250/s the node, spun by the test harness, lost
    # 1-40 % of them in its subscription queue (depth 100), which changes views.
    # Frames 0.4 s apart: within selection.motion_window_s, so the second frame of
    # each key pose is confirmed still and becomes a view.
    code, _, err = run_cli(
        "synth",
        "--output",
        path,
        "--views",
        "25",
        "--seed",
        "5",
        "--fps",
        "2.5",
        "--pose-rate",
        "10",
        "--dwell-frames",
        "2",
        "--motion-frames",
        "0",
        "--supersample",
        "2",
    )
    assert code == 0, err
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """Ten poses 20 ms apart: enough to see order, loops and stopping."""
    path = tmp_path_factory.mktemp("tiny") / "poses.mcap"
    with BagWriter(path, compression="none") as bag:
        bag.add_topic(POSE_TOPIC, "geometry_msgs/msg/PoseStamped", qos=[QosProfile(reliability="reliable")])
        for i in range(10):
            T = np.eye(4)
            T[0, 3] = 0.01 * i
            bag.write(POSE_TOPIC, pose_stamped_message(T, 5_000_000_000 + i * 20_000_000, "world"))
    return path


def _recorded_stamps(path: Path, topic: str) -> list[int]:
    return [stamp_to_ns(m.message.header.stamp) for m in BagReader(path).messages([topic])]


class Arrivals:
    """Header stamps and monotonic arrival times of one topic."""

    def __init__(self) -> None:
        self.items: list[tuple[int, float]] = []
        self._lock = threading.Lock()

    def __call__(self, msg) -> None:
        now = time.monotonic()
        with self._lock:
            self.items.append((conv.stamp_to_ns(msg.header.stamp), now))

    def count(self) -> int:
        with self._lock:
            return len(self.items)


def _matched(player: BagPlayer, listener, topics) -> None:
    """Wait until writer and reader have matched each other (volatile: nothing earlier is delivered)."""
    for topic in topics:
        readers = [s for s in listener.subscriptions if s.topic_name == topic]
        ros_harness.wait_for(
            lambda topic=topic, readers=readers: (
                player.publishers[topic].get_subscription_count() >= len(readers) > 0
                and all(s.get_publisher_count() > 0 for s in readers)
            ),
            what=f"{topic} to match",
        )


def test_every_image_and_pose_arrives_in_order_not_before_its_scaled_time(ros, recording):
    listener = ros.node("replay_listener")
    arrivals = {IMAGE_TOPIC: Arrivals(), POSE_TOPIC: Arrivals()}
    listener.create_subscription(Image, IMAGE_TOPIC, arrivals[IMAGE_TOPIC], RECEIVE_ALL)
    listener.create_subscription(PoseStamped, POSE_TOPIC, arrivals[POSE_TOPIC], RECEIVE_ALL)
    player = BagPlayer(ros.node("replay_player"), recording, topics=[IMAGE_TOPIC, POSE_TOPIC])
    _matched(player, listener, arrivals)
    published = []
    stats = player.play(rate=RATE, on_publish=published.append)

    expected = {t: _recorded_stamps(recording, t) for t in arrivals}
    for topic, got in arrivals.items():
        ros_harness.wait_for(
            lambda got=got, topic=topic: got.count() >= len(expected[topic]), what=f"every {topic} message"
        )
    assert stats.messages == sum(len(v) for v in expected.values()) and not stats.stopped

    first_log_ns = min(p.log_time_ns for p in published)
    log_time = {(p.topic, p.log_time_ns) for p in published}
    for topic, got in arrivals.items():
        stamps = [s for s, _ in got.items]
        assert stamps == expected[topic]  # all of them, once, in recorded order
        for stamp, arrived in got.items:
            assert (topic, stamp) in log_time  # synth logs at the header stamp
            due = stats.started_s + (stamp - first_log_ns) * 1e-9 / RATE
            assert arrived >= due
    span_s = (max(p.log_time_ns for p in published) - first_log_ns) * 1e-9
    # scaled, not real time: a loose bound (twice the scaled span + 2 s), against 10x for unscaled
    assert span_s / RATE <= stats.finished_s - stats.started_s < 2 * span_s / RATE + 2.0
    player.close()


def test_loop_starts_over_until_stopped(ros, tiny):
    listener = ros.node("loop_listener")
    got = Arrivals()
    listener.create_subscription(PoseStamped, POSE_TOPIC, got, RECEIVE_ALL)
    player = BagPlayer(ros.node("loop_player"), tiny)
    _matched(player, listener, [POSE_TOPIC])
    stop = threading.Event()

    def on_publish(p) -> None:
        if p.loop == 2:  # the first message of the third pass
            stop.set()

    stats = player.play(rate=1.0, loop=True, stop_event=stop, on_publish=on_publish)
    assert stats.stopped and stats.loops == 3 and stats.messages == 21
    ros_harness.wait_for(lambda: got.count() >= 21, what="two passes and one message")
    stamps = [s for s, _ in got.items]
    recorded = _recorded_stamps(tiny, POSE_TOPIC)
    assert stamps == recorded + recorded + recorded[:1]  # time jumps back at each restart
    player.close()


def test_replayed_topics_keep_their_recorded_qos_and_camera_info_is_latched():
    offered = "- history: unknown\n  depth: 0\n  reliability: best_effort\n  durability: volatile\n"
    assert topic_qos("/camera/image_raw", "sensor_msgs/msg/Image", offered).reliable is False
    latched = topic_qos("/camera/camera_info", "sensor_msgs/msg/CameraInfo", "")
    assert latched.transient_local and latched.depth == 1
    assert topic_qos("/tf_static", "tf2_msgs/msg/TFMessage", offered).transient_local


def test_ctrl_c_stops_the_command_cleanly(ros, tiny):
    listener = ros.node("sigint_listener")
    got = Arrivals()
    listener.create_subscription(PoseStamped, POSE_TOPIC, got, RECEIVE_ALL)
    proc = subprocess.Popen(
        [sys.executable, "-m", "camcal_ros.cli", "replay", str(tiny), "--loop", "--delay", "0.5"],
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ros_harness.wait_for(
            lambda: got.count() >= 15 or proc.poll() is not None, timeout_s=60.0, what="the replay to loop"
        )
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "stopped after" in stderr and "Traceback" not in stderr


def _make_node(ros, tmp_path: Path) -> CalibrationNode:
    overrides = [
        Parameter("output_dir", value=str(tmp_path / "node")),
        # A replay publishes reliably; subscribe reliably so no image is lost on the wire.
        Parameter("image_reliability", value="reliable"),
        Parameter("pose_reliability", value="reliable"),
    ]
    return ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))


def test_node_fed_by_replay_equals_offline_calibration_and_the_truth(ros, recording, tmp_path):
    from test_cli_calibrate_bag import N_SIGMA, PIXEL_FLOOR_PX

    node = _make_node(ros, tmp_path)
    camera_info = ros_harness.MessageCollector()
    ros.node("camera_info_listener").create_subscription(CameraInfo, "/camcal/camera_info", camera_info, LATCHED_QOS)
    player = BagPlayer(ros.node("node_player"), recording)
    _matched(player, node, (IMAGE_TOPIC, POSE_TOPIC))
    stats = player.play(rate=NODE_RATE)
    n_images, n_poses = stats.per_topic[IMAGE_TOPIC], stats.per_topic[POSE_TOPIC]

    # every image and pose reached the session: none lost on the wire or in a queue
    ros_harness.wait_until_taken(node, n_images, n_poses, timeout_s=60.0)
    status = node.status()
    assert status["session"]["frames_seen"] == n_images
    assert status["dropped_frames"] == 0 and status["rejected_total"] == 0, status

    client = ros.node("calibrate_client").create_client(Trigger, "/camcal/calibrate")
    response = ros.call(client, Trigger.Request(), timeout_s=60.0)
    assert response.success, response.message
    info = camera_info.wait(what="/camcal/camera_info")

    code, _, stderr = run_cli(
        "calibrate", recording, "--output", tmp_path / "camera.yaml", "--report", tmp_path / "report.json"
    )
    assert code == 0, stderr
    report = json.loads((tmp_path / "report.json").read_text())
    offline = read_camera_yaml(tmp_path / "camera.yaml")

    # the same frames became views, for the same reasons
    session = node.status()["session"]
    assert session["views_accepted"] == len(report["views"]["observations"])
    assert session["rejected"] == report["views"]["frames_rejected"]
    # hence the same numbers
    np.testing.assert_allclose(np.reshape(info.k, (3, 3)), offline.K, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(info.d, offline.distortion.coefficients, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.reshape(info.p, (3, 4)), offline.P, rtol=1e-9, atol=1e-9)

    # and the live CameraInfo is the true camera, within its uncertainty (see test_cli_calibrate_bag;
    # the reported sigma includes the recording's pose noise, estimated by pose_noise: auto)
    truth = report["ground_truth"]
    std = node.status()["calibration"]["std"]
    K = np.reshape(info.k, (3, 3))
    for name, value in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
        sigma = std[name]
        assert abs(value - truth[name]) <= N_SIGMA * sigma + PIXEL_FLOOR_PX, (name, value, truth[name], sigma)
    player.close()


def test_replay_bag_plays_a_whole_recording_and_removes_its_publishers(ros, tiny):
    player_node = ros.node("oneshot_player")
    stats = replay_bag(player_node, tiny, rate=1.0)
    assert stats.messages == 10 and stats.loops == 1 and not stats.stopped and stats.damage is None
    assert not [p for p in player_node.publishers if p.topic_name == POSE_TOPIC]


def test_replay_waits_for_a_subscriber_before_the_first_message(ros, tiny):
    """Frames published before the node's subscription matched were neither received nor
    counted lost (16 of 131); the player now waits for a subscriber on every topic."""
    player = BagPlayer(ros.node("waiting_player"), tiny)
    assert player.wait_for_subscribers(0.2) == [POSE_TOPIC]  # nobody there: named after the wait
    got = ros_harness.MessageCollector()
    ros.node("late_listener").create_subscription(PoseStamped, POSE_TOPIC, got, 10)
    assert player.wait_for_subscribers(ros_harness.DEFAULT_TIMEOUT_S) == []
    player.close()
