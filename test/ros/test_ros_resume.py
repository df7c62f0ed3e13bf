"""A crash mid-collection costs at most the last second of views: journal + ``resume: true``.

The node runs as its own process (``python -m camcal_ros.ros.node``) and is
killed with SIGKILL while frames are still arriving: no signal handler, no
``finally``, no destructor runs. The restarted node must come back with every
view the first one had reported on ``~/status``, say how many it resumed, and
go on collecting and calibrating from them.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import ros_harness

ros_harness.require_ros()

import fault_harness  # noqa: E402
import scene  # noqa: E402
from fault_harness import Camera, NodeProcess, StatusListener  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from camcal_ros.bag.journal import load_journals, scan_journal  # noqa: E402

IMAGE_TOPIC = "/resume/image_raw"
POSE_TOPIC = "/resume/pose"


@pytest.fixture(scope="module")
def frames():
    return scene.make_frames()


def _params(tmp_path: Path) -> Path:
    return fault_harness.write_params(
        tmp_path / "camcal.yaml",
        {
            "mode": "known_pose",
            "image_topic": IMAGE_TOPIC,
            "pose_topic": POSE_TOPIC,
            # reliable: every frame the camera sends reaches the node (the test counts views)
            "image_reliability": "reliable",
            "pose_reliability": "reliable",
            "gates": {"min_views": 8},
        },
    )


@pytest.mark.slow  # 7 s on the 2-core machine (full suite, --durations)
def test_sigkill_mid_collection_then_resume_keeps_every_reported_view(ros, tmp_path, frames):
    out = tmp_path / "out"
    params = _params(tmp_path)
    status = StatusListener(ros, "resume_status")
    camera = Camera(ros, IMAGE_TOPIC, POSE_TOPIC, name="resume_camera")
    published: list[int] = []

    with NodeProcess(params, {"output_dir": out}, tmp_path / "first.log") as first:
        camera.wait_for_node()
        status.wait(lambda s: s["session"]["frames_seen"] == 0, "the first node's ~/status", timeout_s=30.0)
        # Collect at 10 Hz in the background; kill the process while frames are still arriving.
        playing = threading.Thread(
            target=lambda: published.extend(camera.view(f.image, f.T_world_tracked, pause_s=0.1) for f in frames[:10]),
            daemon=True,
        )
        playing.start()
        status.wait(lambda s: s["session"]["views_accepted"] >= 6, "6 views on ~/status", timeout_s=30.0)
        first.kill()
        reported = status.last
        playing.join(timeout=30.0)
        assert not playing.is_alive() and first.proc.returncode == -9

    n_reported = reported["session"]["views_accepted"]
    assert 6 <= n_reported < 10, "killed after the collection, not during it"
    assert reported["journal"]["path"].startswith(str(out)) and reported["journal"]["error"] == ""
    # what is on disk after the kill: every view ~/status had reported, none made up
    journaled = load_journals(out)
    stamps = [v.stamp_ns for v in journaled.views]
    assert len(stamps) >= n_reported
    assert reported["journal"]["last_stamp_ns"] in stamps
    assert set(stamps) <= set(published) and stamps == sorted(stamps)

    since = status.count()
    with NodeProcess(params, {"output_dir": out, "resume": True}, tmp_path / "second.log") as second:
        resumed = status.wait(
            lambda s: s["resumed"] is not None,
            "the resumed node's ~/status",
            timeout_s=fault_harness.START_TIMEOUT_S,
            since=since,
        )
        # at most the last second may be missing; with the journal nothing is
        assert resumed["resumed"]["views"] == len(stamps) >= n_reported
        assert resumed["resumed"]["source"] == "journal"
        assert resumed["session"]["views_accepted"] == len(stamps)
        ros_harness.wait_for(lambda: f"resumed {len(stamps)} views" in second.output(), what="the resume log line")

        # it goes on collecting where the first one stopped, and calibrates from both
        camera.wait_for_node()
        for frame in frames[10:]:
            camera.view(frame.image, frame.T_world_tracked, pause_s=0.1)
        try:
            after = status.wait(
                lambda s: s["session"]["views_accepted"] >= len(stamps) + 3,
                "views after the resume",
                timeout_s=30.0,
                since=since,
            )
        except BaseException:  # shown by pytest with the failure: what the node saw and said
            last = status.last or {}
            print("last ~/status session:", last.get("session"), "rejected:", last.get("rejected"))
            print("node output:", second.output()[-3000:])
            raise
        assert after["journal"]["views_written"] >= 3  # a new journal file of this run
        client = ros.node("resume_client").create_client(Trigger, "/camcal/calibrate")
        response = ros.call(client, Trigger.Request(), timeout_s=60.0)
        assert response.success, response.message
        assert second.interrupt() == 0, second.output()[-3000:]

    files = sorted(p.name for p in out.glob("journal_*.mcap"))
    assert files == ["journal_0001.mcap", "journal_0002.mcap"]
    # Ctrl-C: exit 0 above, and the journal of that run finished (summary and footer), not cut
    assert scan_journal(out / "journal_0002.mcap").complete


def test_resume_starts_after_a_reset_and_falls_back_to_saved_observations(ros, tmp_path, frames):
    from rclpy.parameter import Parameter

    from camcal_ros.core.config import SessionConfig
    from camcal_ros.core.session import CalibrationSession
    from camcal_ros.ros.node import CalibrationNode

    out = tmp_path / "out"
    config = SessionConfig.from_params(
        {"mode": "planar", "output_dir": str(out), "selection": {"motion_window_s": 0.0}}
    )
    older = CalibrationSession(config)  # an older run that only saved observations.npz (no journal)
    saved = sum(older.add_image(f.image, (k + 1) * 10**9).accepted for k, f in enumerate(frames[:4]))
    older.save_observations()
    assert saved == 4

    def start():
        overrides = [
            Parameter("mode", value="planar"),
            Parameter("output_dir", value=str(out)),
            Parameter("resume", value=True),
            Parameter("selection.motion_window_s", value=0.0),
        ]
        return ros.add(CalibrationNode(context=ros.context, parameter_overrides=overrides))

    node = start()
    status = node.status()
    assert status["resumed"]["source"] == "observations.npz" and status["resumed"]["views"] == 4
    # no new view, so no journal file: observations.npz still holds every view
    assert status["journal"]["views_written"] == 0 and not list(out.glob("journal_*.mcap"))
    ros.remove(node)

    node = start()  # from observations.npz again
    resumed = node.status()["resumed"]
    assert (resumed["source"], resumed["views"]) == ("observations.npz", 4)
    reset = ros.call(ros.node("reset_client").create_client(Trigger, "/camcal/reset"), Trigger.Request())
    assert reset.success
    assert len(list(out.glob("journal_*.mcap"))) == 1  # the reset is recorded: a resume must not undo it
    ros.remove(node)

    node = start()  # a reset is not undone by a resume, though observations.npz still holds 4 views
    assert node.status()["resumed"]["source"] == "journal"
    assert node.status()["session"]["views_accepted"] == 0
    ros.remove(node)

    older.save_observations()  # an observations.npz newer than every journal: put there on purpose
    node = start()
    resumed = node.status()["resumed"]
    assert (resumed["source"], resumed["views"]) == ("observations.npz", 4)
