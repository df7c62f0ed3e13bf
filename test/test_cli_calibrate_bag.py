"""``camcal calibrate BAG``: offline calibration of ``camcal synth`` recordings against their ground truth.

Two recordings: one made here by ``camcal synth`` (25 key poses, 640x480, the
default pose noise of 0.2 mm and 0.02 deg on, the default lens), and the
shipped demo ``data/demo.mcap`` (the same pose noise); both calibrated with the
shipped ``config/camcal.yaml``, the file the node uses.

Tolerances
----------
Every estimated value must lie within 3 sigma of the truth (two-sided: about
1 in 370 per value for Gaussian errors), with sigma the *reported* standard
deviation: in known-pose mode the default ``pose_noise: auto`` estimates the
tracked-pose noise and the sigma includes it. The extrinsic ``T_camera_world``
must also pass as a whole: squared Mahalanobis distance (6 dof) at most
``chi2_6(0.997) = 20.06``, the 3-sigma-equivalent region.

The recording made here adds a floor of 0.05 px on fx, fy, cx, cy for detector
bias: corners found on rendered boards are biased by 0.02-0.03 px
(shared/ENVIRONMENT.md), the same way in every view, which no sigma computed
from the residuals contains. The demo recording is checked without the floor.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from camcal_ros.cli import main
from camcal_ros.core.camera_yaml import read_camera_yaml

N_SIGMA = 3.0
PIXEL_FLOOR_PX = 0.05
PIXEL_PARAMETERS = ("fx", "fy", "cx", "cy")
#: chi-square quantile, 6 dof, p = 0.997 (the 3-sigma-equivalent region)
CHI2_6_997 = 20.06
DEMO = Path(__file__).resolve().parents[1] / "data" / "demo.mcap"

SYNTH_ARGS = [
    # supersample 3 (synth's default), not 2: 2x2 samples per edge pixel quantise the
    # rendered edges, which moves every corner by a few hundredths of a pixel in a
    # pattern that repeats from view to view and pulls fx, fy, cy by 0.5-1.3 px
    # (-1.6 to -3.4 sigma of the formal sigma) with corners as accurate as the
    # detector's; at 3 the errors stay within 1.5 sigma, at 6 within 1.9 (measured)
    "--views", "25", "--seed", "5", "--resolution", "640x480", "--supersample", "3",
    # synth's default timing (10 fps, 2 frames per key pose, 1 while moving between them):
    # a view is taken only once confirmed still, so the motion frames never become views
]


def run_cli(*argv) -> tuple[int, str, str]:
    """Run ``camcal ARGV`` in-process; returns (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("synth") / "synth.mcap"
    code, _, err = run_cli("synth", "--output", path, *SYNTH_ARGS)
    assert code == 0, err
    return path


@pytest.fixture(scope="module")
def calibrated(recording, tmp_path_factory):
    """Both modes, calibrated once: mode -> (stdout, stderr, report dict, yaml path)."""
    out = {}
    for mode in ("known_pose", "planar"):
        directory = tmp_path_factory.mktemp(mode)
        yaml_path, report_path = directory / "camera.yaml", directory / "report.json"
        code, stdout, stderr = run_cli(
            "calibrate", recording, "--mode", mode, "--output", yaml_path, "--report", report_path
        )
        assert code == 0, stderr
        out[mode] = (stdout, stderr, json.loads(report_path.read_text()), yaml_path)
    return out


def assert_within_uncertainty(report: dict, floor_px: float = PIXEL_FLOOR_PX) -> int:
    """Every compared value within N_SIGMA of the truth (and the extrinsic within the
    chi-square region); returns how many values were checked."""
    comparison = report["truth_comparison"]
    checks = [(r["name"], r["error"], r["std"]) for r in comparison["parameters"] if r["std"] is not None]
    for block in ("extrinsic",):
        for name, c in (comparison.get(block) or {}).get("components", {}).items():
            checks.append((name, c["error"], c["std"]))
    failures = []
    for name, error, sigma in checks:
        floor = floor_px if name in PIXEL_PARAMETERS else 0.0
        if abs(error) > N_SIGMA * sigma + floor:
            failures.append(f"{name}: error {error:+.4g}, sigma {sigma:.3g} ({error / sigma:+.1f} sigma)")
    extrinsic = comparison.get("extrinsic")
    if extrinsic is not None and extrinsic["mahalanobis"] ** 2 > CHI2_6_997:
        failures.append(f"T_camera_world: Mahalanobis distance {extrinsic['mahalanobis']:.2f} (6 dof)")
    assert not failures, failures
    return len(checks)


def test_known_pose_mode_recovers_the_truth_within_its_uncertainty(calibrated):
    stdout, _, report, yaml_path = calibrated["known_pose"]
    assert report["mode"] == "known_poses"
    checked = assert_within_uncertainty(report)
    assert checked == 4 + 5 + 6  # fx fy cx cy, k1 k2 p1 p2 k3, T_camera_world (skew fixed)
    # the pose noise is modelled and its estimate is the recording's 0.2 mm: the images resolve
    # most of the ~60 translation coordinates (redundancy ~55), so the estimate scatters by
    # about 1 / sqrt(2 * 55) = 10 %; 30 % is 3 of those
    assert report["pose_noise"] == "auto"
    truth = report["ground_truth"]
    assert report["pose_sigma_m"] == pytest.approx(truth["pose_noise_position_m"], rel=0.3)
    assert "tracked-pose noise (estimated from the data)" in stdout and "treats the tracked poses" not in stdout
    # the camera's position, as a person would measure it, to the millimetre
    assert report["truth_comparison"]["extrinsic"]["position_error_mm"] < 2.0
    # the written YAML is the reported camera, bit for bit
    calibration = read_camera_yaml(yaml_path)
    np.testing.assert_array_equal(calibration.K, np.asarray(report["K"]))
    assert calibration.distortion.coefficients == tuple(report["distortion"]["coefficients"])


def test_planar_mode_recovers_the_truth_within_its_uncertainty(calibrated):
    _, _, report, _ = calibrated["planar"]
    assert report["mode"] == "planar"
    assert report["T_camera_world"] is None
    assert assert_within_uncertainty(report) == 4 + 5
    assert "extrinsic" not in report["truth_comparison"]


def test_summary_table_puts_the_result_beside_the_truth(calibrated):
    stdout, stderr, report, _ = calibrated["known_pose"]
    header = stdout.splitlines()[0].split()
    assert header[:3] == ["parameter", "value", "std"] and "truth" in header and "error/σ" in header
    rows = {line.split()[0]: line.split() for line in stdout.splitlines()[2:12]}
    assert set(rows) == {"fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"}
    assert float(rows["fx"][1]) == pytest.approx(report["intrinsics"]["fx"], rel=1e-5)
    # columns: parameter, value, std, cross-validated std, truth, ...
    assert float(rows["fx"][4]) == pytest.approx(report["ground_truth"]["fx"], rel=1e-5)
    assert rows["skew"][2] == "fixed"
    assert "extrinsic error vs truth: translation" in stdout and "rotation" in stdout
    assert f"views used {len(report['views_used'])}" in stdout
    # rejected frames are counted by reason (the duplicate dwell frames at least)
    assert "frames rejected:" in stdout and "duplicate" in stdout
    assert "reading" in stderr  # the progress bar went to stderr, not into the table


def test_report_holds_what_the_pictures_and_a_reader_need(calibrated):
    _, _, report, _ = calibrated["known_pose"]
    n = len(report["residuals"])
    assert n == report["n_points"] and len(report["image_points"]) == n
    views = report["views"]["observations"]
    assert [o["index"] for o in views if o["used"]] == report["views_used"]
    # observed = the view's point the residual row refers to
    v, p = report["residual_view"][7], report["residual_point"][7]
    assert report["image_points"][7] == views[v]["image_points"][p]
    recording = report["recording"]
    assert recording["images"] > len(views) and recording["poses"] > recording["images"]
    assert not recording["damaged"]
    assert report["config"]["mode"] == "known_pose"


def test_truncated_recording_calibrates_on_what_survives_with_a_warning(recording, calibrated, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: int(0.6 * len(data))])
    code, stdout, stderr = run_cli(
        "calibrate", cut, "--mode", "planar", "--output", tmp_path / "camera.yaml", "--report", tmp_path / "report.json"
    )
    assert code == 0, stderr
    assert "warning: recording" in stderr and "damaged" in stderr and "what survives" in stderr
    report = json.loads((tmp_path / "report.json").read_text())
    full = calibrated["planar"][2]
    assert report["recording"]["damaged"]
    assert report["recording"]["damage"]["messages_recovered"] > 0
    # about 60 % of the images: fewer views than the whole recording, but enough
    assert 0.4 * full["recording"]["images"] < report["recording"]["images"] < 0.8 * full["recording"]["images"]
    assert len(report["views_used"]) < len(full["views_used"])
    assert_within_uncertainty(report)


