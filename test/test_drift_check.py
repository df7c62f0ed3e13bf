"""The drift check (camcal_ros.core.drift_check) on synthetic cameras with ground truth.

Scenes: the webcam of calibration_scenes (OpenCV's projection, not ours), a 9x6
board, 0.3 px noise per coordinate. A calibration is solved from 20-30 views;
the check scores 10-15 new views of the same camera (unchanged) or of a
changed one (moved, turned, refocused). Drifts are chosen several sigma above
what the check can resolve with these views, so "caught" is a statement about
the statistics, not about a lucky seed; the Monte-Carlo rates are in
test_drift_check_statistics.py and BENCHMARKS.md.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from calibration_scenes import D_TRUE, IMAGE_SIZE, K_TRUE, chessboard, observe, random_poses

from camcal_ros.core import calibrate_known_poses, calibrate_planar, invert_transform, make_transform
from camcal_ros.core.drift_check import CannotTell, DeployedCalibration, Verdict, check_drift
from camcal_ros.core.errors import FileFormatError, InvalidInputError
from camcal_ros.core.transforms import rodrigues_to_matrix

OBJ = chessboard()
#: eye-to-hand: a static camera 0.5 m from the world origin
T_CAMERA_WORLD = make_transform(rodrigues_to_matrix([0.05, -0.1, 0.02]), [0.1, 0.0, 0.5])
#: eye-in-hand: the camera on the tracked frame, the board fixed in the world
T_CAMERA_TRACKED = make_transform(rodrigues_to_matrix([0.0, 0.1, 0.0]), [0.02, -0.05, 0.03])
T_WORLD_TARGET = make_transform(np.eye(3), [0.3, 0.2, 0.0])


def eye_to_hand(rng, n_views, K=K_TRUE, T_camera_world=T_CAMERA_WORLD, noise_px=0.3):
    """Views of the board on a tracked frame seen by a camera at ``T_camera_world``.

    The tracked poses are exact in the world; the images come from the camera
    as it is *now* (``K``, ``T_camera_world``), so a changed camera is what the
    deployed calibration no longer describes.
    """
    poses = random_poses(rng, n_views, OBJ, K=K)  # T_camera_target
    T_world_tracked = [invert_transform(T_camera_world) @ T for T in poses]
    o, i = observe(rng, OBJ, poses, K=K, noise_px=noise_px)
    return o, i, T_world_tracked


def eye_in_hand(rng, n_views, T_camera_tracked=T_CAMERA_TRACKED):
    poses = random_poses(rng, n_views, OBJ)
    T_world_tracked = [T_WORLD_TARGET @ invert_transform(T) @ T_camera_tracked for T in poses]
    o, i = observe(rng, OBJ, poses)
    return o, i, T_world_tracked


def moved(T, dx_m=0.0, rot=(0.0, 0.0, 0.0)):
    """``T_camera_x`` of a camera displaced by ``dx_m`` along its own x axis, then
    turned about its centre by the rotation vector ``rot`` (rad, camera axes)."""
    dR = rodrigues_to_matrix(np.asarray(rot, dtype=float))
    return make_transform(dR @ T[:3, :3], dR @ (T[:3, 3] - np.array([dx_m, 0.0, 0.0])))


@pytest.fixture(scope="module")
def known_pose_calibration():
    o, i, T = eye_to_hand(np.random.default_rng(100), 30)
    return DeployedCalibration.from_result(calibrate_known_poses(o, i, T, IMAGE_SIZE))


@pytest.fixture(scope="module")
def planar_calibration():
    o, i, _ = eye_to_hand(np.random.default_rng(101), 30)
    return DeployedCalibration.from_result(calibrate_planar(o, i, IMAGE_SIZE))


def test_unchanged_camera_is_consistent(known_pose_calibration):
    o, i, T = eye_to_hand(np.random.default_rng(1), 15)
    result = check_drift(known_pose_calibration, o, i, T)
    assert result.verdict is Verdict.CONSISTENT, result.message
    assert result.message.startswith("consistent")
    assert {t.group for t in result.tests} == {
        "residuals",
        "focal",
        "principal_point",
        "distortion",
        "position",
        "orientation",
    }
    # the residuals are those of the truth: RMS near sqrt(2) * 0.3 px
    assert result.rms_px == pytest.approx(0.3 * np.sqrt(2), rel=0.1)
    assert result.expected_rms_px == pytest.approx(known_pose_calibration.sigma_px * np.sqrt(2), rel=0.01)


def test_camera_moved_2mm_is_caught_and_named(known_pose_calibration):
    o, i, T = eye_to_hand(np.random.default_rng(2), 15, T_camera_world=moved(T_CAMERA_WORLD, dx_m=0.002))
    result = check_drift(known_pose_calibration, o, i, T)
    assert result.verdict is Verdict.DRIFT
    assert result.drifted[0] in ("position", "residuals")
    assert "position" in result.drifted
    assert "the camera moved" in result.message and "mm" in result.message
    position = result.test("position")
    # the estimate of the displacement is within 3 of its reported std of the truth (2 mm)
    assert abs(position.magnitude - 2.0) < 3 * max(position.std)
    assert result.message.startswith("recalibrate: the camera moved")


def test_camera_rolled_is_caught_and_named(known_pose_calibration):
    rot = np.radians([0.0, 0.0, 0.1])  # about the optical axis: nothing else looks like it
    o, i, T = eye_to_hand(np.random.default_rng(3), 15, T_camera_world=moved(T_CAMERA_WORLD, rot=rot))
    result = check_drift(known_pose_calibration, o, i, T)
    assert result.verdict is Verdict.DRIFT
    assert "orientation" in result.drifted
    assert "the camera turned 0.1" in result.message


def test_camera_panned_is_caught_and_suspects_named(known_pose_calibration):
    # Turning about the image y axis moves every pixel as a principal-point shift
    # of f * angle would (4.2 px here): the residuals catch it, the groups share it.
    rot = np.radians([0.0, 0.3, 0.0])
    o, i, T = eye_to_hand(np.random.default_rng(3), 15, T_camera_world=moved(T_CAMERA_WORLD, rot=rot))
    result = check_drift(known_pose_calibration, o, i, T)
    assert result.verdict is Verdict.DRIFT
    assert result.drifted[0] == "residuals"
    assert "do not fit the calibration" in result.message
    assert "orientation" in result.message.split("largest changes:")[1]


def test_focal_change_of_0_3_percent_is_caught_and_named(known_pose_calibration):
    K = K_TRUE.copy()
    K[0, 0] *= 1.003
    K[1, 1] *= 1.003
    o, i, T = eye_to_hand(np.random.default_rng(4), 15, K=K)
    result = check_drift(known_pose_calibration, o, i, T)
    assert result.verdict is Verdict.DRIFT
    assert "focal" in result.drifted
    assert "the focal length changed +0.3" in result.message
    assert "camera moved" not in result.message  # a refocus is not mistaken for a move


def test_eye_in_hand_moved_mount_is_caught():
    o, i, T = eye_in_hand(np.random.default_rng(5), 30)
    deployed = DeployedCalibration.from_result(
        calibrate_known_poses(o, i, T, IMAGE_SIZE, camera_on_tracked=True, T_world_target=T_WORLD_TARGET)
    )
    assert deployed.mode == "camera_on_tracked"
    o, i, T = eye_in_hand(np.random.default_rng(6), 15)
    assert check_drift(deployed, o, i, T).verdict is Verdict.CONSISTENT
    o, i, T = eye_in_hand(np.random.default_rng(7), 15, T_camera_tracked=moved(T_CAMERA_TRACKED, dx_m=0.002))
    result = check_drift(deployed, o, i, T)
    assert result.verdict is Verdict.DRIFT
    assert "the camera moved" in result.message


def test_planar_check_of_intrinsics(planar_calibration):
    o, i, _ = eye_to_hand(np.random.default_rng(8), 15)
    result = check_drift(planar_calibration, o, i)
    assert result.verdict is Verdict.CONSISTENT, result.message
    assert {t.group for t in result.tests} == {"residuals", "focal", "principal_point", "distortion"}
    # residual degrees of freedom: 2N minus 6 per view (the board poses are nuisance)
    assert result.test("residuals").dof == 2 * 54 * 15 - 6 * 15
    K = K_TRUE.copy()
    K[:2, :2] *= 1.02  # refocused: +2 % focal length (the focal's std here is ~0.5 %)
    o, i, _ = eye_to_hand(np.random.default_rng(9), 15, K=K)
    result = check_drift(planar_calibration, o, i)
    assert result.verdict is Verdict.DRIFT
    assert "the focal length changed +" in result.message
    focal = result.test("focal")
    assert abs(focal.magnitude - 2.0) < 3 * max(focal.std)


def test_known_pose_calibration_checked_in_planar_mode_ignores_a_move(known_pose_calibration):
    o, i, T = eye_to_hand(np.random.default_rng(10), 15, T_camera_world=moved(T_CAMERA_WORLD, dx_m=0.01))
    assert check_drift(known_pose_calibration, o, i, T).verdict is Verdict.DRIFT
    result = check_drift(known_pose_calibration, o, i, mode="planar")
    assert result.mode == "planar"
    assert result.verdict is Verdict.CONSISTENT  # the intrinsics did not change


def test_cannot_tell_without_enough_views(known_pose_calibration):
    result = check_drift(known_pose_calibration, [], [], [])
    assert result.verdict is Verdict.CANNOT_TELL and result.reason is CannotTell.NO_VIEWS
    assert "show the target" in result.message
    o, i, T = eye_to_hand(np.random.default_rng(11), 2)
    result = check_drift(known_pose_calibration, o, i, T, min_views=4)
    assert result.reason is CannotTell.TOO_FEW_VIEWS
    assert "2 views" in result.message and "at least 4" in result.message


def test_bad_input_is_refused_with_a_typed_error(known_pose_calibration, planar_calibration):
    o, i, T = eye_to_hand(np.random.default_rng(12), 5)
    with pytest.raises(InvalidInputError, match="T_world_tracked"):
        check_drift(known_pose_calibration, o, i)
    with pytest.raises(InvalidInputError, match="image_points"):
        check_drift(known_pose_calibration, o, i[:4], T)
    with pytest.raises(InvalidInputError, match="alpha"):
        check_drift(known_pose_calibration, o, i, T, alpha=1.5)
    with pytest.raises(InvalidInputError, match="planar"):
        check_drift(planar_calibration, o, i, T, mode="known_poses")


def test_result_serialises_with_every_figure(known_pose_calibration):
    o, i, T = eye_to_hand(np.random.default_rng(13), 10)
    result = check_drift(known_pose_calibration, o, i, T)
    doc = json.loads(json.dumps(result.to_dict()))
    assert doc["verdict"] == result.verdict.value
    assert doc["alpha"] == 0.01 and doc["correction"] == "holm"
    assert len(doc["tests"]) == len(result.tests)
    for test in doc["tests"]:
        assert 0.0 <= test["p_value"] <= test["p_adjusted"] <= 1.0
    assert doc["estimate"]["T_camera_world"] is not None
    with pytest.raises(AttributeError):
        result.verdict = Verdict.DRIFT  # frozen


def test_deployed_calibration_from_report_equals_from_result():
    o, i, T = eye_to_hand(np.random.default_rng(14), 25)
    result = calibrate_known_poses(o, i, T, IMAGE_SIZE)
    report = json.loads(json.dumps(result.to_dict()))
    a, b = DeployedCalibration.from_result(result), DeployedCalibration.from_report(report)
    assert a.parameter_names == b.parameter_names
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-12)
    np.testing.assert_allclose(a.T_camera_world, b.T_camera_world, rtol=1e-12)
    assert (a.sigma_px, a.degrees_of_freedom, a.mode) == (b.sigma_px, b.degrees_of_freedom, b.mode)
    o, i, T = eye_to_hand(np.random.default_rng(15), 10)
    assert check_drift(a, o, i, T).to_dict() == check_drift(b, o, i, T).to_dict()


def test_report_of_another_camera_or_without_noise_is_refused():
    from camcal_ros.core.camera_yaml import CameraCalibration

    o, i, T = eye_to_hand(np.random.default_rng(16), 20)
    result = calibrate_known_poses(o, i, T, IMAGE_SIZE)
    report = json.loads(json.dumps(result.to_dict()))
    other = CameraCalibration.from_intrinsics(
        result.intrinsics.__class__(700.0, 700.0, 320.0, 240.0), result.distortion, IMAGE_SIZE
    )
    with pytest.raises(FileFormatError, match="does not belong"):
        DeployedCalibration.from_report(report, other)
    del report["sigma_px"]
    with pytest.raises(FileFormatError, match="sigma_px"):
        DeployedCalibration.from_report(report)


def test_session_views_are_checked_as_the_node_would(known_pose_calibration):
    from camcal_ros.core.drift_check import check_views
    from camcal_ros.core.observations import View

    o, i, T = eye_to_hand(np.random.default_rng(17), 12, T_camera_world=moved(T_CAMERA_WORLD, dx_m=0.003))
    ids = np.arange(len(OBJ))
    views = [View(a, b, ids, IMAGE_SIZE, k, t) for k, (a, b, t) in enumerate(zip(o, i, T))]
    views.append(View(o[0], i[0], ids, (1280, 960), 99, T[0]))  # another image size: left out
    views.append(View(o[1], i[1], ids, IMAGE_SIZE, 100, None))  # no tracked pose: left out
    result = check_views(known_pose_calibration, views)
    assert result.n_views == 12
    assert any("2 of 14 views left out" in n for n in result.notes)
    assert result.verdict is Verdict.DRIFT and result.level == "ERROR"
    kv = result.key_values()
    assert kv["verdict"] == "drift" and kv["position.drifted"] == "true"
    assert float(kv["position.magnitude"]) == pytest.approx(3.0, abs=1.0)
    assert all(isinstance(v, str) for v in kv.values())
    assert check_views(known_pose_calibration, views[:2]).level == "WARN"  # too few: cannot tell


def test_views_that_cannot_determine_the_parameters_cannot_tell(planar_calibration):
    from calibration_scenes import project

    rng = np.random.default_rng(18)
    T = random_poses(rng, 1, OBJ)[0]
    # four views of the board at one pose: the residuals can be scored, the intrinsics not re-estimated
    o = [OBJ.copy() for _ in range(4)]
    i = [project(OBJ, T, K_TRUE, D_TRUE) + rng.normal(0, 0.3, (54, 2)) for _ in o]
    result = check_drift(planar_calibration, o, i)
    assert result.verdict is Verdict.CANNOT_TELL and result.reason is CannotTell.NOT_DETERMINED
    assert [t.group for t in result.tests] == ["residuals"]
    assert "do not determine the parameters" in result.message and result.notes
