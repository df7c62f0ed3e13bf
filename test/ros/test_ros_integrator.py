"""What a robot integrator hit (issue 11), each over real DDS on loopback: fails before the fix, passes after.

Two cameras, stray publishers, params files, disks that vanish, services in the
wrong order: the node says what happened and loses nothing.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
import ros_harness

ros_harness.require_ros()

import rclpy  # noqa: E402
import scene  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402
from sensor_msgs.srv import SetCameraInfo  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from test_ros_node import RELIABLE, Player, _client, _latched, _stored_calibration  # noqa: E402

from camcal_ros.bag.journal import journal_paths, load_journals  # noqa: E402
from camcal_ros.core.config import SessionConfig  # noqa: E402
from camcal_ros.core.errors import ConfigurationError  # noqa: E402
from camcal_ros.core.observations import ObservationSet  # noqa: E402
from camcal_ros.core.session import CalibrationSession  # noqa: E402
from camcal_ros.ros.node import CalibrationNode, main  # noqa: E402


@pytest.fixture(scope="module")
def frames():
    return scene.make_frames()


def _node(ros, name: str = "camcal", **params) -> CalibrationNode:
    params.setdefault("selection.motion_window_s", 0.0)  # isolated stills 1 s apart
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(CalibrationNode(name, context=ros.context, parameter_overrides=overrides))


def _warned(node: CalibrationNode, fragment: str) -> str:
    return ros_harness.wait_for(
        lambda: next((w for w in node.status()["warnings"] if fragment in w), None), what=f"a warning with {fragment!r}"
    )


def _saved_views(out: Path, frames, camera_name: str = "camera") -> int:
    """An earlier run's observations.npz (planar views of ``frames``) in ``out``."""
    config = SessionConfig.from_params(
        {"mode": "planar", "output_dir": str(out), "camera_name": camera_name, "selection": {"motion_window_s": 0.0}}
    )
    older = CalibrationSession(config)
    saved = sum(older.add_image(f.image, (k + 1) * 10**9).accepted for k, f in enumerate(frames[:4]))
    older.save_observations()
    return saved


# ----------------------------------------------------------------------------- two cameras


def test_each_camera_gets_its_own_output_dir_by_default(ros, tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))  # ~ in the default output_dir
    left = _node(ros, "camcal_left", mode="planar", image_topic="/left/image_raw", camera_name="left")
    right = _node(ros, "camcal_right", mode="planar", image_topic="/right/image_raw")  # no camera_name
    assert left.config.output_path == tmp_path / ".ros" / "camcal" / "left"
    assert right.config.output_path == tmp_path / ".ros" / "camcal" / "camcal_right"  # the node's name then
    assert left.status()["output_dir"] != right.status()["output_dir"]


def test_resume_refuses_the_views_of_another_camera(ros, tmp_path, frames):
    out = tmp_path / "shared"
    assert _saved_views(out, frames, camera_name="left") == 4
    with pytest.raises(ConfigurationError, match="of camera 'left'.*'right'"):
        _node(ros, mode="planar", output_dir=str(out), camera_name="right", resume=True)


def test_a_second_node_of_the_same_name_is_reported(ros, tmp_path):
    first = _node(ros, mode="planar", image_topic="/twin/image_raw", output_dir=str(tmp_path / "a"))
    _node(ros, mode="planar", image_topic="/twin/image_raw", output_dir=str(tmp_path / "b"))
    assert "give each camera its own name" in _warned(first, "2 nodes named /camcal")


# ----------------------------------------------------------------------------- views kept


def test_a_restart_without_resume_names_the_views_it_leaves_unused(ros, tmp_path, frames):
    out = tmp_path / "out"
    first = _node(ros, mode="planar", image_topic="/again/image_raw", output_dir=str(out))
    player = Player(ros, "/again/image_raw")
    for frame in frames[:3]:
        player.image(frame.image, player.next_stamp())
    ros_harness.wait_for(lambda: first.status()["journal"]["views_written"] >= 2, what="journaled views")
    ros.remove(first)

    second = _node(ros, mode="planar", image_topic="/again/image_raw", output_dir=str(out))
    warning = _warned(second, "from an earlier run, not used")
    assert "1 journal file with" in warning and "set resume: true" in warning


def test_save_never_replaces_more_views_with_fewer_silently(ros, tmp_path, frames):
    out = tmp_path / "out"
    assert _saved_views(out, frames) == 4
    _node(ros, mode="planar", image_topic="/fewer/image_raw", output_dir=str(out))  # resume: false, 0 views
    response = ros.call(_client(ros, "/camcal/save"), Trigger.Request())
    assert "held 4 views, more than the 0 saved now: kept as observations.previous.npz" in response.message
    assert len(ObservationSet.load(out / "observations.previous.npz")) == 4
    assert len(ObservationSet.load(out / "observations.npz")) == 0


def test_no_journal_file_until_the_first_view(ros, tmp_path):
    out = tmp_path / "out"
    node = _node(ros, mode="planar", image_topic="/idle/image_raw", output_dir=str(out))
    assert node.status()["journal"]["path"] == ""
    ros.remove(node)
    assert journal_paths(out) == []