def test_a_rosbag2_folder_gives_the_same_calibration(recording, calibrated, tmp_path):
    folder = tmp_path / "bag"
    folder.mkdir()
    shutil.copy(recording, folder / "bag_0.mcap")
    (folder / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n"
        "  relative_file_paths: [bag_0.mcap]\n  files:\n  - path: bag_0.mcap\n"
        "    starting_time: {nanoseconds_since_epoch: 0}\n"
    )
    code, _, stderr = run_cli("calibrate", folder, "--mode", "planar", "--output", tmp_path / "camera.yaml")
    assert code == 0, stderr
    expected = read_camera_yaml(calibrated["planar"][3])
    got = read_camera_yaml(tmp_path / "camera.yaml")
    assert got == expected


def test_failed_gate_exits_1_names_the_gate_and_leaves_previous_files(recording, tmp_path):
    yaml_path, report_path = tmp_path / "camera.yaml", tmp_path / "report.json"
    yaml_path.write_text("previous calibration\n")
    report_path.write_text('{"previous": true}\n')
    params = tmp_path / "strict.yaml"
    params.write_text("camcal:\n  ros__parameters:\n    mode: planar\n    gates:\n      max_rms_px: 0.001\n")
    code, stdout, stderr = run_cli(
        "calibrate", recording, "--params", params, "--output", yaml_path, "--report", report_path
    )
    assert code == 1
    assert "gates.max_rms_px" in stderr and "Nothing written" in stderr
    assert "RMS reprojection error" in stdout  # the user still sees what was found
    assert yaml_path.read_text() == "previous calibration\n"
    assert report_path.read_text() == '{"previous": true}\n'


