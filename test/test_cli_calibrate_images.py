"""``camcal calibrate-images``: real images against OpenCV, and every quiet-CLI case of issue 12.

Reference values: ../shared/data/opencv_left_right/README.md (OpenCV 5.1 calibrateCamera,
plumb_bob with k3 fixed, and Bouguet's toolbox) and ../shared/data/fisheye_webcam/README.md
(cv2.fisheye.calibrate). The tolerances are the issue's: 0.5 px of OpenCV's values and 1.0 px
of Bouguet's. RMS: OpenCV's README figure comes from *its* corners; on *our* corners
cv2.calibrateCamera is rerun here and must give our RMS to 1e-4 px (the same least-squares
minimum; BENCHMARKS real_images: ratio 1.0000), or more where our outlier rejection dropped
corners it kept; against the README figure ours must be no worse (+0.002 px for rounding):
our detector's corners fit the model better (0.177 vs 0.1985 px on left).

The quiet cases run on rendered images (camcal_ros.sim): a 9x6 board, 30 mm squares, the
webcam of calibration_scenes, named Image1.png ... so that natural order matters.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from calibration_scenes import D_TRUE, IMAGE_SIZE, K_TRUE, chessboard, random_poses

from camcal_ros.cli import main
from camcal_ros.core import Distortion, Intrinsics
from camcal_ros.core.camera_yaml import CameraCalibration, read_camera_yaml
from camcal_ros.core.targets import Chessboard
from camcal_ros.sim.render import render_target

OPENCV_FIX_K3 = {  # README table: plumb_bob, k3 fixed 0
    "left": {"rms": 0.1985, "fx": 532.993, "fy": 533.150, "cx": 341.762, "cy": 234.096},
    "right": {"rms": 0.211, "fx": 536.938, "fy": 536.528, "cx": 326.872, "cy": 249.247},
}
BOUGUET = {
    "left": {"fx": 533.004, "fy": 533.153, "cx": 341.586, "cy": 234.259},
    "right": {"fx": 536.983, "fy": 536.569, "cx": 326.472, "cy": 249.333},
}


@pytest.mark.parametrize("camera", ["left", "right"])
def test_calibrate_images_matches_opencv_and_bouguet_and_writes_loadable_files(shared_data, tmp_path, camera, capsys):
    out_yaml, out_json = tmp_path / "camera.yaml", tmp_path / "report.json"
    code = main(
        [
            "calibrate-images",
            str(shared_data / "opencv_left_right" / camera),
            "--pattern",
            "chessboard",
            "--cols",
            "9",
            "--rows",
            "6",
            "--square-size",
            "0.03",
            "--model",
            "plumb_bob",
            "--fix",
            "k3",
            "--camera-name",
            f"{camera}_camera",
            "--output",
            str(out_yaml),
            "--report",
            str(out_json),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "RMS reprojection error" in printed and "views used 14" in printed

    report = json.loads(out_json.read_text())
    ref = OPENCV_FIX_K3[camera]
    assert report["report_version"] == 1
    # OpenCV on exactly our corners: the same minimum (module notes)
    used = [o for o in report["views"]["observations"] if o["used"]]
    obj = [np.asarray(Chessboard(9, 6, 0.03).object_points, np.float32)[np.asarray(o["ids"])] for o in used]
    img = [np.asarray(o["image_points"], np.float32) for o in used]
    flags = cv2.CALIB_FIX_K3
    rms_cv = cv2.calibrateCamera(obj, img, (640, 480), None, None, flags=flags)[0]
    assert rms_cv - 0.01 <= report["rms_px"] <= rms_cv + 1e-4, (report["rms_px"], rms_cv, report["outliers"])
    assert report["rms_px"] <= ref["rms"] + 0.002
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(report[name] - ref[name]) < 0.5, (name, report[name], ref[name])
        assert abs(report[name] - BOUGUET[camera][name]) < 1.0, (name, report[name], BOUGUET[camera][name])
        assert 0 < report["std"][name] <= report["std_cross_validation"][name]
    assert report["skew"] == 0.0
    assert report["distortion"]["model"] == "plumb_bob"
    assert report["distortion"]["coefficients"][4] == 0.0  # k3 held fixed
    assert len(report["per_view_rms_px"]) == 14
    assert len(report["views"]["used"]) == 14 and report["views"]["rejected"] == []

    # The YAML loads back into exactly the calibration the result describes.
    loaded = read_camera_yaml(out_yaml)
    assert loaded.camera_name == f"{camera}_camera"
    assert loaded.image_size == (640, 480)
    np.testing.assert_allclose(loaded.K[0, 0], report["fx"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(loaded.distortion.coefficients, report["distortion"]["coefficients"], atol=1e-12)
    assert loaded == read_camera_yaml(out_yaml)  # reading is deterministic
    assert isinstance(loaded, CameraCalibration)


def test_calibrate_images_on_a_folder_without_images_is_a_clear_error(tmp_path, capsys):
    code = main(
        [
            "calibrate-images",
            str(tmp_path),
            "--pattern",
            "chessboard",
            "--cols",
            "9",
            "--rows",
            "6",
            "--square-size",
            "0.03",
            "--output",
            str(tmp_path / "c.yaml"),
        ]
    )
    assert code == 1
    assert "no images" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()


FISHEYE_OPENCV = {"rms": 0.2762, "fx": 311.26, "fy": 311.06, "cx": 326.67, "cy": 310.18}  # cv2.fisheye, README


def test_fisheye_webcam_matches_opencv_and_rejects_outlier_corners_by_default(shared_data, tmp_path, capsys):
    """Every board found (15/15), fx fy cx cy within 0.5 px of cv2.fisheye.calibrate on the
    same images; outlier rejection (outlier_k_sigma 5) is on by default and drops a few
    corners of this hand-held paper board; with --outlier-k-sigma 0 it is off."""
    folder = shared_data / "fisheye_webcam"
    args = [
        "calibrate-images",
        str(folder),
        "--pattern",
        "chessboard",
        "--cols",
        "6",
        "--rows",
        "9",
        "--square-size",
        "0.025",
        "--model",
        "equidistant",
    ]
    code = main(args + ["--output", str(tmp_path / "a.yaml"), "--report", str(tmp_path / "a.json")])
    assert code == 0, capsys.readouterr().err
    report = json.loads((tmp_path / "a.json").read_text())
    assert len(report["views"]["used"]) == 15 and report["views"]["rejected"] == []
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(report[name] - FISHEYE_OPENCV[name]) < 0.5, (name, report[name])
    assert report["rms_px"] < FISHEYE_OPENCV["rms"]  # better: the outlier corners are out
    assert len(report["outliers"]) > 0
    assert "the board is not flat: enable board warp" in capsys.readouterr().out
    code = main(args + ["--outlier-k-sigma", "0", "--output", str(tmp_path / "b.yaml")])
    assert code == 0
    assert "outlier points rejected" not in capsys.readouterr().out


# --------------------------------------------------------------------------- quiet-CLI cases (rendered images)


def render_folder(folder: Path, n_views: int, seed: int, blank=()) -> Path:
    """Image1.png ... Image<n>.png of the board at random poses; indices in ``blank`` show no board."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    board = Chessboard(9, 6, 0.03)
    obj = chessboard()
    intrinsics = Intrinsics(K_TRUE[0, 0], K_TRUE[1, 1], K_TRUE[0, 2], K_TRUE[1, 2])
    distortion = Distortion("plumb_bob", tuple(D_TRUE))
    for k, T in enumerate(random_poses(rng, n_views, obj, margin_px=30.0), start=1):
        if k in blank:
            image = np.full(IMAGE_SIZE[::-1], 128, np.uint8)
        else:
            image = render_target(board, intrinsics, distortion, T, IMAGE_SIZE, supersample=2, background="gray")
        cv2.imwrite(str(folder / f"Image{k}.png"), image)
    return folder


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    return render_folder(tmp_path_factory.mktemp("images") / "set", 12, seed=90, blank=(3,))


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


