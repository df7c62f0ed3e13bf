"""``camcal check --pose-type tf`` on a simulated arm: a camera moved by 3 mm alarms, an unchanged one does not move.

Issue 13 saw the drift check alarm (residuals at 8 sigma, static mount,
320x240) on an "unchanged" camera: a calibration from one ``camcal synth
--pose-type tf`` recording checked against another seed. What was found:

* The camera *was* unchanged: two seeds' ground truths are equal but for the
  seed and the noise realisation (camera, intrinsics, lens, arm, base and
  flange placement do not depend on the seed); tested below.
* Every parameter-group test (focal, principal point, distortion, camera
  position and orientation) passes on the unchanged camera; the alarm is the
  *residual* test alone. It assumes the new views' corner noise equals the
  deployed ``sigma_px``, known to ``F(dof, nu)`` precision with ~1300 residuals
  on each side, so a 10-15 % difference of corner noise is 3-5 sigma. Corner
  noise depends on the views (apparent square size, tilt): the two seeds' view
  sets differ and so does their noise (0.0248 vs 0.0277 px self-calibrated,
  without joint noise; the checks swap verdicts when the recordings swap roles),
  and with joint noise the tracked-pose noise realisation adds to it. The
  residual test now tolerates corner noise up to ``check.noise_tolerance``
  (1.25) times the calibration's (core/drift_check.py), which a moved or
  refocused camera exceeds by far.

So this file asserts what the check must get right with pose_type tf: the
unchanged camera is consistent (every parameter group and the residuals), and a camera moved by 3 mm
(the world -> base_link edge on /tf_static shifted, i.e. the camera moved
relative to the robot) is reported as drift of its position.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_cli_calibrate_bag import run_cli

from camcal_ros.bag.messages import field as get
from camcal_ros.bag.messages import pose_to_matrix, stamp_to_ns, tf_message, transform_stamped_message
from camcal_ros.bag.reader import BagReader
from camcal_ros.bag.writer import BagWriter

SYNTH = ["--pose-type", "tf", "--views", "16", "--resolution", "320x240"]
TF = ["--pose-type", "tf", "--world-frame", "world", "--tracked-frame", "tool0"]
PARAMETER_GROUPS = {"focal", "principal_point", "distortion", "position", "orientation"}


def _move_base(source: Path, target: Path, dx_m: float) -> None:
    """Copy ``source`` with the world -> base_link edge of /tf_static moved by ``dx_m`` along world x."""
    reader = BagReader(source)
    static = [m.message for m in reader.messages(["/tf_static"])]
    raw = BagReader(source, decoder="raw")
    with BagWriter(target) as bag:
        for name, info in reader.topics().items():
            bag.add_topic(name, info.type_name)
        for name, data in reader.metadata():
            bag.add_metadata(name, data)
        k = 0
        for m in raw.messages():
            if m.topic != "/tf_static":
                bag.write(m.topic, m.message, log_time_ns=m.log_time_ns)
                continue
            transforms = []
            for t in get(static[k], "transforms"):
                T = pose_to_matrix(t)
                header = get(t, "header")
                if get(t, "child_frame_id") == "base_link":
                    T[0, 3] += dx_m
                transforms.append(
                    transform_stamped_message(
                        T, stamp_to_ns(get(header, "stamp")), get(header, "frame_id"), get(t, "child_frame_id")
                    )
                )
            k += 1
            bag.write("/tf_static", tf_message(transforms), log_time_ns=m.log_time_ns)


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    directory = tmp_path_factory.mktemp("check_tf")
    paths = {}
    for seed in (1, 2):
        paths[seed] = directory / f"arm_{seed}.mcap"
        code, _, err = run_cli("synth", "--output", paths[seed], *SYNTH, "--seed", seed)
        assert code == 0, err
    code, _, err = run_cli(
        "calibrate", paths[1], *TF, "-o", directory / "camera.yaml", "--report", directory / "report.json"
    )
    assert code == 0, err
    return directory, paths


def _check(directory: Path, recording: Path) -> tuple[int, dict]:
    out = directory / f"check_{recording.stem}.json"
    code, _, err = run_cli(
        "check", recording, "--calibration", directory / "camera.yaml", "--extrinsic", directory / "report.json",
        *TF, "--report", out,
    )  # fmt: skip
    assert code in (0, 3), err
    return code, json.loads(out.read_text())


def test_two_seeds_of_the_arm_scene_are_the_same_camera(deployed):
    _, paths = deployed
    a, b = (BagReader(paths[s]).ground_truth() for s in (1, 2))
    differ = {k for k in a if a[k] != b.get(k)}
    # the seed, and what the seed draws: the views and the noise realisation
    assert differ <= {"seed", "key_poses", "pose_noise_position_m", "pose_noise_angle_rad"}, differ
    assert differ >= {"seed"}


def test_unchanged_camera_is_consistent_with_pose_type_tf(deployed):
    directory, paths = deployed
    code, check = _check(directory, paths[2])
    groups = {t["group"]: t for t in check["tests"]}
    assert PARAMETER_GROUPS <= set(groups), set(groups)
    assert code == 0 and check["verdict"] == "consistent", check["message"]


def test_a_camera_moved_by_3_mm_alarms_on_its_position_with_pose_type_tf(deployed):
    directory, paths = deployed
    moved = directory / "moved.mcap"
    _move_base(paths[2], moved, 0.003)
    code, check = _check(directory, moved)
    assert code == 3 and check["verdict"] == "drift"
    assert "position" in check["drifted"], check["message"]
    position = next(t for t in check["tests"] if t["group"] == "position")
    # the camera's centre in the world moved by 3 mm relative to the robot (sign: the base moved +x)
    assert np.linalg.norm(position["change"]) == pytest.approx(3.0, abs=0.6), position