def test_a_deleted_output_dir_gets_a_new_journal_with_every_view(ros, tmp_path, frames):
    import shutil

    out = tmp_path / "out"
    node = _node(ros, mode="planar", image_topic="/gone/image_raw", output_dir=str(out))
    player = Player(ros, "/gone/image_raw")
    for frame in frames[:2]:
        player.image(frame.image, player.next_stamp())
    ros_harness.wait_for(lambda: node.status()["journal"]["views_written"] >= 1, what="a journaled view")
    shutil.rmtree(out)  # the journal now writes to an unlinked inode
    for frame in frames[2:5]:
        player.image(frame.image, player.next_stamp())
    assert "was deleted while in use" in _warned(node, "was deleted while in use")
    views = node.status()["session"]["views_accepted"]
    ros_harness.wait_for(lambda: len(load_journals(out).views) >= views, what="every view in the new journal")


# ----------------------------------------------------------------------------- frames and publishers


def test_frames_come_from_the_views_used_and_reset_forgets_them(ros, tmp_path, frames):
    node = _node(ros, mode="known_pose", image_topic="/fr/image_raw", pose_topic="/fr/pose",
                 output_dir=str(tmp_path / "out"), **{"gates.min_coverage": 0.0})  # fmt: skip
    stray = Player(ros, "/fr/image_raw", "/fr/pose", frame_id="usb_cam")
    stray.pose(np.eye(4), stray.next_stamp(), frame="odom")  # one stray pose in odom
    stray.image(np.zeros_like(frames[0].image), stray.next_stamp())  # and one image of another driver
    ros_harness.wait_for(lambda: node.status()["session"]["frames_seen"] >= 1, what="the stray image")
    player = Player(ros, "/fr/image_raw", "/fr/pose", frame_id="cam_optical")
    player.stamp_ns = stray.stamp_ns
    player.play(frames, node, min_views=10)
    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=60.0)
    assert response.success, response.message
    assert _latched(ros, CameraInfo, "/camcal/camera_info").last.header.frame_id == "cam_optical"
    assert node.status()["calibration"]["transforms"][0] == "world -> cam_optical"
    assert node.status()["headline"].startswith("calibrated: RMS")  # not "collecting" after a success

    assert ros.call(_client(ros, "/camcal/reset"), Trigger.Request()).success
    assert node.frames.optical == "camera_optical_frame" and node.frames.world == "world"


def test_a_publisher_of_the_wrong_type_is_named(ros, tmp_path):
    node = _node(ros, mode="known_pose", image_topic="/wt/image_raw", pose_topic="/wt/pose",
                 output_dir=str(tmp_path / "out"))  # fmt: skip
    ros.node("tracker").create_publisher(TransformStamped, "/wt/pose", RELIABLE)
    warning = _warned(node, "of type geometry_msgs/msg/TransformStamped")
    assert "on topic /wt/pose, expected geometry_msgs/msg/PoseStamped" in warning and "pose_type" in warning
    assert node.status()["qos"]["pose"]["reliability"] == "waiting for a publisher"  # not counted as one


# ----------------------------------------------------------------------------- parameters


def _node_from_command_line(tmp_path, yaml_text: str, *extra: str):
    params = tmp_path / "params.yaml"
    params.write_text(yaml_text)
    args = ["camcal_node", "--ros-args", "--params-file", str(params), *extra]
    context = rclpy.Context()
    rclpy.init(context=context, args=args)
    return context, args