TARGET = ("--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-size", "0.03")


def test_views_are_listed_by_file_name_in_natural_order_with_their_rms(rendered, tmp_path):
    report_path = tmp_path / "report.json"
    code, out, err = run_cli(
        "calibrate-images", rendered, *TARGET, "--fix", "k3", "--output", tmp_path / "c.yaml", "--report", report_path
    )
    assert code == 0, err
    assert out.startswith("solver: converged")
    lines = out.splitlines()
    start = lines.index("per-view RMS (px):") + 1
    listed = [line.split()[0] for line in lines[start : start + 11]]
    assert listed == [f"Image{k}.png" for k in (1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12)]
    assert "  rejected Image3.png: " in out
    report = json.loads(report_path.read_text())
    names = [o["name"] for o in report["views"]["observations"]]
    assert names == [f"Image{k}.png" for k in (1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12)]
    assert [r["image"] for r in report["views"]["rejected"]] == ["Image3.png"]
    per_view = {n: float(line.split()[1]) for n, line in zip(listed, lines[start : start + 11])}
    rms = dict(zip([names[i] for i in report["views_used"]], report["per_view_rms_px"]))
    assert per_view == pytest.approx(rms, abs=1e-4)
    # the report holds the corners: camcal report draws coverage and residuals from it
    code, _, err = run_cli("report", report_path, "--output", tmp_path / "r.html")
    assert code == 0 and "no image points" not in err
    html = (tmp_path / "r.html").read_text()
    assert html.count('class="corner"') >= 11 * 54 and "Image12.png" in html


