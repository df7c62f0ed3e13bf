"""Camera rigs from recordings: ``camcal synth --rig`` then ``camcal calibrate BAG --image-topics``.

The recordings are rendered exactly through each camera's true lens (seeded);
what is checked is what a rig user relies on: the relative pose comes back
within its reported sigma, the two YAMLs are a rectified stereo pair
(``P_1[0, 3] = -f' B``), frames whose stamps differ by more than
``rig_sync_tolerance_s`` are refused and counted (and accepted with a wider
tolerance), and a back-to-back pair that never sees the board together is
related through the tracked poses (known-pose mode).
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from camcal_ros.bag.reader import BagReader
from camcal_ros.cli import main
from camcal_ros.core.camera_yaml import read_camera_yaml

#: 4.5 sigma per component: beyond it is a bug, not noise (two-sided p ~ 7e-6).
Z_MAX = 4.5


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def _synth(path: Path, rig: str, seed: int, *extra, views: int = 18) -> Path:
    code, _, err = run_cli(
        "synth", "--output", path, "--rig", rig, "--views", views, "--seed", seed,
        "--pose-noise-mm", 0, "--pose-noise-deg", 0, "--background", "gray", *extra,
    )  # fmt: skip
    assert code == 0, err
    return path


@pytest.fixture(scope="module")
def stereo(tmp_path_factory) -> Path:
    # free-running-like jitter of up to 1 ms: inside the default 5 ms tolerance
    return _synth(tmp_path_factory.mktemp("rig") / "stereo.mcap", "stereo", 4, "--rig-stamp-jitter-ms", 1)


def test_synth_rig_writes_one_image_topic_per_camera_and_the_truth(stereo):
    reader = BagReader(stereo)
    topics = reader.topics()
    for name in ("left", "right"):
        assert topics[f"/{name}/image_raw"].type_name == "sensor_msgs/msg/Image"
        assert topics[f"/{name}/camera_info"].type_name == "sensor_msgs/msg/CameraInfo"
    assert topics["/target_pose"].type_name == "geometry_msgs/msg/PoseStamped"
    truth = reader.ground_truth()
    assert truth["camera_names"] == ["left", "right"]
    right = truth["cameras"][1]
    assert np.allclose(right["T_cam0_camk"], right["T_world_camera"])  # the world is camera 0's frame
    T = np.asarray(right["T_world_camera"]) @ np.asarray(right["T_camera_world"])
    assert np.allclose(T, np.eye(4))
    assert truth["stamp_jitter_s"] == 0.001
    stamps = {name: [] for name in ("left", "right")}
    for recorded in reader.messages(["/left/image_raw", "/right/image_raw"]):
        stamps[recorded.topic.split("/")[1]].append(recorded.log_time_ns)
    offsets = np.abs(np.asarray(stamps["left"]) - np.asarray(stamps["right"]))
    assert len(stamps["left"]) == len(stamps["right"]) and offsets.max() <= 1_000_000 and offsets.max() > 0


def _z(comparison: dict, name: str) -> np.ndarray:
    t = comparison["transforms"][name]
    return np.concatenate([t["translation_error_sigma"], t["rotation_error_sigma"]])


def test_calibrate_bag_image_topics_recovers_the_stereo_truth_within_sigma(stereo, tmp_path):
    out, report_path = tmp_path / "out", tmp_path / "rig.json"
    code, stdout, err = run_cli(
        "calibrate", stereo, "--image-topics", "/left/image_raw,/right/image_raw", "--mode", "planar",
        "--output-dir", out, "--report", report_path,
    )  # fmt: skip
    assert code == 0, err + stdout
    report = json.loads(report_path.read_text())
    assert report["camera_names"] == ["left", "right"]
    assert np.all(np.abs(_z(report["comparison"], "T_left_right")) < Z_MAX), report["comparison"]
    for name, cam in report["comparison"]["cameras"].items():
        assert all(abs(v["error_sigma"]) < Z_MAX for v in cam.values()), (name, cam)
    assert report["pairing"]["refused_views"] == 0
    assert 0 < report["pairing"]["stamp_spread_max_s"] <= 0.001
    assert report["pairing"]["views_per_pair"]["left+right"] >= 10
    # a rectified stereo pair as stereo_image_proc reads it: P_right[0, 3] = -f' B
    left, right = read_camera_yaml(out / "left.yaml"), read_camera_yaml(out / "right.yaml")
    baseline_m = 1e-3 * report["transforms"][0]["baseline_mm"]
    assert right.P[0, 3] == pytest.approx(-right.P[0, 0] * baseline_m, rel=1e-6)
    assert left.P[0, 3] == 0.0 and left.P[1, 1] == pytest.approx(right.P[1, 1])
    assert report["stereo"]["rectified_row_rms_px"] < 0.3


def test_frames_beyond_the_sync_tolerance_are_refused_and_counted(tmp_path):
    recording = _synth(tmp_path / "late.mcap", "stereo", 6, "--rig-stamp-jitter-ms", 9)
    runs = {}
    for tolerance in (0.005, 0.010):
        params = tmp_path / f"params_{tolerance}.yaml"
        # the rig's topics from the params file (the node's image_topics), as the node would read them
        params.write_text(
            "camcal:\n  ros__parameters:\n    mode: planar\n    image_topics: [/left/image_raw, /right/image_raw]\n"
            f"    rig_sync_tolerance_s: {tolerance}\n"
        )
        report_path = tmp_path / f"rig_{tolerance}.json"
        code, stdout, err = run_cli(
            "calibrate", recording, "--params", params, "--output-dir", tmp_path / f"out_{tolerance}",
            "--report", report_path,
        )  # fmt: skip
        runs[tolerance] = (code, stdout, err, json.loads(report_path.read_text()) if report_path.exists() else None)
    code, stdout, err, report = runs[0.010]
    assert code == 0, err + stdout
    assert report["pairing"]["refused_views"] == 0
    assert 0.005 < report["pairing"]["stamp_spread_max_s"] <= 0.009
    joint_wide = report["pairing"]["views_per_pair"]["left+right"]
    # with 5 ms, the pairs 5-9 ms apart are refused: counted, and never joined into a rig view
    code, stdout, err, report = runs[0.005]
    refused = report["pairing"]["refused_views"] if report else None
    assert refused is not None and refused > 0, err + stdout
    assert report["pairing"]["views_per_pair"]["left+right"] < joint_wide
    assert any("views refused" in a for a in report["rig_status"]["advice"])


def test_non_overlapping_pair_is_related_through_the_tracked_poses(tmp_path):
    # 12 board poses per camera: every camera passes gates.min_views (10) after the stillness rule
    recording = _synth(tmp_path / "pair.mcap", "pair-nonoverlapping", 2, views=24)
    truth = BagReader(recording).ground_truth()
    assert all(len(i["seen_by"]) <= 1 for i in truth["instants"])  # never seen together
    report_path = tmp_path / "pair.json"
    code, stdout, err = run_cli(
        "calibrate", recording, "--image-topics", "/front/image_raw,/back/image_raw", "--mode", "known_pose",
        "--output-dir", tmp_path / "out", "--report", report_path,
    )  # fmt: skip
    assert code == 0, err + stdout
    report = json.loads(report_path.read_text())
    assert report["pairing"]["views_per_pair"]["front+back"] == 0
    assert report["mode"] == "known_poses" and "stereo" not in report  # back to back: nothing to rectify
    assert any("optical axes are" in n for n in report["notes"])
    assert np.all(np.abs(_z(report["comparison"], "T_front_back")) < Z_MAX), report["comparison"]
    assert (tmp_path / "out" / "front.yaml").exists() and (tmp_path / "out" / "back.yaml").exists()


def test_rig_arguments_are_checked_before_reading(stereo, tmp_path):
    code, _, err = run_cli("calibrate", stereo, "--image-topics", "/left/image_raw,/right/image_raw")
    assert code != 0 and "--output-dir" in err
    code, _, err = run_cli(
        "calibrate", stereo, "--image-topics", "/left/image_raw,/middle/image_raw", "--mode", "planar",
        "--output-dir", tmp_path,
    )  # fmt: skip
    assert code != 0 and "no image topic /middle/image_raw" in err and "/left/image_raw" in err
    code, _, err = run_cli(
        "calibrate", stereo, "--image-topics", "/left/image_raw,/right/image_raw", "--camera-names", "a",
        "--output-dir", tmp_path,
    )  # fmt: skip
    assert code != 0 and "1 camera names" in err
