"""``camcal calibrate-images --poses``: pose noise far above the tracker's spec is reported, as by the session.

The rendered folder of ``test_cli_calibrate_images_poses`` (25 mm squares)
calibrated with ``--square-size`` 3 % too large and ``--skip-pose-check`` (the
pose check itself refuses the square size): pose_noise auto absorbs the misfit
as millimetres of "tracker noise", which the summary must call a model check
finding (``pose_noise_expected_m``, 1 mm by default); with the right square size it must not.
"""

from __future__ import annotations

from test_cli_calibrate_images_poses import SQUARE, _robot_poses, _write_table, rendered, run_cli  # noqa: F401

SPEC_WARNING = "far above the tracker's spec"


def _calibrate(folder, table, tmp_path, square: float):
    target = ("--pattern", "chessboard", "--cols", "9", "--rows", "6", "--square-size", str(square))
    return run_cli(
        "calibrate-images", folder, *target, "--poses", table, "--estimate-target-offset", "--skip-pose-check",
        "--allow-not-converged", "-o", tmp_path / "camera.yaml",
    )  # fmt: skip


def test_a_wrong_square_size_shows_as_pose_noise_far_above_the_spec(rendered, tmp_path):  # noqa: F811
    folder, truth = rendered
    table = _write_table(tmp_path / "poses.yaml", _robot_poses(truth, "static"))
    _, out, err = _calibrate(folder, table, tmp_path, SQUARE * 1.03)
    assert SPEC_WARNING in out, out
    assert "model check: the estimated tracked-pose noise" in out
    _, out, err = _calibrate(folder, table, tmp_path, SQUARE)
    assert SPEC_WARNING not in out + err
