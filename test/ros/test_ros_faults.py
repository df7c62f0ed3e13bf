"""What the node does when the world misbehaves, over real Fast DDS on loopback.

Each test feeds the node (in this process, or in its own for the burst) one
fault a robot cell produces: motion capture dropping out, a camera switching
resolution, a bag replayed in a loop, a burst of frames far above the expected
rate, calibrations that cannot succeed, a broken stored calibration, a hostile
camera name, a disk that fails mid-save. Each checks what a user relies on:
the node says what happened, keeps what it collected, and never replaces a
good published calibration or file with a bad or partial one.
"""

from __future__ import annotations

import errno
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import ros_harness

ros_harness.require_ros()

import cv2  # noqa: E402
import fault_harness  # noqa: E402
import scene  # noqa: E402
from fault_harness import Camera, NodeProcess, StatusListener  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from camcal_ros.core import fileio  # noqa: E402
from camcal_ros.core.camera_yaml import (  # noqa: E402
    CameraCalibration,
    read_camera_yaml,
    sanitize_camera_name,
    write_camera_yaml,
)
from camcal_ros.core.errors import ConvergenceError  # noqa: E402
from camcal_ros.core.intrinsics import Distortion, Intrinsics  # noqa: E402
from camcal_ros.core.transforms import invert_transform  # noqa: E402
from camcal_ros.ros import conversions as conv  # noqa: E402
from camcal_ros.ros.node import CalibrationNode  # noqa: E402
from camcal_ros.ros.qos import LATCHED_QOS, STATIC_TF_QOS  # noqa: E402
from camcal_ros.ros.tf_publisher import tf_message_type  # noqa: E402

#: Another image size for the resolution switch: the same views upscaled by 4/3.
LARGE_SIZE = (640, 480)
#: Selection that accepts repeated views (to reach the solver with degenerate data).
ACCEPT_REPEATS = {
    "selection.min_view_difference": 0.0,
    "selection.min_pose_translation_m": 0.0,
    "selection.min_pose_rotation_deg": 0.0,
}


@pytest.fixture(scope="module")
def frames():
    return scene.make_frames()


def _node(ros, tmp_path: Path, **params) -> CalibrationNode:
    # isolated stills 1 s apart: the stillness check (selection.motion_window_s) is off
    values = {
        "output_dir": str(tmp_path / "out"),
        "image_reliability": "reliable",
        "pose_reliability": "reliable",
        "selection.motion_window_s": 0.0,
    }
    values.update(params)
    overrides = [Parameter(name, value=value) for name, value in values.items()]
    return ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))


def _handled(node: CalibrationNode) -> int:
    """Frames the node is done with: seen by the session, dropped by its queue or refused."""
    status = node.status()
    return status["session"]["frames_seen"] + status["dropped_frames"] + status["rejected_total"]


def _camera(ros, name: str, image_topic: str, pose_topic: str = "", node: CalibrationNode | None = None) -> Camera:
    camera = Camera(ros, image_topic, pose_topic, name=name)
    camera.wait_for_node(ros_harness.DEFAULT_TIMEOUT_S)
    if node is not None:
        camera.pace_with(lambda: _handled(node))
    return camera


def _settled(node: CalibrationNode, frames_seen: int, allow_pending: bool = False) -> dict:
    """The node's status once it has seen ``frames_seen`` frames and its queue is empty."""

    def done():
        status = node.status()
        session = status["session"]
        idle = status["queued_frames"] == 0 and (allow_pending or session["frames_pending"] == 0)
        return status if session["frames_seen"] >= frames_seen and idle else None

    try:
        return ros_harness.wait_for(done, timeout_s=30.0, what=f"the node to process {frames_seen} frames")
    except BaseException:
        print("node status at the timeout:", node.status())  # shown by pytest with the failure
        raise


def _call(ros, service: str, timeout_s: float = 60.0) -> Trigger.Response:
    client = ros.node(f"client_{service.strip('/').replace('/', '_')}_{time.monotonic_ns()}").create_client(
        Trigger, service
    )
    return ros.call(client, Trigger.Request(), timeout_s=timeout_s)


def _latched(ros, msg_type, topic: str, qos=LATCHED_QOS):
    """What a late joiner receives on a latched topic now."""
    collector = ros_harness.MessageCollector()
    ros.node(f"late_{topic.strip('/').replace('/', '_')}_{time.monotonic_ns()}").create_subscription(
        msg_type, topic, collector, qos
    )
    return collector.wait(1, what=f"latched {topic}")