def test_missing_pose_topic_is_named_with_the_candidates(recording, tmp_path):
    code, _, stderr = run_cli(
        "calibrate", recording, "--pose-topic", "/robot/pose", "--output", tmp_path / "camera.yaml"
    )
    assert code == 1
    assert "/robot/pose" in stderr and "/target_pose" in stderr and "--mode planar" in stderr
    assert not (tmp_path / "camera.yaml").exists()


def test_params_file_with_node_parameters_is_accepted(tmp_path):
    from camcal_ros.commands.calibrate_bag import default_params_path, load_parameters

    shipped = default_params_path()
    assert shipped is not None and shipped.name == "camcal.yaml"
    params = tmp_path / "node.yaml"
    text = shipped.read_text()
    assert "image_transport: raw" in text and "rectify_alpha: 0.0" in text  # the node's file
    params.write_text(
        text.replace("image_transport: raw", "image_transport: compressed")
        .replace("rectify_alpha: 0.0", "rectify_alpha: 0.5")
        .replace("resume: false", "resume: true")
    )
    config, node_params = load_parameters(params, {"mode": "planar"})
    assert config.mode == "planar"
    assert config.resume is False  # offline, the recording is the only input
    assert node_params["image_transport"] == "compressed" and node_params["rectify_alpha"] == 0.5
    bad = tmp_path / "typo.yaml"
    bad.write_text("camcal:\n  ros__parameters:\n    image_topik: /x\n")
    from camcal_ros.core.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="image_topic"):
        load_parameters(bad)


