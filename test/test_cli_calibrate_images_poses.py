"""``camcal calibrate-images DIR --poses FILE --camera-mount static|tracked`` on rendered views with ground truth.

One folder of rendered views (a 9x6 board, 25 mm squares, 640x480, blur and
image noise, :mod:`camcal_ros.sim`) serves both mounts: the images depend only
on ``T_camera_target``, and the robot poses that produce them follow from the
mount (:meth:`camcal_ros.sim.scene.Scene.T_world_tracked`). Poses get 0.2 mm /
0.02° of noise, a real arm's, which the default ``pose_noise: auto`` estimates.

Tolerances: every estimate within 3 of its reported sigma (the larger of the
formal and the cross-validated one, what the gates judge) of the truth; with
honest sigmas a miss has a chance of about 0.3 % per component.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from camcal_ros.cli import main
from camcal_ros.core.camera_yaml import read_camera_yaml
from camcal_ros.core.transforms import (
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    matrix_to_rodrigues,
    rodrigues_to_matrix,
)

SQUARE = 0.025
TARGET = ("--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-size", str(SQUARE))
#: Eye-to-hand: the board on the flange, 40 mm out and turned 15° (not the identity the CLI assumes).
T_TRACKED_TARGET = make_transform(rodrigues_to_matrix([0.0, 0.0, math.radians(15)]), [0.01, -0.02, 0.04])
SIGMA_K = 3.0


def _scene(mount: str):
    from camcal_ros.core.targets import Chessboard
    from camcal_ros.sim.scene import Scene, default_intrinsics, distortion_for

    board = Chessboard(cols=9, rows=6, square_size_m=SQUARE)
    return Scene(
        board,
        default_intrinsics((640, 480)),
        distortion_for("plumb_bob"),
        (640, 480),
        T_tracked_target=T_TRACKED_TARGET,
        camera_mount=mount,
    )


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """(folder of view_01.png ..., true T_camera_target per image name)."""
    from camcal_ros.sim.render import clutter_background, render_target
    from camcal_ros.sim.trajectory import plan_views

    folder = tmp_path_factory.mktemp("handeye") / "images"
    folder.mkdir()
    rng = np.random.default_rng(11)
    scene = _scene("static")
    background = clutter_background(scene.image_size, rng)
    truth = {}
    for k, key in enumerate(plan_views(scene, 16, rng, max_tilt_deg=40, out_of_view_every=0), start=1):
        image = render_target(
            scene.target,
            scene.intrinsics,
            scene.distortion,
            key.T_camera_target,
            scene.image_size,
            blur_sigma_px=0.8,
            noise_sigma=1.5,
            background=background,
            rng=rng,
        )
        name = f"view_{k:02d}.png"
        cv2.imwrite(str(folder / name), image)
        truth[name] = key.T_camera_target
    return folder, truth


def _robot_poses(truth: dict, mount: str, seed: int = 3) -> dict:
    """The arm's T_world_tracked per image for this mount, with 0.2 mm / 0.02° of noise."""
    rng = np.random.default_rng(seed)
    scene = _scene(mount)
    out = {}
    for name, C in truth.items():
        T = scene.T_world_tracked(C)
        R = T[:3, :3] @ rodrigues_to_matrix(rng.normal(scale=math.radians(0.02), size=3))
        out[name] = make_transform(R, T[:3, 3] + rng.normal(scale=0.2e-3, size=3))
    return out


def _write_table(path: Path, poses: dict, *, order: str = "xyzw", scale: float = 1.0, header: dict | None = None):
    """A YAML pose table: image -> x y z + quaternion in ``order`` (translations times ``scale``)."""
    rows = {}
    for name, T in poses.items():
        q = matrix_to_quaternion(T[:3, :3])  # x y z w
        q = np.concatenate([q[3:], q[:3]]) if order == "wxyz" else q
        rows[name] = [float(v) for v in np.concatenate([scale * T[:3, 3], q])]
    path.write_text(yaml.safe_dump({**(header or {}), "poses": rows}))
    return path


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def _sigma(report: dict, name: str) -> float:
    """The larger of the formal and the cross-validated 1-sigma (what the gates judge)."""
    return max(report["std"][name], (report.get("std_cross_validation") or {}).get(name) or 0.0)


