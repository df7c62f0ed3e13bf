"""``camcal check BAG --calibration camera.yaml --extrinsic report.json``: exit codes, messages, report.

Recordings come from ``camcal synth`` (small: 320x240, one sample per pixel),
calibrated by ``camcal calibrate`` as a user would, then checked against
recordings of the same camera, of a refocused one (fx +1 %, about 4 sigma of
what 8 new views resolve here) and of another board (nothing detected).
"""

from __future__ import annotations

import json

import pytest

from camcal_ros.cli import main

SMALL = ["--resolution", "320x240", "--supersample", "1", "--motion-frames", "0"]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("check")

    def synth(name, *extra):
        assert main(["synth", "--output", str(d / name), *SMALL, *extra]) == 0
        return d / name

    paths = {
        "calibration": synth("cal.mcap", "--views", "20", "--seed", "1"),
        "same": synth("same.mcap", "--views", "8", "--seed", "2"),
        # default fx is 0.9375 * 320 = 300 px; the lens now gives 303
        "refocused": synth("refocused.mcap", "--views", "8", "--seed", "3", "--fx", "303"),
        "other_board": synth("other.mcap", "--views", "4", "--seed", "4", "--cols", "7", "--rows", "5"),
    }
    paths["yaml"], paths["report"] = d / "camera.yaml", d / "report.json"
    code = main(
        ["calibrate", str(paths["calibration"]), "--output", str(paths["yaml"]), "--report", str(paths["report"])]
    )
    assert code == 0
    return paths


def check(recordings, bag, *extra):
    return main(
        [
            "check",
            str(recordings[bag]),
            "--calibration",
            str(recordings["yaml"]),
            "--extrinsic",
            str(recordings["report"]),
            *extra,
        ]
    )


def test_same_camera_exits_0_and_writes_the_report(recordings, tmp_path, capsys):
    out = tmp_path / "check.json"
    assert check(recordings, "same", "--report", str(out)) == 0
    stdout = capsys.readouterr().out
    assert stdout.startswith("consistent:")
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "consistent" and doc["mode"] == "known_poses"
    assert doc["recording"] == str(recordings["same"])
    assert {t["group"] for t in doc["tests"]} >= {"residuals", "focal", "position", "orientation"}
    assert doc["frames"]["accepted"] >= doc["n_views"] >= 4


def test_refocused_camera_exits_3_naming_the_focal_length(recordings, capsys):
    assert check(recordings, "refocused") == 3
    assert capsys.readouterr().out.startswith("recalibrate: the focal length changed +1.")


def test_the_params_files_check_section_sets_the_defaults_the_command_line_overrides(recordings, tmp_path, capsys):
    from camcal_ros.core.config import SessionConfig, format_params_file

    params = tmp_path / "params.yaml"
    params.write_text(format_params_file(SessionConfig.from_params({"check.min_views": 50}), "camcal"))
    assert check(recordings, "same", "--params", str(params)) == 1  # as the node's ~/check would answer
    assert "the check needs at least 50" in capsys.readouterr().out
    assert check(recordings, "same", "--params", str(params), "--min-views", "4") == 0


def test_no_target_seen_exits_1_with_the_reason(recordings, tmp_path, capsys):
    out = tmp_path / "check.json"
    assert check(recordings, "other_board", "--report", str(out)) == 1
    captured = capsys.readouterr()
    assert "cannot tell: no views of the target" in captured.err
    assert json.loads(out.read_text())["reason"] == "no_views"


def test_intrinsics_only_without_the_report_needs_the_noise(recordings, capsys):
    args = ["check", str(recordings["same"]), "--calibration", str(recordings["yaml"])]
    assert main(args) == 1
    assert "--sigma-px" in capsys.readouterr().err
    sigma_px = json.loads(recordings["report"].read_text())["sigma_px"]
    assert main([*args, "--sigma-px", str(sigma_px), "--min-views", "3"]) == 0
    assert "consistent" in capsys.readouterr().out


def test_report_of_another_calibration_is_refused(recordings, tmp_path, capsys):
    report = json.loads(recordings["report"].read_text())
    report["intrinsics"]["fx"] *= 1.1
    other = tmp_path / "other.json"
    other.write_text(json.dumps(report))
    args = ["check", str(recordings["same"]), "--calibration", str(recordings["yaml"]), "--extrinsic", str(other)]
    assert main(args) == 1
    assert "does not belong to the camera YAML" in capsys.readouterr().err