def test_a_failed_gate_exits_1_and_writes_nothing(tmp_path):
    folder = render_folder(tmp_path / "few", 6, seed=91)
    out_yaml, out_json = tmp_path / "c.yaml", tmp_path / "r.json"
    code, out, err = run_cli("calibrate-images", folder, *TARGET, "--output", out_yaml, "--report", out_json)
    assert code == 1
    assert "calibration rejected by gate" in err and "gates.min_views needs 10" in err and "Nothing written" in err
    assert not out_yaml.exists() and not out_json.exists()
    assert "views used 6" in out  # the table is still shown, so the user sees why


def test_a_solve_that_did_not_converge_fails_unless_allowed(rendered, tmp_path):
    out_yaml = tmp_path / "c.yaml"
    code, out, err = run_cli("calibrate-images", rendered, *TARGET, "--max-iterations", "2", "--output", out_yaml)
    assert code == 1 and "the solver did not converge" in err and not out_yaml.exists()
    assert "NOT converged" in out
    code, out, err = run_cli(
        "calibrate-images", rendered, *TARGET, "--max-iterations", "2", "--allow-not-converged", "--output", out_yaml
    )
    assert code == 0 and out_yaml.exists()
    assert "warning: the solver did not converge" in err


@pytest.mark.parametrize(
    "extra, message",
    [
        (("--fix", "k9"), "fix: 'k9' is not a parameter of model plumb_bob"),
        (("--model", "equidistant", "--fix", "p1"), "fix: 'p1' is not a parameter of model equidistant"),
        (("--output", "{tmp}/missing/c.yaml"), "the directory {tmp}/missing does not exist"),
        (("--report", "{tmp}"), "is a directory"),
        (("--max-iterations", "0"), "--max-iterations must be at least 1"),
    ],
)
def test_arguments_are_checked_before_any_image_is_read(rendered, tmp_path, extra, message):
    args = [str(a).format(tmp=tmp_path) for a in extra]
    if "--output" not in args:
        args += ["--output", str(tmp_path / "c.yaml")]
    code, out, err = run_cli("calibrate-images", rendered, *TARGET, *args)
    assert code == 1 and message.format(tmp=tmp_path) in err
    assert "detecting" not in err and out == ""  # failed before the first image