def _transform_errors_in_sigma(report: dict, name: str, T_true: np.ndarray) -> np.ndarray:
    """|error| / sigma of the 6 components (``.rx .ry .rz``: left rotation update, rad; ``.tx .ty .tz``: m)."""
    T = np.asarray(report[name], dtype=float)
    rotation = matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T)
    error = np.concatenate([rotation, T[:3, 3] - T_true[:3, 3]])
    sigma = np.array([_sigma(report, f"{name}.{c}") for c in ("rx", "ry", "rz", "tx", "ty", "tz")])
    return np.abs(error) / sigma


@pytest.mark.parametrize("mount", ["static", "tracked"])
def test_both_mounts_calibrate_within_their_reported_sigma(rendered, tmp_path, mount):
    folder, truth = rendered
    scene = _scene(mount)
    table = _write_table(tmp_path / "poses.yaml", _robot_poses(truth, mount))
    out_yaml, report_path = tmp_path / "camera.yaml", tmp_path / "report.json"
    argv = [folder, *TARGET, "--poses", table, "--camera-mount", mount, "-o", out_yaml, "--report", report_path]
    if mount == "static":
        argv.append("--estimate-target-offset")
    code, out, err = run_cli("calibrate-images", *argv)
    assert code == 0, err
    assert "the robot poses agree with the images" in out
    report = json.loads(report_path.read_text())
    assert report["source"]["camera_mount"] == mount and report["pose_check"]["ok"]
    assert report["mode"] == ("known_poses" if mount == "static" else "camera_on_tracked")
    K = scene.intrinsics
    for name in ("fx", "fy", "cx", "cy"):
        error = report["intrinsics"][name] - getattr(K, name)
        assert abs(error) < SIGMA_K * _sigma(report, name), (name, error, _sigma(report, name))
    if mount == "static":
        transforms = {"T_camera_world": scene.T_camera_world, "T_tracked_target": T_TRACKED_TARGET}
    else:
        transforms = {
            "T_camera_tracked": invert_transform(scene.T_tracked_camera),
            "T_world_target": scene.T_world_target,
        }
    for name, T_true in transforms.items():
        in_sigma = _transform_errors_in_sigma(report, name, T_true)
        assert np.all(in_sigma < SIGMA_K), (name, in_sigma)
    calib = read_camera_yaml(out_yaml)
    np.testing.assert_allclose(calib.K[0, 0], report["intrinsics"]["fx"])
    if mount == "tracked":
        # the URDF joint printed for the wrist camera is the inverse of the reported T_camera_tracked
        # (rpy: fixed-axis roll, pitch, yaw, R = Rz Ry Rx)
        match = re.search(r'<origin xyz="([^"]+)" rpy="([^"]+)"/>', out)
        assert match is not None, out
        xyz, rpy = (np.array(g.split(), dtype=float) for g in match.groups())
        T_tracked_camera = invert_transform(np.asarray(report["T_camera_tracked"]))
        np.testing.assert_allclose(xyz, T_tracked_camera[:3, 3], atol=1e-6)
        R = Rotation.from_euler("xyz", rpy).as_matrix()
        np.testing.assert_allclose(R, T_tracked_camera[:3, :3], atol=1e-5)


def _refused(folder: Path, table: Path, tmp_path: Path, *extra) -> str:
    """Run the static-mount calibration expecting exit 1 with nothing written; returns stderr."""
    out_yaml, report_path = tmp_path / "camera.yaml", tmp_path / "report.json"
    argv = [folder, *TARGET, "--poses", table, "-o", out_yaml, "--report", report_path, *extra]
    code, _, err = run_cli("calibrate-images", *argv)
    assert code == 1, err
    assert not out_yaml.exists() and not report_path.exists()
    return err


def test_a_w_first_table_is_refused_naming_the_quaternion_order_and_that_flag_fixes_it(rendered, tmp_path):
    folder, truth = rendered
    table = _write_table(tmp_path / "poses.yaml", _robot_poses(truth, "static"), order="wxyz")  # order not stated
    err = _refused(folder, table, tmp_path, "--estimate-target-offset")
    assert "w x y z" in err and "--quaternion-order wxyz" in err
    code, out, err = run_cli(
        "calibrate-images", folder, *TARGET, "--poses", table, "--quaternion-order", "wxyz",
        "--estimate-target-offset", "-o", tmp_path / "camera.yaml",
    )  # fmt: skip
    assert code == 0, err
    assert "the robot poses agree with the images" in out