def test_the_shipped_style_params_file_applies_to_a_renamed_node_and_an_unmatched_one_is_named(tmp_path):
    body = "  ros__parameters:\n    mode: planar\n    output_dir: {out}\n    target:\n      cols: 7\n"
    context, args = _node_from_command_line(
        tmp_path, "/**:\n" + body.format(out=tmp_path / "a"), "-r", "__node:=camcal_left"
    )
    try:
        node = CalibrationNode(context=context, command_line=args)
        assert node.get_name() == "camcal_left" and node.config.target.cols == 7
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)

    context, args = _node_from_command_line(
        tmp_path, "camcal:\n" + body.format(out=tmp_path / "b"), "-r", "__node:=camcal_left"
    )
    try:
        node = CalibrationNode(context=context, command_line=args)
        assert node.config.target.cols == 9  # rcl applies nothing of it...
        warning = next(w for w in node.status()["warnings"] if "has no section for node /camcal_left" in w)
        assert "key it '/**:'" in warning  # ...and the node says so
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("value, expected", [("[]", ()), ("'skew, k3'", ("skew", "k3")), ("[skew]", ("skew",))])
def test_fix_is_taken_as_the_offline_cli_takes_it(tmp_path, value, expected):
    text = f"/**:\n  ros__parameters:\n    mode: planar\n    output_dir: {tmp_path / 'out'}\n    fix: {value}\n"
    context, args = _node_from_command_line(tmp_path, text)
    try:
        node = CalibrationNode(context=context, command_line=args)
        assert tuple(node.config.fix) == expected
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_a_missing_params_file_is_a_clear_error(tmp_path, capsys):
    assert main(["camcal_node", "--ros-args", "--params-file", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml does not exist (--params-file)" in err and "Traceback" not in err


def test_an_integer_for_a_number_parameter_is_accepted_at_run_time(ros, tmp_path):
    node = _node(ros, mode="planar", image_topic="/int/image_raw", output_dir=str(tmp_path / "out"))
    (result,) = node.set_parameters([Parameter("commit_timeout_s", value=3)])
    assert result.successful, result.reason
    assert node.get_parameter("commit_timeout_s").value == 3.0


def test_rectify_alpha_changes_are_published_at_once(ros, tmp_path, frames):
    node = _node(ros, mode="planar", image_topic="/alpha/image_raw", output_dir=str(tmp_path / "out"),
                 **{"gates.min_coverage": 0.0})  # fmt: skip
    player = Player(ros, "/alpha/image_raw")
    player.play(frames, node, min_views=10)
    assert ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=60.0).success
    infos = _latched(ros, CameraInfo, "/camcal/camera_info")
    before = np.array(infos.last.p)
    (result,) = node.set_parameters([Parameter("rectify_alpha", value=1.0)])
    assert result.successful
    infos.wait(2, what="CameraInfo re-published with the new alpha")
    assert not np.allclose(np.array(infos.last.p), before)


# ----------------------------------------------------------------------------- services


def test_a_hung_commit_does_not_block_save_or_reset(ros, tmp_path):
    path = _stored_calibration(tmp_path)
    release = threading.Event()

    def hung(request, response):
        release.wait(20.0)
        response.success = True
        return response

    from rclpy.callback_groups import ReentrantCallbackGroup

    ros.node("hung_driver").create_service(
        SetCameraInfo, "/hung/set_camera_info", hung, callback_group=ReentrantCallbackGroup()
    )
    _node(ros, mode="planar", image_topic="/hung/image_raw", output_dir=str(tmp_path / "out"),
          calibration_url=f"file://{path}", set_camera_info_service="/hung/set_camera_info",
          commit_timeout_s=20.0)  # fmt: skip
    commit = _client(ros, "/camcal/commit")
    assert commit.wait_for_service(timeout_sec=ros_harness.DEFAULT_TIMEOUT_S)
    pending = commit.call_async(Trigger.Request())
    try:
        reset = ros.call(_client(ros, "/camcal/reset"), Trigger.Request())
        saved = ros.call(_client(ros, "/camcal/save"), Trigger.Request())
        assert reset.success and saved.success, (reset.message, saved.message)
        assert not pending.done()  # answered while the commit still waits for the driver
    finally:
        release.set()
    assert ros.result(pending, what="the commit").success


def test_an_image_too_large_to_decode_is_refused_before_decoding(ros, tmp_path):
    """A PNG whose header says 20000 x 20000 (400 MP, 1.6 GB as RGBA) is refused from its
    header; before, the node decoded it (a 256 MB PNG took it to 0.9 GB)."""
    import struct
    import zlib

    from sensor_msgs.msg import CompressedImage

    node = _node(
        ros, mode="planar", image_topic="/big/image_raw", image_transport="compressed",
        output_dir=str(tmp_path / "out"),
    )  # fmt: skip
    ihdr = struct.pack(">IIBBBBB", 20000, 20000, 8, 0, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    publisher = ros.node("big_camera").create_publisher(CompressedImage, "/big/image_raw/compressed", RELIABLE)
    ros_harness.wait_for(lambda: publisher.get_subscription_count() == 1, what="the node's subscription")
    publisher.publish(CompressedImage(format="png", data=png))
    ros_harness.wait_for(lambda: node.status()["rejected"].get("image.too_large") == 1, what="the refusal")
    assert node.status()["session"]["frames_seen"] == 0  # never decoded, never detected


def test_negative_stamps_are_named_in_status_and_logged(ros, tmp_path, frames, capfd):
    """Before: 'waiting for images' with every image rejected as 'bad image' and nothing logged."""
    from camcal_ros.ros import conversions as conv

    node = _node(ros, mode="planar", image_topic="/neg/image_raw", output_dir=str(tmp_path / "out"))
    publisher = ros.node("neg_camera").create_publisher(type(conv.numpy_to_image(frames[0].image, "mono8")),
                                                        "/neg/image_raw", RELIABLE)  # fmt: skip
    ros_harness.wait_for(lambda: publisher.get_subscription_count() == 1, what="the node's subscription")
    for k in range(3):
        msg = conv.numpy_to_image(frames[k].image, "mono8", "cam")
        msg.header.stamp.sec = -5 + k  # a driver with a broken clock
        publisher.publish(msg)
    ros_harness.wait_for(lambda: node.status()["session"]["frames_seen"] == 3, what="the three images")
    headline = node.status()["headline"]
    assert headline.startswith("no usable images on /neg/image_raw: 3 rejected"), headline
    assert "image stamp must be integer nanoseconds >= 0" in headline
    err: list[str] = []

    def logged() -> bool:
        err.append(capfd.readouterr().err)  # each read consumes: keep what was read
        return "rejected image message (bad_image)" in "".join(err)

    ros_harness.wait_for(logged, what="the log line", timeout_s=5.0)