def _stored_calibration(path: Path, fx: float = 450.0) -> Path:
    stored = CameraCalibration.from_intrinsics(
        Intrinsics(fx, fx, 240.0, 180.0), Distortion("plumb_bob", ()), scene.IMAGE_SIZE, "stored"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_camera_yaml(path, stored)


# ----------------------------------------------------------------------------- streams


def test_pose_topic_stopping_pauses_collection_and_says_so(ros, tmp_path, frames):
    node = _node(
        ros, tmp_path, mode="known_pose", image_topic="/pf/image_raw", pose_topic="/pf/pose", no_pose_warning_s=2.0
    )
    status_topic = StatusListener(ros, "pf_status")
    camera = _camera(ros, "pf_camera", "/pf/image_raw", "/pf/pose", node=node)
    for frame in frames[:5]:
        camera.view(frame.image, frame.T_world_tracked)
    before = _settled(node, 5)["session"]
    assert before["views_accepted"] == 5 and "no poses" not in before["message"]

    # motion capture drops out; the camera goes on (stamps 1 s apart)
    for frame in frames[5:10]:
        camera.view(frame.image)
    paused = _settled(node, 10, allow_pending=True)["session"]
    assert paused["message"].startswith("no poses on /pf/pose for"), paused["message"]
    assert paused["views_accepted"] == 5  # nothing collected without a pose
    # each frame waited for a pose; those older than pending_timeout_s (stream time) were refused
    assert sum(paused["rejected"].values()) + paused["frames_pending"] == 5
    assert paused["rejected"].get("pose stale", 0) >= 3
    status_topic.wait(
        lambda s: s["session"]["message"].startswith("no poses on /pf/pose"), "~/status saying the poses stopped"
    )

    # the poses come back: collection resumes, the warning goes
    for frame in frames[10:14]:
        camera.view(frame.image, frame.T_world_tracked)
    resumed = _settled(node, 14)["session"]
    assert resumed["views_accepted"] >= 5 + 3
    assert "no poses" not in resumed["message"]


def test_resolution_change_keeps_views_apart_and_calibrates_the_current_size(ros, tmp_path, frames):
    node = _node(ros, tmp_path, mode="planar", image_topic="/rc/image_raw")
    camera = _camera(ros, "rc_camera", "/rc/image_raw", node=node)
    for frame in frames:
        camera.view(frame.image)
    small = _settled(node, len(frames))["session"]["views_accepted"]
    first = _call(ros, "/camcal/calibrate")
    assert first.success, first.message

    large = [cv2.resize(f.image, LARGE_SIZE, interpolation=cv2.INTER_LINEAR) for f in frames]
    for image in large[:3]:
        camera.view(image)
    status = _settled(node, len(frames) + 3)
    size_text = "x".join(map(str, LARGE_SIZE))
    small_text = "x".join(map(str, scene.IMAGE_SIZE))
    assert status["session"]["views_by_size"] == {small_text: small, size_text: 3}
    assert any(
        w.startswith(f"image size changed from {small_text} to {size_text}") for w in status["session"]["warnings"]
    )

    # three views at the new size are not enough; the views at the old size are not mixed in
    refused = _call(ros, "/camcal/calibrate")
    assert not refused.success
    assert f"not used, another image size: {small} views at {small_text}" in refused.message
    assert "previous calibration stays published" in refused.message
    info = _latched(ros, CameraInfo, "/camcal/camera_info")
    assert (info.width, info.height) == scene.IMAGE_SIZE

    for image in large[3:]:
        camera.view(image)
    _settled(node, 2 * len(frames))
    second = _call(ros, "/camcal/calibrate")
    assert second.success, second.message
    assert f"not used, another image size: {small} views at {small_text}" in second.message
    info = _latched(ros, CameraInfo, "/camcal/camera_info")
    assert (info.width, info.height) == LARGE_SIZE
    # the upscaled views are the same camera with focal lengths 4/3 larger (rendering: within 1 %)
    assert info.k[0] == pytest.approx(scene.INTRINSICS.fx * LARGE_SIZE[0] / scene.IMAGE_SIZE[0], rel=0.01)


def test_time_jumping_back_resets_buffers_with_a_warning_and_keeps_views(ros, tmp_path, frames):
    node = _node(ros, tmp_path, mode="known_pose", image_topic="/tj/image_raw", pose_topic="/tj/pose")
    camera = _camera(ros, "tj_camera", "/tj/image_raw", "/tj/pose", node=node)
    for frame in frames[:7]:
        camera.view(frame.image, frame.T_world_tracked, pause_s=0.1)
    before = _settled(node, 7)["session"]["views_accepted"]
    assert before >= 6

    camera.stamp_ns = 10 * 10**9  # the bag starts over (or the simulator was reset): ~1000 s back
    for frame in frames[7:]:
        camera.view(frame.image, frame.T_world_tracked, pause_s=0.1)
    status = _settled(node, len(frames))
    assert status["time_jumps"] == 1
    assert any("time went backwards" in w for w in status["session"]["warnings"]), status["session"]["warnings"]
    # the views from before the jump are kept, and collection went on after it
    # (the first frame after the jump may lose its pose with the cleared buffer)
    assert status["session"]["views_accepted"] >= before + len(frames[7:]) - 2


@pytest.mark.slow  # 16 s on the 2-core machine (full suite, --durations)
def test_a_burst_at_ten_times_the_frame_rate_is_bounded(ros, tmp_path, frames):
    """300 Hz of 640x480 for 10 s at a node that detects at about 60 Hz: its queue stays
    at queue_size, drops are counted, memory stays flat, and it still answers."""
    rate_hz, duration_s, queue_size = 300.0, 10.0, 5
    params = fault_harness.write_params(
        tmp_path / "burst.yaml",
        {"mode": "planar", "image_topic": "/burst/image_raw", "queue_size": queue_size, "journal": False},
    )
    status = StatusListener(ros, "burst_status")
    camera = Camera(ros, "/burst/image_raw", name="burst_camera", reliable=False)
    pool = [camera.serialized_image(cv2.resize(f.image, LARGE_SIZE)) for f in frames]
    with NodeProcess(params, {"output_dir": tmp_path / "out"}, tmp_path / "burst.log") as node:
        camera.wait_for_node()
        for data in pool:  # warm up at a camera's pace: allocations of a normal run happen here
            camera.publish_serialized(data, camera.next_stamp())
            time.sleep(0.05)
        status.wait(
            lambda s: s["session"]["frames_seen"] >= len(pool) // 2 and s["queued_frames"] == 0,
            "the warm-up frames",
            timeout_s=30.0,
        )
        baseline_rss = node.rss_bytes()

        rss = [baseline_rss]
        sampling = threading.Event()

        def sample():
            while not sampling.wait(0.25):
                rss.append(node.rss_bytes())

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        sent, start = 0, time.monotonic()
        period_s = 1.0 / rate_hz
        while time.monotonic() - start < duration_s:
            camera.publish_serialized(pool[sent % len(pool)], camera.next_stamp(period_s))
            sent += 1
            delay = start + sent * period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        achieved_hz = sent / (time.monotonic() - start)
        sampling.set()
        sampler.join(timeout=10.0)

        final = status.wait(
            lambda s: s["queued_frames"] == 0 and s["session"]["frames_seen"] > len(pool),
            "the queue to drain",
            timeout_s=30.0,
            since=status.count(),
        )
        during = status.history
        # still answering: calibrate says what it thinks of the views it kept
        response = ros.call(
            ros.node("burst_client").create_client(Trigger, "/camcal/calibrate"), Trigger.Request(), timeout_s=60.0
        )
        # a real answer: a calibration, or a failure that says why (never an internal error)
        assert response.success or response.message.startswith(("calibration failed", "calibration rejected")), (
            response.message
        )
        assert node.interrupt() == 0, node.output()[-3000:]

    # How fast Python could publish is not the test (a loaded machine manages less); what
    # came is: the queue stayed bounded, every drop was counted, memory stayed flat.
    assert sent >= 10 * queue_size, f"only {sent} frames sent ({achieved_hz:.0f} Hz)"
    assert max(s["queued_frames"] for s in during) <= queue_size
    received = final["session"]["frames_seen"] - len(pool)
    dropped = final["dropped_frames"]
    assert final["session"]["frames_dropped"] == dropped
    assert received + dropped <= sent  # the rest was lost on the wire (best effort), never queued
    growth_mb = (max(rss) - baseline_rss) / 2**20
    assert growth_mb < 100.0, f"RSS grew {growth_mb:.0f} MB during the burst"


# ----------------------------------------------------------------------------- calibrations that cannot succeed


@pytest.mark.parametrize(
    "case, fragment",
    [
        ("no data", "no views yet"),
        ("board never moved", "coplanar"),
        ("all views identical", "same orientation in every view"),
    ],
)
def test_calibrate_on_unusable_data_fails_clearly_and_keeps_the_views(ros, tmp_path, frames, case, fragment):
    mode = "known_pose" if case == "board never moved" else "planar"
    node = _node(ros, tmp_path, mode=mode, image_topic="/cu/image_raw", pose_topic="/cu/pose", **ACCEPT_REPEATS)
    if case != "no data":
        camera = _camera(ros, "cu_camera", "/cu/image_raw", "/cu/pose" if mode == "known_pose" else "", node=node)
        frame = frames[4]
        for _ in range(12):  # the same image (and the same tracked pose) again and again
            camera.view(frame.image, frame.T_world_tracked if mode == "known_pose" else None)
        _settled(node, 12)
    views = node.status()["session"]["views_accepted"]

    response = _call(ros, "/camcal/calibrate")

    assert not response.success
    assert response.message.startswith("calibration failed: ") and fragment in response.message, response.message
    status = node.status()
    assert status["session"]["views_accepted"] == views == (0 if case == "no data" else 12)
    assert status["last_calibration"]["success"] is False and status["calibration"] is None


def test_wrong_pose_is_left_out_and_named_and_failures_never_replace_outputs(ros, tmp_path, frames, monkeypatch):
    out = tmp_path / "out"
    stored = _stored_calibration(tmp_path / "stored.yaml")
    node = _node(
        ros,
        tmp_path,
        mode="known_pose",
        image_topic="/wp/image_raw",
        pose_topic="/wp/pose",
        calibration_url=f"file://{stored}",
    )
    assert _call(ros, "/camcal/save").success  # the stored calibration, saved
    stored_bytes = (out / "camera.yaml").read_bytes()

    # one mocap glitch: view 6's pose is 20 degrees and 6 cm off
    camera = _camera(ros, "wp_camera", "/wp/image_raw", "/wp/pose", node=node)
    wrong = 6
    T_glitch = np.eye(4)
    T_glitch[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(20.0)]))[0]
    T_glitch[:3, 3] = [0.05, -0.03, 0.02]
    stamps = [
        camera.view(f.image, T_glitch @ f.T_world_tracked if k == wrong else f.T_world_tracked)
        for k, f in enumerate(frames)
    ]
    _settled(node, len(frames))

    response = _call(ros, "/camcal/calibrate")
    assert response.success, response.message
    assert f"left out 1 view: image at {stamps[wrong] * 1e-9:.6f} s" in response.message
    rejected = node.status()["last_calibration"]["rejected_views"]
    assert [r["stamp_ns"] for r in rejected] == [stamps[wrong]]
    extrinsic = _latched(ros, TransformStamped, "/camcal/extrinsic")
    T_camera_world = invert_transform(conv.transform_to_matrix(extrinsic))
    # without the glitch the camera pose is right (the glitch alone would move it by centimetres)
    assert np.linalg.norm(T_camera_world[:3, 3] - scene.T_CAMERA_WORLD[:3, 3]) < 2e-3
    published = _latched(ros, CameraInfo, "/camcal/camera_info")
    tf_before = None
    if tf_message_type() is not None:
        tf_before = _latched(ros, tf_message_type(), "/tf_static", STATIC_TF_QOS)

    # the disk fails in the middle of /save: observations.npz is written, camera.yaml is not
    real_write_all, writes = fileio._write_all, []

    def failing_write_all(fd, payload):
        writes.append(len(payload))
        if len(writes) == 2:
            real_write_all(fd, payload[: len(payload) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write_all(fd, payload)

    monkeypatch.setattr(fileio, "_write_all", failing_write_all)
    failed_save = _call(ros, "/camcal/save")
    monkeypatch.setattr(fileio, "_write_all", real_write_all)
    assert not failed_save.success
    assert "save failed after writing observations.npz" in failed_save.message
    assert "No space left on device" in failed_save.message
    assert (out / "camera.yaml").read_bytes() == stored_bytes  # the previous file, whole
    assert not list(out.glob(".*.tmp"))  # no half-written temporary left behind

    saved = _call(ros, "/camcal/save")
    assert saved.success, saved.message
    saved_files = {name: (out / name).read_bytes() for name in ("camera.yaml", "report.json", "observations.npz")}
    assert read_camera_yaml(out / "camera.yaml").K[0, 0] == pytest.approx(published.k[0])

    # a calibration that fails replaces nothing: not CameraInfo, not the TF, not the files
    def diverging(*args, **kwargs):
        raise ConvergenceError("the solve diverged (injected)")

    monkeypatch.setattr(node.session, "solve", diverging)
    failed = _call(ros, "/camcal/calibrate")
    assert not failed.success and "previous calibration stays published" in failed.message
    assert _latched(ros, CameraInfo, "/camcal/camera_info").header.stamp == published.header.stamp
    assert _latched(ros, TransformStamped, "/camcal/extrinsic").header.stamp == extrinsic.header.stamp
    if tf_before is not None:
        tf_after = _latched(ros, tf_message_type(), "/tf_static", STATIC_TF_QOS)
        assert [t.header.stamp for t in tf_after.transforms] == [t.header.stamp for t in tf_before.transforms]
    assert {name: (out / name).read_bytes() for name in saved_files} == saved_files
    assert node.status()["calibration"]["source"] == "calibrate"


def test_a_bug_met_by_one_message_or_request_costs_only_that(ros, tmp_path, frames, monkeypatch):
    node = _node(ros, tmp_path, mode="known_pose", image_topic="/bg/image_raw", pose_topic="/bg/pose")
    camera = _camera(ros, "bg_camera", "/bg/image_raw", "/bg/pose", node=node)
    real_add_pose = node.session.add_pose
    calls = []

    def add_pose_with_a_bug(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise KeyError("a bug")  # not a CalibrationError: nothing on the way expects it
        return real_add_pose(*args, **kwargs)

    monkeypatch.setattr(node.session, "add_pose", add_pose_with_a_bug)
    camera.view(frames[0].image, frames[0].T_world_tracked)  # its first pose meets the bug
    for frame in frames[1:4]:
        camera.view(frame.image, frame.T_world_tracked)
    status = _settled(node, 4)
    assert status["rejected"]["internal.pipeline_pose"] == 1
    assert status["session"]["views_accepted"] >= 3  # the node went on

    monkeypatch.setattr(node.session, "solve", lambda *a, **k: {}["a bug"])
    response = _call(ros, "/camcal/calibrate")
    assert not response.success and response.message.startswith("internal error in calibrate: KeyError")
    assert node.status()["calibrating"] is False  # not stuck "busy"
    assert _call(ros, "/camcal/calibrate").message.startswith("internal error")  # and it answers again


# ----------------------------------------------------------------------------- files


@pytest.mark.parametrize(
    "content, url_template, fragment",
    [
        ("image_width: 640\ncamera_matrix: [1, 2\n", "file://{path}", "ignoring the stored calibration"),
        ("", "http://example.invalid/camera.yaml", "unsupported scheme"),
        ("", "package://no_such_package_camcal/camera.yaml", "not found"),
    ],
)
def test_a_broken_calibration_url_is_reported_and_the_node_starts_without_it(
    ros, tmp_path, content, url_template, fragment
):
    path = tmp_path / "broken.yaml"
    path.write_text(content)
    node = _node(
        ros, tmp_path, mode="planar", image_topic="/bu/image_raw", calibration_url=url_template.format(path=path)
    )
    status_topic = StatusListener(ros, "bu_status")
    status = status_topic.wait(lambda s: s["warnings"], "~/status with the warning")
    assert status["calibration"] is None
    assert any(fragment in w for w in status["warnings"]), status["warnings"]
    response = _call(ros, "/camcal/calibrate")  # the node works: it just has nothing yet
    assert not response.success and "no views yet" in response.message
    assert node.status()["warnings"] == status["warnings"]


def test_files_stay_inside_output_dir_with_a_hostile_camera_name(ros, tmp_path):
    hostile = "../../etc/x"
    out = tmp_path / "a" / "out"
    # ${NAME} is the sanitised name too: a calibration_url cannot walk out of its directory
    stored = _stored_calibration(tmp_path / "cal" / f"{sanitize_camera_name(hostile)}.yaml")
    before = set(tmp_path.rglob("*"))
    node = _node(
        ros,
        tmp_path,
        mode="planar",
        image_topic="/hn/image_raw",
        camera_name=hostile,
        output_dir=str(out),
        calibration_url=f"file://{tmp_path}/cal/${{NAME}}.yaml",
    )
    assert node.status()["calibration"]["source"] == str(stored)

    response = _call(ros, "/camcal/save")

    assert response.success, response.message
    created = {p for p in tmp_path.rglob("*") if p.is_file()} - before
    assert created and all(out in p.parents for p in created), created
    assert {p.name for p in created} >= {"camera.yaml", "observations.npz"}
    assert not (tmp_path / "etc").exists() and not (tmp_path / "a" / "etc").exists()
    name = read_camera_yaml(out / "camera.yaml").camera_name
    assert re.fullmatch(r"[A-Za-z0-9_]+", name) and name.endswith("etc_x"), name