def test_inverted_poses_are_refused_naming_inversion_or_the_mount(rendered, tmp_path):
    folder, truth = rendered
    poses = {name: invert_transform(T) for name, T in _robot_poses(truth, "static").items()}
    err = _refused(folder, _write_table(tmp_path / "poses.yaml", poses), tmp_path, "--estimate-target-offset")
    assert "flange→base" in err and "invert" in err and "--camera-mount" in err


def test_millimetres_are_refused_naming_the_unit_flag(rendered, tmp_path):
    folder, truth = rendered
    table = _write_table(tmp_path / "poses.yaml", _robot_poses(truth, "static"), scale=1000.0)  # units not stated
    err = _refused(folder, table, tmp_path, "--estimate-target-offset")
    assert "millimetres" in err and "--pose-units mm" in err
    code, _, err = run_cli(
        "calibrate-images", folder, *TARGET, "--poses", table, "--pose-units", "mm",
        "--estimate-target-offset", "-o", tmp_path / "camera.yaml",
    )  # fmt: skip
    assert code == 0, err


def test_an_unestimated_target_offset_is_refused_naming_the_flag(rendered, tmp_path):
    folder, truth = rendered
    err = _refused(folder, _write_table(tmp_path / "poses.yaml", _robot_poses(truth, "static")), tmp_path)
    assert "--estimate-target-offset" in err


def test_a_single_bad_pose_is_named_by_its_image(rendered, tmp_path):
    folder, truth = rendered
    poses = _robot_poses(truth, "static")
    T = poses["view_07.png"]
    poses["view_07.png"] = make_transform(T[:3, :3] @ rodrigues_to_matrix([0.0, math.radians(2.0), 0.0]), T[:3, 3])
    err = _refused(folder, _write_table(tmp_path / "poses.yaml", poses), tmp_path, "--estimate-target-offset")
    assert "view_07.png" in err and "disagree" in err


def test_skip_pose_check_solves_anyway_and_the_gates_still_judge(rendered, tmp_path):
    """The 40 mm offset left unestimated: with --skip-pose-check the solve runs (its summary names
    the skipped finding) and the pose-noise gate refuses the result; nothing is written."""
    folder, truth = rendered
    table = _write_table(tmp_path / "poses.yaml", _robot_poses(truth, "static"))
    out_yaml, report_path = tmp_path / "camera.yaml", tmp_path / "report.json"
    code, out, err = run_cli(
        "calibrate-images", folder, *TARGET, "--poses", table, "--skip-pose-check",
        "-o", out_yaml, "--report", report_path,
    )  # fmt: skip
    assert code == 1
    assert "skipped by --skip-pose-check" in out and "--estimate-target-offset" in out
    assert "rejected by gate" in err and "tracked-pose noise" in err
    assert not out_yaml.exists() and not report_path.exists()


def test_every_image_needs_a_pose_and_a_missing_one_is_named(rendered, tmp_path):
    folder, truth = rendered
    poses = _robot_poses(truth, "static")
    del poses["view_05.png"]
    code, _, err = run_cli(
        "calibrate-images", folder, *TARGET, "--poses", _write_table(tmp_path / "p.yaml", poses),
        "-o", tmp_path / "camera.yaml",
    )  # fmt: skip
    assert code == 1 and "view_05.png" in err and "no pose" in err
    assert not (tmp_path / "camera.yaml").exists()


def test_pose_options_need_poses_and_a_single_folder(rendered, tmp_path):
    folder, truth = rendered
    code, _, err = run_cli("calibrate-images", folder, *TARGET, "--camera-mount", "tracked", "-o", tmp_path / "c.yaml")
    assert code == 1 and "--camera-mount needs --poses" in err
    table = _write_table(tmp_path / "p.yaml", _robot_poses(truth, "static"))
    code, _, err = run_cli(
        "calibrate-images", folder, folder, *TARGET, "--poses", table, "--output-dir", tmp_path / "out"
    )
    assert code == 1 and "--poses" in err and "rig" in err