def test_images_are_converted_for_detection_as_the_node_converts_them():
    """Compressed (PNG), 16-bit and colour images: what the node's conversions give (see ros/conversions.py)."""
    import cv2

    from camcal_ros.bag.messages import image_message
    from camcal_ros.commands.calibrate_bag import image_for_detection

    rng = np.random.default_rng(3)
    gray = rng.integers(0, 256, size=(40, 60), dtype=np.uint8)
    ok, png = cv2.imencode(".png", gray)
    assert ok
    compressed = {"format": "png", "data": png.tobytes()}
    np.testing.assert_array_equal(image_for_detection(compressed, "sensor_msgs/msg/CompressedImage"), gray)
    deep = rng.integers(0, 4096, size=(40, 60), dtype=np.uint16)  # 12-bit data: kept 16-bit for detection
    got = image_for_detection(image_message(deep, 1, "cam", "mono16"), "sensor_msgs/msg/Image")
    assert got.dtype == np.uint16 and np.array_equal(got, deep)
    rgb = rng.integers(0, 256, size=(40, 60, 3), dtype=np.uint8)
    got = image_for_detection(image_message(rgb, 1, "cam", "rgb8"), "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(got, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    from camcal_ros.core.errors import InvalidInputError

    with pytest.raises(InvalidInputError):
        image_for_detection({"format": "png", "data": b"not a png"}, "sensor_msgs/msg/CompressedImage")


@pytest.fixture(scope="module")
def demo_calibrated(tmp_path_factory):
    """The shipped demo recording, calibrated with the defaults, with --mode planar and
    with the tracked poses taken as exact."""
    if not DEMO.is_file():
        pytest.skip(f"{DEMO} is not in this checkout")
    out = {}
    for mode, extra in (("known_pose", ()), ("planar", ("--mode", "planar")), ("exact", ("--pose-noise", "exact"))):
        directory = tmp_path_factory.mktemp("demo_" + mode)
        report_path = directory / "report.json"
        code, stdout, stderr = run_cli(
            "calibrate", DEMO, *extra, "--output", directory / "camera.yaml", "--report", report_path
        )
        assert code == 0, stderr
        out[mode] = (stdout, json.loads(report_path.read_text()))
    return out


def test_demo_recording_known_pose_recovers_the_truth_within_its_uncertainty(demo_calibrated):
    """The issue's acceptance test: the defaults (known_pose mode, pose noise estimated) on
    the demo recording, synthesised with 0.2 mm / 0.02 deg of pose noise. With the poses
    taken as exact the same recording put cx at 6.9 sigma and the extrinsic at 13 sigma."""
    stdout, report = demo_calibrated["known_pose"]
    assert report["mode"] == "known_poses" and report["pose_noise"] == "auto"
    assert assert_within_uncertainty(report, floor_px=0.0) == 4 + 5 + 6
    assert report["truth_comparison"]["extrinsic"]["mahalanobis"] is not None
    assert "tracked-pose noise (estimated from the data)" in stdout
    # the estimate is the recording's 0.2 mm / 0.02 deg (38 views: within 30 %, ~3 std)
    truth = report["ground_truth"]
    assert report["pose_sigma_m"] == pytest.approx(truth["pose_noise_position_m"], rel=0.3)
    assert report["pose_sigma_rad"] == pytest.approx(truth["pose_noise_angle_rad"], rel=0.3)


def test_demo_recording_with_the_poses_taken_as_exact_is_overconfident(demo_calibrated):
    """The failure the pose-noise model fixes: the same recording, poses trusted as exact,
    puts the extrinsic far outside its reported uncertainty (13 sigma when measured)."""
    stdout, report = demo_calibrated["exact"]
    assert report["pose_noise"] == "exact" and report["pose_sigma_m"] == 0.0
    assert report["truth_comparison"]["extrinsic"]["mahalanobis"] ** 2 > 5 * CHI2_6_997
    assert "treats the tracked poses as exact" in stdout


def test_demo_recording_planar_recovers_the_truth_within_its_uncertainty(demo_calibrated):
    _, report = demo_calibrated["planar"]
    assert report["mode"] == "planar" and report["pose_noise"] == ""
    assert assert_within_uncertainty(report, floor_px=0.0) == 4 + 5
