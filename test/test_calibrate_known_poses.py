"""calibrate_known_poses: tracked targets (eye-to-hand) and tracked cameras (eye-in-hand).

Scenes: a 9x6 board (30 mm squares) at 0.4-1.2 m, tilted up to 40 degrees, seen
by the webcam of calibration_scenes with 0.3 px noise; the tracked poses are
exact unless a test corrupts them. Truth checks use 4 reported standard
deviations (false-failure probability < 1e-4 per parameter).
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from scipy.spatial.transform import Rotation

from camcal_ros.core import (
    ConfigurationError,
    DegenerateGeometryError,
    InvalidInputError,
    calibrate_known_poses,
    calibrate_planar,
    make_transform,
)
from camcal_ros.core import invert_transform as inv
from camcal_ros.core.hand_eye import robust_average_pose, solve_robot_world_hand_eye
from camcal_ros.core.transforms import rodrigues_to_matrix

T_CAMERA_WORLD = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [0.1, -0.05, 0.3])
T_TRACKED_TARGET = make_transform(Rotation.from_rotvec([0.3, 0.1, -0.2]).as_matrix(), [0.02, -0.03, 0.05])
POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
#: Tracked poses taken as exact (the default estimates their noise, "auto").
EXACT = dict(pose_sigma_m=None, pose_sigma_rad=None)


def tracked_scene(rng, n_views, noise_px=0.3, obj=None, **kwargs):
    """Eye-to-hand: T_camera_target_i = T_camera_world T_world_tracked_i T_tracked_target."""
    obj = chessboard() if obj is None else obj
    poses = random_poses(rng, n_views, obj, **kwargs)
    T_world_tracked = [inv(T_CAMERA_WORLD) @ T @ inv(T_TRACKED_TARGET) for T in poses]
    O, I = observe(rng, obj, poses, noise_px=noise_px)
    return O, I, T_world_tracked, poses


def perturbation(T_est, T_true):
    """Left perturbation (rotation vector, translation) taking T_true to T_est."""
    w = Rotation.from_matrix(T_est[:3, :3] @ T_true[:3, :3].T).as_rotvec()
    return np.r_[w, T_est[:3, 3] - T_true[:3, 3]]


def assert_transform_within(result, name, T_true, k=4.0):
    error = perturbation(getattr(result, name), T_true)
    std = np.array([result.std[f"{name}.{c}"] for c in POSE_NAMES])
    assert np.all(np.abs(error) < k * std), (name, error / std)


def assert_camera_within(result, k=4.0):
    values = dict(zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()))
    for name, true in zip(("fx", "fy", "cx", "cy"), (800.0, 795.0, 330.0, 245.0)):
        assert abs(values[name] - true) < k * result.std[name], name


@pytest.fixture(scope="module")
def scene():
    return tracked_scene(np.random.default_rng(30), 15)


def test_recovers_camera_and_pose(scene):
    O, I, X, poses = scene
    result = calibrate_known_poses(O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, **EXACT)
    assert result.success and result.mode == "known_poses"
    assert_camera_within(result)
    assert_transform_within(result, "T_camera_world", T_CAMERA_WORLD)
    np.testing.assert_array_equal(result.T_tracked_target, T_TRACKED_TARGET)
    assert result.parameter_names[-6:] == tuple(f"T_camera_world.{c}" for c in POSE_NAMES)
    assert result.pose_std == {}  # no per-view unknowns
    assert result.n_parameters == 8 + 6
    for T_est, T_true in zip(result.T_camera_target, poses):
        np.testing.assert_allclose(T_est, T_true, atol=5e-3)
    report = json.loads(json.dumps(result.to_dict()))
    np.testing.assert_allclose(report["T_camera_world"], result.T_camera_world)
    assert report["mode"] == "known_poses" and report["T_camera_tracked"] is None


def test_known_poses_determine_the_focal_length_far_better():
    """CRLB: with the poses known, the 6V pose unknowns that trade off against
    focal length and distance are gone; for this geometry the reported fx std
    drops ~12x. Over 20 independent scenes the RMS fx error ratio has a sampling
    spread of ~25 % (20 samples each), so a true ratio near 10 stays far above 3."""
    rng = np.random.default_rng(31)
    errors_known, errors_planar, std_ratio = [], [], []
    for _ in range(20):
        O, I, X, _ = tracked_scene(rng, 10)
        known = calibrate_known_poses(O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET)
        planar = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
        errors_known.append(known.intrinsics.fx - 800.0)
        errors_planar.append(planar.intrinsics.fx - 800.0)
        std_ratio.append(planar.std["fx"] / known.std["fx"])
    rms = lambda e: math.sqrt(np.mean(np.square(e)))  # noqa: E731
    assert rms(errors_planar) / rms(errors_known) > 3.0
    assert np.median(std_ratio) > 5.0


def test_target_offset_is_estimated(scene):
    O, I, X, _ = scene
    result = calibrate_known_poses(O, I, X, IMAGE_SIZE, fix="k3", estimate_target_offset=True)
    assert result.success
    assert_camera_within(result)
    assert_transform_within(result, "T_camera_world", T_CAMERA_WORLD)
    assert_transform_within(result, "T_tracked_target", T_TRACKED_TARGET)
    assert np.linalg.norm(result.T_tracked_target[:3, 3] - T_TRACKED_TARGET[:3, 3]) < 2e-3


def test_linear_robot_world_hand_eye_is_exact_without_noise():
    rng = np.random.default_rng(32)
    obj = chessboard()
    poses = random_poses(rng, 6, obj)
    X = [inv(T_CAMERA_WORLD) @ T @ inv(T_TRACKED_TARGET) for T in poses]
    C = np.array(poses)
    X = np.array(X)
    R_A, t_A, R_B, t_B = solve_robot_world_hand_eye(C[:, :3, :3], C[:, :3, 3], X[:, :3, :3], X[:, :3, 3])
    np.testing.assert_allclose(make_transform(R_A, t_A), T_CAMERA_WORLD, atol=1e-9)
    np.testing.assert_allclose(make_transform(R_B, t_B), T_TRACKED_TARGET, atol=1e-9)
    # OpenCV's solver of the same problem (A X = Z B with A = C_i, X = B^-1, Z = A, B = X_i)
    R_base2world, t_base2world, R_gripper2cam, t_gripper2cam = cv2.calibrateRobotWorldHandEye(
        list(C[:, :3, :3]),
        [t.reshape(3, 1) for t in C[:, :3, 3]],
        list(X[:, :3, :3]),
        [t.reshape(3, 1) for t in X[:, :3, 3]],
    )
    np.testing.assert_allclose(R_gripper2cam, R_A, atol=1e-6)
    np.testing.assert_allclose(make_transform(R_base2world, t_base2world.ravel()), inv(T_TRACKED_TARGET), atol=1e-6)


def test_camera_on_the_tracked_frame():
    """Eye-in-hand: p_camera = T_camera_tracked inv(T_world_tracked_i) T_world_target p."""
    rng = np.random.default_rng(33)
    obj = chessboard()
    T_camera_tracked, T_world_target = T_TRACKED_TARGET, T_CAMERA_WORLD
    poses = random_poses(rng, 15, obj)
    T_world_tracked = [T_world_target @ inv(T) @ T_camera_tracked for T in poses]
    O, I = observe(rng, obj, poses)
    result = calibrate_known_poses(
        O, I, T_world_tracked, IMAGE_SIZE, fix="k3", camera_on_tracked=True, estimate_target_offset=True
    )
    assert result.mode == "camera_on_tracked" and result.T_camera_world is None
    assert_camera_within(result)
    assert_transform_within(result, "T_camera_tracked", T_camera_tracked)
    assert_transform_within(result, "T_world_target", T_world_target)
    known = calibrate_known_poses(
        O, I, T_world_tracked, IMAGE_SIZE, fix="k3", camera_on_tracked=True, T_world_target=T_world_target
    )
    assert_transform_within(known, "T_camera_tracked", T_camera_tracked)
    with pytest.raises(ConfigurationError, match="T_world_target"):
        calibrate_known_poses(O, I, T_world_tracked, IMAGE_SIZE, T_world_target=T_world_target)


def test_untrusted_poses_are_averaged_robustly(scene):
    O, I, X, _ = scene
    X = [T.copy() for T in X]
    X[5][:3, 3] += [0.05, -0.02, 0.03]  # one tracker glitch of 6 cm
    result = calibrate_known_poses(O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, trust_poses=False)
    assert "robust average" in result.message and result.mode == "known_poses"
    error = perturbation(result.T_camera_world, T_CAMERA_WORLD)
    # the per-view estimates scatter by ~0.3 deg and a few mm; the glitch is ignored
    assert np.linalg.norm(error[:3]) < math.radians(0.5)
    assert np.linalg.norm(error[3:]) < 0.01
    assert result.pose_std["T_camera_world_spread_translation_max_m"] > 0.04


def test_few_points_per_view_suffice_with_known_poses():
    # no per-view unknowns: even 3 corners per view (no pose could be computed
    # from them) contribute; 40 views x 3 random corners
    rng = np.random.default_rng(34)
    O, I, X, _ = tracked_scene(rng, 40)
    picks = [rng.choice(54, 3, replace=False) for _ in O]
    result = calibrate_known_poses(
        [o[p] for o, p in zip(O, picks)],
        [i[p] for i, p in zip(I, picks)],
        X,
        IMAGE_SIZE,
        fix="k3",
        T_tracked_target=T_TRACKED_TARGET,
    )
    assert result.n_points == 120 and len(result.views_used) == 40
    assert_camera_within(result)


def test_board_warp_with_known_poses():
    rng = np.random.default_rng(35)
    obj = chessboard()
    x = 2 * (obj[:, 0] - obj[:, 0].min()) / np.ptp(obj[:, 0]) - 1
    y = 2 * (obj[:, 1] - obj[:, 1].min()) / np.ptp(obj[:, 1]) - 1
    warped = obj.copy()
    warped[:, 2] = 0.003 * (1 - x**2) - 0.002 * (1 - y**2)
    poses = random_poses(rng, 15, obj)
    X = [inv(T_CAMERA_WORLD) @ T @ inv(T_TRACKED_TARGET) for T in poses]
    O, I = observe(rng, obj, poses, obj_true=warped)
    result = calibrate_known_poses(
        O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, estimate_board_warp=True
    )
    std = np.array([result.std["warp_x"], result.std["warp_y"]])
    assert np.all(np.abs(result.board_warp - [0.003, -0.002]) < 4 * std)
    assert_camera_within(result)


def test_outlier_corner_with_known_poses(scene):
    O, I, X, _ = scene
    I = [i.copy() for i in I]
    I[7][40] += [-9.0, 6.0]
    result = calibrate_known_poses(
        O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, outlier_threshold_px=2.0
    )
    assert [(v, n) for v, n, _ in result.outliers] == [(7, 40)]


def test_degenerate_pose_sets():
    rng = np.random.default_rng(36)
    obj = chessboard()
    pose = random_poses(rng, 1, obj)[0]
    X = [inv(T_CAMERA_WORLD) @ pose @ inv(T_TRACKED_TARGET)] * 5  # never moved
    O, I = observe(rng, obj, [pose] * 5)
    with pytest.raises(DegenerateGeometryError, match="coplanar"):
        calibrate_known_poses(O, I, X, IMAGE_SIZE, T_tracked_target=T_TRACKED_TARGET)
    # pure translation of the tracked frame: the target offset is not observable
    shifted = []
    for d in ([0, 0, 0], [0.1, 0, 0.1], [0, 0.05, 0.3], [-0.05, 0.02, 0.2], [0.03, -0.04, 0.4]):
        T = pose.copy()
        T[:3, 3] += d
        shifted.append(T)
    X = [inv(T_CAMERA_WORLD) @ T @ inv(T_TRACKED_TARGET) for T in shifted]
    O, I = observe(rng, obj, shifted)
    with pytest.raises(DegenerateGeometryError, match="rotate the tracked frame"):
        calibrate_known_poses(O, I, X, IMAGE_SIZE, fix="principal_point", estimate_target_offset=True)


def test_pose_input_errors(scene):
    O, I, X, _ = scene
    with pytest.raises(InvalidInputError, match="14 poses but there are 15 views"):
        calibrate_known_poses(O, I, X[:-1], IMAGE_SIZE)
    bad = [T.copy() for T in X]
    bad[3][:3, :3] *= 1.1
    with pytest.raises(InvalidInputError, match=r"T_world_tracked\[3\] is not a rigid transform"):
        calibrate_known_poses(O, I, bad, IMAGE_SIZE)
    bad = [T.copy() for T in X]
    bad[2][0, 3] = np.inf
    with pytest.raises(InvalidInputError, match=r"T_world_tracked\[2\]"):
        calibrate_known_poses(O, I, bad, IMAGE_SIZE)


def test_robust_average_pose_ignores_a_minority():
    rng = np.random.default_rng(37)
    R = Rotation.from_rotvec(rng.normal(0, 0.002, (9, 3))).as_matrix() @ T_CAMERA_WORLD[:3, :3]
    t = T_CAMERA_WORLD[:3, 3] + rng.normal(0, 0.001, (9, 3))
    R[0] = Rotation.from_rotvec([0.5, 0, 0]).as_matrix() @ R[0]
    t[1] += [0.2, 0.0, 0.0]
    R_mean, t_mean, spread = robust_average_pose(R, t)
    assert np.linalg.norm(perturbation(make_transform(R_mean, t_mean), T_CAMERA_WORLD)[:3]) < 0.003
    assert np.linalg.norm(t_mean - T_CAMERA_WORLD[:3, 3]) < 0.002
    assert spread["rotation_max_rad"] > 0.4


# --------------------------------------------------------------------------- noisy tracked poses


def perturbed(rng, T_world_tracked, sigma_m, sigma_rad):
    """Measured poses: each true ``T_world_tracked`` with a random rotation about its own
    origin and a shift of that origin (world frame), as the pose-noise model has them."""
    errors = np.column_stack(
        [rng.normal(0.0, sigma_rad, (len(T_world_tracked), 3)), rng.normal(0.0, sigma_m, (len(T_world_tracked), 3))]
    )
    measured = [
        make_transform(Rotation.from_rotvec(e[:3]).as_matrix() @ T[:3, :3], T[:3, 3] + e[3:])
        for T, e in zip(T_world_tracked, errors)
    ]
    return measured


@pytest.mark.parametrize("camera_on_tracked", [False, True])
def test_pose_corrections_move_the_tracked_poses_towards_the_truth(camera_on_tracked):
    """Sharp images (0.05 px) of poses measured with 1 mm / 0.1 deg of noise: the estimated
    correction, applied as documented (``[exp([w]x) R, t + tau]`` on the measured
    ``T_world_tracked``, in both geometries), brings the poses much closer to the truth
    (the images resolve most of each pose; only the part shared by all views stays with
    the prior), and the estimated noise is the simulated one to within 30 % (its
    scatter over scenes is about 10 %)."""
    rng = np.random.default_rng(38)
    obj = chessboard(9, 6, 0.025)
    A, B = T_CAMERA_WORLD, T_TRACKED_TARGET
    poses = random_poses(rng, 20, obj)
    if camera_on_tracked:  # A = T_camera_tracked, B = T_world_target
        truth = [B @ inv(T) @ A for T in poses]
        options = dict(camera_on_tracked=True, T_world_target=B)
        name = "T_camera_tracked"
    else:
        truth = [inv(A) @ T @ inv(B) for T in poses]
        options = dict(T_tracked_target=B)
        name = "T_camera_world"
    O, I = observe(rng, obj, poses, noise_px=0.05)
    measured = perturbed(rng, truth, 1e-3, math.radians(0.1))
    result = calibrate_known_poses(
        O, I, measured, IMAGE_SIZE, fix="k3", pose_sigma_m="auto", pose_sigma_rad="auto", **options
    )
    assert result.pose_noise == "auto" and result.pose_corrections.shape == (20, 6)
    assert result.pose_sigma_m == pytest.approx(1e-3, rel=0.3)
    assert result.pose_sigma_rad == pytest.approx(math.radians(0.1), rel=0.3)
    corrected = [
        make_transform(rodrigues_to_matrix(c[:3]) @ T[:3, :3], T[:3, 3] + c[3:])
        for T, c in zip(measured, result.pose_corrections)
    ]

    def rms_errors(Ts):
        t = [np.linalg.norm(T[:3, 3] - Tt[:3, 3]) for T, Tt in zip(Ts, truth)]
        w = [np.linalg.norm(Rotation.from_matrix(T[:3, :3] @ Tt[:3, :3].T).as_rotvec()) for T, Tt in zip(Ts, truth)]
        return np.sqrt(np.mean(np.square(t))), np.sqrt(np.mean(np.square(w)))

    before, after = rms_errors(measured), rms_errors(corrected)
    assert after[0] < 0.5 * before[0] and after[1] < 0.5 * before[1], (before, after)
    # T_camera_target is the chain through the corrected poses
    X = [inv(T) if camera_on_tracked else T for T in corrected]
    for T_ct, Xi in zip(result.T_camera_target, X):
        np.testing.assert_allclose(T_ct, getattr(result, name) @ Xi @ B, atol=1e-12)
    assert_camera_within(result)
    assert_transform_within(result, name, A)
    # exact poses on the same data: the pose errors leak into the camera
    exact = calibrate_known_poses(
        O, I, measured, IMAGE_SIZE, fix="k3", pose_sigma_m=None, pose_sigma_rad=None, **options
    )
    assert exact.pose_noise == "exact" and exact.rms_px > 3 * result.rms_px


def test_pose_noise_with_the_target_offset_estimated():
    rng = np.random.default_rng(39)
    O, I, X, _ = tracked_scene(rng, 20)
    X = perturbed(rng, X, 0.5e-3, math.radians(0.05))
    result = calibrate_known_poses(
        O, I, X, IMAGE_SIZE, fix="k3", estimate_target_offset=True, pose_sigma_m="auto", pose_sigma_rad="auto"
    )
    assert result.success and result.pose_noise == "auto"
    assert_camera_within(result)
    assert_transform_within(result, "T_camera_world", T_CAMERA_WORLD)
    assert_transform_within(result, "T_tracked_target", T_TRACKED_TARGET)
    assert "Tracked-pose noise modelled (auto)" in result.message
    report = json.loads(json.dumps(result.to_dict()))
    assert report["pose_noise"] == "auto" and report["pose_sigma_m"] == result.pose_sigma_m
    assert np.shape(report["pose_corrections"]) == (20, 6)
    assert report["variance_components"]["converged"] is True


def test_stated_pose_noise_is_held_and_one_part_may_be_exact():
    rng = np.random.default_rng(40)
    O, I, X, _ = tracked_scene(rng, 15)
    X = perturbed(rng, X, 0.5e-3, 0.0)
    stated = calibrate_known_poses(
        O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, pose_sigma_m=0.5e-3, pose_sigma_rad=0.0
    )
    assert stated.pose_noise == "fixed" and stated.pose_sigma_m == 0.5e-3
    # rotation held exact (up to the floor): its corrections vanish
    assert np.abs(stated.pose_corrections[:, :3]).max() < 1e-6
    assert np.abs(stated.pose_corrections[:, 3:]).max() > 1e-4
    assert_camera_within(stated)
    assert_transform_within(stated, "T_camera_world", T_CAMERA_WORLD)


@pytest.mark.parametrize("bad", ["fast", -1e-3, float("nan"), True, [0.001]])
def test_pose_noise_options_are_checked(scene, bad):
    O, I, X, _ = scene
    with pytest.raises(ConfigurationError, match="pose_sigma_m"):
        calibrate_known_poses(O, I, X, IMAGE_SIZE, pose_sigma_m=bad)


def test_default_estimates_the_pose_noise_and_costs_little_on_exact_poses(scene):
    """The library's default is the node's: pose noise "auto" (issue 13). On exact
    poses the estimate settles near 0, so the result is the exact-pose one: the
    camera within 4 sigma of the truth, and std within 1.5x of the exact-pose std
    (the integration over the poorly determined sigma widens it a little)."""
    O, I, X, _ = scene
    default = calibrate_known_poses(O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET)
    exact = calibrate_known_poses(O, I, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, **EXACT)
    assert default.pose_noise == "auto" and exact.pose_noise == "exact"
    assert default.success
    assert_camera_within(default)
    assert_transform_within(default, "T_camera_world", T_CAMERA_WORLD)
    for name in ("fx", "fy", "cx", "cy"):
        assert exact.std[name] <= default.std[name] * 1.001 and default.std[name] < 1.5 * exact.std[name], name
    assert default.pose_sigma_m < 1e-4 and default.pose_sigma_rad < math.radians(0.01)
