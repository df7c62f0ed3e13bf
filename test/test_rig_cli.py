"""``camcal calibrate-rig``: pairing of the folders' images, and a rendered rig end to end.

Pairing is checked on empty files (no detection needed); the end-to-end tests
render a synthetic rig (camcal_ros.sim.rig) whose truth is known.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from camcal_ros.cli import main
from camcal_ros.commands.calibrate_rig import natural_key, pair_images
from camcal_ros.core.camera_yaml import read_camera_yaml
from camcal_ros.core.errors import InvalidInputError
from camcal_ros.sim import rig as simrig

TARGET_ARGS = ["--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-size", "0.03"]


def _files(folder: Path, names: list[str]) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).touch()
    return [folder / n for n in names]


def test_natural_sort_orders_numbers_by_value():
    assert sorted(["img10.png", "img2.png", "img1.png"], key=natural_key) == ["img1.png", "img2.png", "img10.png"]


def test_pairing_by_number_matches_frames_and_keeps_a_missing_frame_as_unseen(tmp_path):
    left = _files(tmp_path / "l", ["left1.png", "left2.png", "left10.png"])
    right = _files(tmp_path / "r", ["right_1.png", "right_10.png", "right_2.png"])
    p = pair_images([left, right])
    assert p.rule == "number"
    assert [(a.name, b.name) for a, b in p.views] == [
        ("left1.png", "right_1.png"),
        ("left2.png", "right_2.png"),
        ("left10.png", "right_10.png"),
    ]
    # a frame only one camera has: a view the other did not see (explicit --pairing number)
    right_missing = _files(tmp_path / "r2", ["right_1.png", "right_10.png"])
    p = pair_images([left, right_missing], "number")
    assert [v[1].name if v[1] else None for v in p.views] == ["right_1.png", None, "right_10.png"]


def test_pairing_by_order_when_names_carry_no_numbers(tmp_path):
    a = _files(tmp_path / "a", ["first.png", "second.png"])
    b = _files(tmp_path / "b", ["x.png", "y.png"])
    p = pair_images([a, b])
    assert p.rule == "order" and [(x.name, y.name) for x, y in p.views] == [
        ("first.png", "x.png"),
        ("second.png", "y.png"),
    ]


def test_ambiguous_sets_are_refused_with_the_choice_to_make(tmp_path):
    left = _files(tmp_path / "l", ["l1.png", "l2.png", "l3.png"])
    shifted = _files(tmp_path / "r", ["r2.png", "r3.png", "r4.png"])
    # same counts, different numbers: order would pair l1 with r2, number would not
    with pytest.raises(InvalidInputError, match="--pairing number.*--pairing order"):
        pair_images([left, shifted])
    unnumbered = _files(tmp_path / "u", ["a.png", "b.png"])
    with pytest.raises(InvalidInputError, match="different|no unique"):
        pair_images([left, unnumbered])
    with pytest.raises(InvalidInputError, match="same number of images"):
        pair_images([left, unnumbered], "order")
    with pytest.raises(InvalidInputError, match="unique number"):
        pair_images([left, unnumbered], "number")


def _write_rendered_rig(scene, n_views: int, seed: int, root: Path, names) -> list[Path]:
    rng = np.random.default_rng(seed)
    views = simrig.planar_observations(scene, n_views, rng, noise_px=0.0, require_all=False)
    if tuple(names) != scene.names:
        scene = simrig.RigScene(
            tuple(dataclasses.replace(c, name=n) for c, n in zip(scene.cameras, names)), scene.target
        )
    return simrig.write_image_folders(scene, views.T_cam0_target, root, rng)


def test_rendered_three_camera_rig_through_the_cli(tmp_path, capsys):
    """Three rendered cameras (the outer ones share no view): every camera's YAML
    is written (monocular: R = I), and the report's transforms match the truth
    within 4.5 of their reported sigma (renders: detector error, not Gaussian noise)."""
    scene = simrig.three_camera_rig(overlapping=False)
    folders = _write_rendered_rig(scene, 18, 5, tmp_path / "images", scene.names)
    out, report_path = tmp_path / "out", tmp_path / "rig.json"
    code = main(
        ["calibrate-rig", *map(str, folders), *TARGET_ARGS, "--output-dir", str(out), "--report", str(report_path)]
    )
    assert code == 0
    report = json.loads(report_path.read_text())
    assert report["camera_names"] == ["mid", "left", "right"]
    assert "stereo" not in report
    assert [t["name"] for t in report["transforms"]] == ["T_mid_left", "T_mid_right", "T_left_right"]
    for transform in report["transforms"]:
        a, b = scene.names.index(transform["parent"]), scene.names.index(transform["child"])
        T_true = np.linalg.inv(scene.T_cam0_camk(a)) @ scene.T_cam0_camk(b)
        err_mm = 1e3 * np.abs(np.array(transform["T"])[:3, 3] - T_true[:3, 3])
        sigma_mm = np.maximum(transform["std"]["translation_mm"], transform["cross_validated_std"]["translation_mm"])
        assert np.all(err_mm < 4.5 * sigma_mm), (transform["name"], err_mm, sigma_mm)
    for name in scene.names:
        calib = read_camera_yaml(out / f"{name}.yaml")
        np.testing.assert_array_equal(calib.R, np.eye(3))
    assert "rejected" in capsys.readouterr().out  # frames where a camera missed the board are listed


def test_camera_names_option_and_default_folder_names(tmp_path):
    scene = simrig.stereo_rig()
    folders = _write_rendered_rig(scene, 8, 9, tmp_path / "images", ["cam_a", "cam_b"])
    out = tmp_path / "out"
    assert main(["calibrate-rig", *map(str, folders), *TARGET_ARGS, "--output-dir", str(out)]) == 0
    assert sorted(p.name for p in out.glob("*.yaml")) == ["cam_a.yaml", "cam_b.yaml"]
    out2 = tmp_path / "out2"
    args = [
        "calibrate-rig",
        *map(str, folders),
        *TARGET_ARGS,
        "--output-dir",
        str(out2),
        "--camera-names",
        "left,right",
    ]
    assert main(args) == 0
    right = read_camera_yaml(out2 / "right.yaml")
    assert right.P[0, 3] < 0  # the right camera of a rectified pair: P[0, 3] = -f' B
    assert main([*args[:-1], "left"]) == 1  # one name for two folders: a clear error, exit 1


def test_run_rig_is_callable_from_a_calibrate_images_style_parser(tmp_path):
    """What the integrator wires into ``calibrate-images DIR DIR``: its positional
    ``directory`` (now nargs='+'), its target/model options and the rig options
    with --output-dir optional; run_rig then refuses a rig without --output-dir."""
    import argparse

    from camcal_ros.commands.calibrate_images import add_model_arguments, add_target_arguments
    from camcal_ros.commands.calibrate_rig import add_rig_arguments, run_rig

    parser = argparse.ArgumentParser()
    parser.add_argument("directory", type=Path, nargs="+")
    add_target_arguments(parser)
    add_model_arguments(parser)
    add_rig_arguments(parser, output_dir_required=False)
    parser.add_argument("--output", type=Path)
    parser.add_argument("--report", type=Path)
    folders = _write_rendered_rig(simrig.stereo_rig(), 8, 13, tmp_path / "images", ["left", "right"])
    with pytest.raises(InvalidInputError, match="--output-dir"):
        run_rig(parser.parse_args([*map(str, folders), *TARGET_ARGS, "--output", str(tmp_path / "x.yaml")]))
    out = tmp_path / "out"
    assert run_rig(parser.parse_args([*map(str, folders), *TARGET_ARGS, "--output-dir", str(out)])) == 0
    assert sorted(p.name for p in out.glob("*.yaml")) == ["left.yaml", "right.yaml"]


def test_calibrate_images_with_two_folders_is_the_rig_and_with_one_a_camera(tmp_path, capsys):
    """``calibrate-images DIR DIR`` (issue 14's name) runs the rig: one YAML per camera, a
    rectified pair; options of the other path are refused by name instead of ignored."""
    folders = _write_rendered_rig(simrig.stereo_rig(), 14, 17, tmp_path / "images", ["left", "right"])
    out, report_path = tmp_path / "out", tmp_path / "rig.json"
    argv = ["calibrate-images", *map(str, folders), *TARGET_ARGS]
    assert main([*argv, "--output-dir", str(out), "--report", str(report_path)]) == 0
    assert sorted(p.name for p in out.glob("*.yaml")) == ["left.yaml", "right.yaml"]
    assert read_camera_yaml(out / "right.yaml").P[0, 3] < 0
    report = json.loads(report_path.read_text())
    assert report["camera_names"] == ["left", "right"] and "stereo" in report
    capsys.readouterr()
    # the single-camera --output with two folders, and the rig's --output-dir with one: refused, by name
    assert main([*argv, "--output", str(tmp_path / "x.yaml")]) == 1
    assert "--output applies to one folder" in capsys.readouterr().err
    single = ["calibrate-images", str(folders[0]), *TARGET_ARGS]
    assert main([*single, "--output-dir", str(tmp_path / "o2")]) == 1
    assert "--output-dir applies to a rig" in capsys.readouterr().err
    assert main(single) == 1
    assert "pass --output FILE" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists() and not (tmp_path / "o2").exists()
    # one folder: the single-camera path
    assert main([*single, "--output", str(tmp_path / "left.yaml")]) == 0
    assert read_camera_yaml(tmp_path / "left.yaml").camera_name == "camera"


def test_a_known_camera_keeps_its_intrinsics_and_only_its_pose_is_solved(tmp_path, capsys):
    """``--known-camera left=left.yaml``: a camera calibrated before enters the rig with its
    intrinsics and distortion held (issue 14: "intrinsics of some cameras may be fixed")."""
    from camcal_ros.core.camera_yaml import CameraCalibration, write_camera_yaml

    scene = simrig.stereo_rig()
    folders = _write_rendered_rig(scene, 14, 17, tmp_path / "images", ["left", "right"])
    left = scene.cameras[0]
    known = write_camera_yaml(
        tmp_path / "left_known.yaml",
        CameraCalibration((640, 480), "left", left.intrinsics.K, left.distortion, np.eye(3), np.hstack([left.intrinsics.K, np.zeros((3, 1))])),
    )
    argv = ["calibrate-images", *map(str, folders), *TARGET_ARGS, "--output-dir", str(tmp_path / "out")]
    report_path = tmp_path / "rig.json"
    assert main([*argv, "--known-camera", f"left={known}", "--report", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    cam0 = report["cameras"]["left"]
    for name in ("fx", "fy", "cx", "cy"):
        assert cam0["intrinsics"][name] == pytest.approx(getattr(left.intrinsics, name), abs=1e-9)
        assert name not in cam0["std"]  # held, not estimated
    assert "fx" in report["cameras"]["right"]["std"]  # the other camera is calibrated
    capsys.readouterr()
    # a name that is not a camera of the rig, and an unreadable file: refused before any image is read
    assert main([*argv, "--known-camera", f"middle={known}"]) == 1
    assert "no camera 'middle' in this rig" in capsys.readouterr().err
    assert main([*argv, "--known-camera", f"left={tmp_path / 'missing.yaml'}"]) == 1
    assert "--known-camera" in capsys.readouterr().err
    # one folder: a rig-only option refused by name
    assert main(["calibrate-images", str(folders[0]), *TARGET_ARGS, "--known-camera", f"left={known}"]) == 1
    assert "--known-camera" in capsys.readouterr().err


def _params_file(path: Path, **sections) -> Path:
    """A ROS 2 params file for node ``camcal`` with the given sections (``target={...}``)."""
    import yaml

    path.write_text(yaml.safe_dump({"camcal": {"ros__parameters": sections}}))
    return path


#: Loose single-camera gates: a dozen rendered views of one board, judged on what they show.
_LOOSE_GATES = {"min_views": 3, "min_coverage": 0.0, "max_rel_std_f": 0.5}


def test_target_options_reach_the_rig_detector_exactly_as_they_reach_one_camera(tmp_path):
    """``target.search_max_side`` from the params file, or ``--search-max-side``, is the
    detector's search resolution for a rig as for one camera: at 100 px the detector misses
    the board in some renders that it finds at the default 640 px, and the rig's left
    camera misses exactly the images the single-camera run of that folder misses."""
    folders = _write_rendered_rig(simrig.stereo_rig(), 14, 17, tmp_path / "images", ["left", "right"])
    params = _params_file(tmp_path / "coarse.yaml", target={"search_max_side": 100}, gates=_LOOSE_GATES)

    def rig_misses(*extra: str) -> dict[str, list[str]]:
        report = tmp_path / "rig.json"
        argv = ["calibrate-images", *map(str, folders), *TARGET_ARGS, "--output-dir", str(tmp_path / "out")]
        assert main([*argv, "--report", str(report), *extra]) == 0
        rejected = json.loads(report.read_text())["rejected"]
        return {c: sorted(r["image"] for r in rejected if r["camera"] == c) for c in ("left", "right")}

    assert rig_misses() == {"left": [], "right": []}  # the default search finds every board
    coarse = rig_misses("--params", str(params))
    assert coarse["left"] and coarse["right"]
    assert rig_misses("--search-max-side", "100") == coarse  # the option and the file agree
    assert (
        main(
            ["calibrate-rig", *map(str, folders), *TARGET_ARGS, "--output-dir", str(tmp_path / "o3")]
            + ["--report", str(tmp_path / "alias.json"), "--params", str(params)]
        )
        == 0
    )
    alias = json.loads((tmp_path / "alias.json").read_text())["rejected"]
    assert sorted(r["image"] for r in alias if r["camera"] == "left") == coarse["left"]

    single = tmp_path / "left.json"
    argv = ["calibrate-images", str(folders[0]), *TARGET_ARGS, "--params", str(params)]
    assert main([*argv, "--output", str(tmp_path / "left.yaml"), "--report", str(single)]) == 0
    missed = [r["image"] for r in json.loads(single.read_text())["views"]["rejected"] if "not found" in r["reason"]]
    assert sorted(missed) == coarse["left"]


def test_a_bad_target_option_is_refused_before_any_image_is_read(tmp_path, capsys):
    folders = _files(tmp_path / "a", ["a1.png"]), _files(tmp_path / "b", ["b1.png"])  # unreadable: never read
    argv = ["calibrate-images", str(tmp_path / "a"), str(tmp_path / "b"), *TARGET_ARGS]
    assert main([*argv, "--output-dir", str(tmp_path / "out"), "--search-max-side", "32"]) == 1
    err = capsys.readouterr().err
    assert "target.search_max_side: must be 0 (full resolution) or at least 64, got 32" in err
    assert "detecting" not in err and not (tmp_path / "out").exists() and folders


def test_baseline_gate_is_one_parameter_of_the_params_file_and_the_command_line(tmp_path, capsys):
    """``gates.max_baseline_std_mm`` in the params file gates the rig (exit 1, nothing
    written, the parameter named); ``--max-baseline-std-mm`` overrides it, 0 turns it
    off; a negative value is refused before any image is read."""
    folders = _write_rendered_rig(simrig.stereo_rig(), 10, 19, tmp_path / "images", ["left", "right"])
    strict = _params_file(tmp_path / "strict.yaml", gates={"max_baseline_std_mm": 0.001})
    out = tmp_path / "out"
    argv = ["calibrate-images", *map(str, folders), *TARGET_ARGS, "--output-dir", str(out)]
    assert main([*argv, "--params", str(strict), "--report", str(tmp_path / "r.json")]) == 1
    err = capsys.readouterr().err
    assert "gates.max_baseline_std_mm 0.001 mm" in err and "left->right" in err and str(strict) in err
    assert not (tmp_path / "r.json").exists() and not out.exists()
    assert (
        main([*argv, "--params", str(strict), "--max-baseline-std-mm", "0", "--report", str(tmp_path / "r.json")]) == 0
    )
    assert sorted(p.name for p in out.glob("*.yaml")) == ["left.yaml", "right.yaml"]
    assert json.loads((tmp_path / "r.json").read_text())["gates"] == {"max_baseline_std_mm": 0.0, "failed": []}
    negative = _params_file(tmp_path / "neg.yaml", gates={"max_baseline_std_mm": -1.0})
    capsys.readouterr()
    assert main([*argv, "--params", str(negative)]) == 1
    assert "gates.max_baseline_std_mm: must be >= 0" in capsys.readouterr().err
