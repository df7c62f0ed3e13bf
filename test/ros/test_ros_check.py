"""``~/check``, ``/diagnostics``, ``/save``'s one report, and the issue-12 bits of the node, over real DDS.

The scene is test/ros/scene.py's (a static camera, a tracked board, known poses).
A calibration from its 14 views is checked on fresh renders of the same camera
(other noise: consistent, ``OK``) and on renders through a lens whose focal
length grew 1 % (about 4 px, far beyond the calibration's sigma of a few
tenths of a pixel: drift, ``ERROR``, the focal named).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import ros_harness

ros_harness.require_ros()

import scene  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from test_ros_node import Player, _client, _make_node  # noqa: E402

import camcal_ros.core.detection as detection  # noqa: E402
from camcal_ros.cli import main as camcal  # noqa: E402
from camcal_ros.core.transforms import compose, invert_transform  # noqa: E402
from camcal_ros.sim.render import render_target  # noqa: E402

CALIBRATE_TIMEOUT_S = 90.0


def _frames(seed: int, focal_scale: float = 1.0, count: int = 8) -> list[scene.Frame]:
    """Renders of the first ``count`` planned views; ``focal_scale`` != 1: a changed lens."""
    rng = np.random.default_rng(seed)
    intrinsics = dataclasses.replace(
        scene.INTRINSICS, fx=scene.INTRINSICS.fx * focal_scale, fy=scene.INTRINSICS.fy * focal_scale
    )
    T_world_camera = invert_transform(scene.T_CAMERA_WORLD)
    frames = []
    for plan in scene.VIEW_PLAN[:count]:
        T_camera_target = scene._view(*plan)
        image = render_target(
            scene.BOARD, intrinsics, scene.DISTORTION, T_camera_target, scene.IMAGE_SIZE,
            blur_sigma_px=0.6, noise_sigma=1.5, rng=rng,
        )  # fmt: skip
        frames.append(scene.Frame(image, compose(T_world_camera, T_camera_target), T_camera_target))
    return frames


class Diagnostics:
    """A ``/diagnostics`` subscriber that waits for the next status of one name."""

    def __init__(self, ros, name: str) -> None:
        self.name = name
        self.collector = ros_harness.MessageCollector()
        ros.node("diagnostics_listener").create_subscription(DiagnosticArray, "/diagnostics", self.collector, 10)

    def next(self, after: int, what: str) -> DiagnosticStatus:
        def found():
            for array in self.collector.messages[after:]:
                for status in array.status:
                    if status.name == self.name:
                        return status
            return None

        return ros_harness.wait_for(found, what=f"/diagnostics after {what}")


def _check(ros, diagnostics: Diagnostics, what: str) -> tuple[Trigger.Response, DiagnosticStatus]:
    before = diagnostics.collector.count()
    response = ros.call(_client(ros, "/camcal/check"), Trigger.Request(), timeout_s=60.0)
    return response, diagnostics.next(before, what)


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_check_scores_new_views_and_diagnostics_carry_the_verdict(ros, tmp_path):
    node = _make_node(
        ros, tmp_path, mode="known_pose", image_topic="/chk/image_raw", pose_topic="/chk/pose", camera_name="front"
    )
    diagnostics = Diagnostics(ros, "camcal: front")
    player = Player(ros, "/chk/image_raw", "/chk/pose")

    # before any calibration: refused with the reason, nothing lost
    response = ros.call(_client(ros, "/camcal/check"), Trigger.Request())
    assert not response.success and "no calibration is published" in response.message

    player.play(scene.make_frames(), node, min_views=12)
    before = diagnostics.collector.count()
    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=CALIBRATE_TIMEOUT_S)
    assert response.success, response.message
    calibrated = diagnostics.next(before, "the calibration")
    assert calibrated.level == DiagnosticStatus.OK and calibrated.message == response.message
    figures = _values(calibrated)
    for key in ("rms_px", "views", "fx", "fy", "cx", "cy", "fx.std", "fy.std", "cx.std", "cy.std"):
        assert figures[key], key
    assert abs(float(figures["fx"]) - scene.INTRINSICS.fx) < 2.0

    # issue 12: ~/status's last calibration shows the cross-validated sigma beside the formal one
    last = node.status()["last_calibration"]
    assert {"fx", "fy", "cx", "cy"} <= set(last["std"])
    assert set(last["std_cross_validation"]) <= {"fx", "fy", "cx", "cy"}
    published = node.outputs.published.solve.result
    assert set(last["std_cross_validation"]) == {
        n for n in ("fx", "fy", "cx", "cy") if n in published.std_cross_validation
    }
    assert node.status()["calibration"]["std_cross_validation"] == last["std_cross_validation"]

    # the views the calibration used are still there: too few after a reset
    assert ros.call(_client(ros, "/camcal/reset"), Trigger.Request()).success
    response, status = _check(ros, diagnostics, "a check of no views")
    assert not response.success and "cannot tell" in response.message
    assert status.level == DiagnosticStatus.WARN and _values(status)["reason"] == "no_views"

    # an unchanged camera, fresh views
    player.play(_frames(seed=21), node, min_views=6)
    response, status = _check(ros, diagnostics, "a check of the unchanged camera")
    assert response.success, response.message
    assert response.message.startswith("consistent") and "\n" not in response.message
    assert status.level == DiagnosticStatus.OK and status.message == response.message
    values = _values(status)
    assert values["verdict"] == "consistent" and int(values["n_views"]) >= 6
    assert "focal.sigma" in values and "position.sigma" in values
    assert node.status()["session"]["views_accepted"] >= 6  # a check uses up nothing

    # the focal length grew 1 %
    assert ros.call(_client(ros, "/camcal/reset"), Trigger.Request()).success
    player.play(_frames(seed=22, focal_scale=1.01), node, min_views=6)
    response, status = _check(ros, diagnostics, "a check of the changed lens")
    assert not response.success
    assert response.message.startswith("recalibrate") and "focal" in response.message
    assert status.level == DiagnosticStatus.ERROR and _values(status)["verdict"] == "drift"
    assert "focal" in _values(status)["drifted"].split(",")


def test_a_rejected_calibration_is_a_warning_on_diagnostics(ros, tmp_path):
    node = _make_node(
        ros, tmp_path, mode="known_pose", image_topic="/gate/image_raw", pose_topic="/gate/pose",
        **{"gates.max_rms_px": 1e-4},
    )  # fmt: skip
    diagnostics = Diagnostics(ros, "camcal: camera")
    Player(ros, "/gate/image_raw", "/gate/pose").play(scene.make_frames(), node, min_views=12)
    before = diagnostics.collector.count()
    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=CALIBRATE_TIMEOUT_S)
    assert not response.success and "rejected by gate" in response.message, response.message
    status = diagnostics.next(before, "the rejected calibration")
    assert status.level == DiagnosticStatus.WARN and status.message == response.message
    assert _values(status)["published"] == "false" and float(_values(status)["rms_px"]) > 1e-4


def test_save_writes_the_versioned_report_that_camcal_report_reads(ros, tmp_path):
    node = _make_node(ros, tmp_path, mode="known_pose", image_topic="/rep/image_raw", pose_topic="/rep/pose")
    Player(ros, "/rep/image_raw", "/rep/pose").play(scene.make_frames(), node, min_views=12)
    response = ros.call(_client(ros, "/camcal/calibrate"), Trigger.Request(), timeout_s=CALIBRATE_TIMEOUT_S)
    assert response.success, response.message
    response = ros.call(_client(ros, "/camcal/save"), Trigger.Request())
    assert response.success and "report.json" in response.message, response.message

    path = tmp_path / "out" / "report.json"
    report = json.loads(path.read_text(encoding="utf-8"))
    assert report["report_version"] == 1
    assert report["source"] == {
        "kind": "node", "node": "/camcal", "image_topic": "/rep/image_raw", "pose_topic": "/rep/pose",
    }  # fmt: skip
    assert report["config"]["check"] == {"alpha": 0.01, "min_views": 4, "noise_tolerance": 1.25}
    assert len(report["image_points"]) == len(report["residuals"])
    assert len(report["views"]["observations"]) >= 12
    html = tmp_path / "report.html"
    assert camcal(["report", str(path), "--output", str(html)]) == 0
    assert html.stat().st_size > 1000


def test_target_search_max_side_reaches_the_detector(ros, tmp_path, monkeypatch):
    calls: list[dict] = []
    real = detection.detect

    def recording(image, target, **kwargs):
        calls.append(kwargs)
        return real(image, target, **kwargs)

    monkeypatch.setattr(detection, "detect", recording)  # before the node builds its session
    node = _make_node(ros, tmp_path, mode="planar", image_topic="/side/image_raw", **{"target.search_max_side": 0})
    player = Player(ros, "/side/image_raw")
    player.image(scene.make_frames()[0].image, player.next_stamp())
    ros_harness.wait_for(lambda: node.status()["session"]["frames_seen"] >= 1, what="the frame to be detected")
    assert calls == [{"search_max_side": None}]
