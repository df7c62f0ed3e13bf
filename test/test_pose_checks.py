"""Checking robot poses against the images: each convention mistake is named, bad poses found, scale measured.

One set of rendered views (a 9x6 board, 640x480, blur and image noise; detected
with ``core.detect``; intrinsics from a planar calibration of the same views,
as the node would have them; per-view PnP) serves both mounts: the images only
depend on ``T_camera_target``, and the robot poses that produce them follow
from the mount (eye-to-hand ``X_i = A^-1 C_i B^-1``, eye-in-hand
``X_i = B C_i^-1 A``). Robot poses get 0.2 mm / 0.02° of noise, a real arm's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from camcal_ros.core.pose_checks import (
    PoseCheckCode,
    apply_convention,
    camera_poses_from_views,
    check_poses,
)
from camcal_ros.core.transforms import (
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    quaternion_to_matrix,
    rodrigues_to_matrix,
)

SQUARE = 0.025
#: Eye-to-hand: the board on the flange, 40 mm out and turned 15°.
T_TRACKED_TARGET = make_transform(rodrigues_to_matrix([0.0, 0.0, math.radians(15)]), [0.01, -0.02, 0.04])
#: Eye-in-hand: the camera on the flange, and the board fixed in the world.
T_CAMERA_TRACKED = make_transform(rodrigues_to_matrix([0.1, -0.2, 0.3]), [0.03, -0.06, -0.08])
T_WORLD_TARGET = make_transform(rodrigues_to_matrix([0.0, math.pi / 2, 0.0]), [0.9, -0.1, 0.3])


@pytest.fixture(scope="module")
def views():
    """(true T_camera_target (V, 4, 4), PnP T_camera_target (V, 4, 4), detections, board, intrinsics guess)."""
    from camcal_ros.core.calibrate import calibrate_planar
    from camcal_ros.core.detection import detect
    from camcal_ros.core.targets import Chessboard
    from camcal_ros.sim.render import clutter_background, render_target
    from camcal_ros.sim.scene import Scene, default_intrinsics, distortion_for
    from camcal_ros.sim.trajectory import plan_views

    rng = np.random.default_rng(7)
    board = Chessboard(cols=9, rows=6, square_size_m=SQUARE)
    scene = Scene(board, default_intrinsics((640, 480)), distortion_for("plumb_bob"), (640, 480))
    background = clutter_background(scene.image_size, rng)
    truth, detections = [], []
    for key in plan_views(scene, 16, rng, max_tilt_deg=40, out_of_view_every=0):
        image = render_target(
            board,
            scene.intrinsics,
            scene.distortion,
            key.T_camera_target,
            scene.image_size,
            blur_sigma_px=0.8,
            noise_sigma=1.5,
            background=background,
            rng=rng,
        )
        found = detect(image, board)
        if found is not None:
            truth.append(key.T_camera_target)
            detections.append(found)
    assert len(detections) >= 14
    result = calibrate_planar(
        [d.object_points for d in detections],
        [d.image_points for d in detections],
        image_size=scene.image_size,
        model="plumb_bob",
        fix=("k3",),
    )
    C = camera_poses_from_views(
        [d.object_points for d in detections],
        [d.image_points for d in detections],
        result.intrinsics,
        result.distortion,
    )
    return np.array(truth), C, detections, board, result


def _robot_poses(C_true: np.ndarray, mount: str, seed: int = 1, noise_mm: float = 0.2, noise_deg: float = 0.02):
    """The arm's T_world_tracked that gives these board views, with (by default) 0.2 mm / 0.02° noise."""
    rng = np.random.default_rng(seed)
    if mount == "static":
        T_world_camera = make_transform(rodrigues_to_matrix([-2.0, 0.1, 0.2]), [0.2, -0.3, 1.0])
        X = [T_world_camera @ C @ invert_transform(T_TRACKED_TARGET) for C in C_true]
    else:
        X = [T_WORLD_TARGET @ invert_transform(C) @ T_CAMERA_TRACKED for C in C_true]
    noisy = []
    for T in X:
        R = T[:3, :3] @ rodrigues_to_matrix(rng.normal(scale=math.radians(noise_deg), size=3))
        noisy.append(make_transform(R, T[:3, 3] + rng.normal(scale=1e-3 * noise_mm, size=3)))
    return np.array(noisy)


def _configured_offset(mount: str):
    return T_TRACKED_TARGET if mount == "static" else None


@pytest.mark.parametrize("mount", ["static", "tracked"])
def test_correct_poses_pass(views, mount):
    C_true, C, _, _, _ = views
    report = check_poses(
        _robot_poses(C_true, mount),
        C,
        camera_mount=mount,
        square_size_m=SQUARE,
        T_target_offset=_configured_offset(mount),
    )
    assert report.ok, [f.message for f in report.findings]
    assert report.fixes == ()
    # the board's scale from the metric poses: within 0.5 % and its 1-sigma is honest (within 4 sigma)
    assert abs(report.square_size_m - SQUARE) < 0.005 * SQUARE
    assert abs(report.square_size_m - SQUARE) < 4 * report.square_size_std_m


def _w_first(X: np.ndarray) -> np.ndarray:
    """Poses whose quaternion was written w x y z and read as x y z w."""
    out = X.copy()
    q = matrix_to_quaternion(X[:, :3, :3])  # true (x, y, z, w)
    written = np.concatenate([q[:, 3:], q[:, :3]], axis=1)  # w x y z
    out[:, :3, :3] = quaternion_to_matrix(written)  # read as x y z w
    return out


def _mm(X: np.ndarray) -> np.ndarray:
    out = X.copy()
    out[:, :3, 3] *= 1000.0
    return out


@pytest.mark.parametrize("mount", ["static", "tracked"])
@pytest.mark.parametrize(
    "mistake, fixes, words",
    [
        (lambda X: np.array([invert_transform(T) for T in X]), ("invert",), "invert them"),
        (_w_first, ("w_first",), "w x y z read as x y z w"),
        (_mm, ("millimetres",), "millimetres"),
        (lambda X: _w_first(_mm(X)), ("w_first", "millimetres"), "millimetres"),
    ],
    ids=["inverted", "w_first", "millimetres", "w_first+millimetres"],
)
def test_each_convention_mistake_is_named_with_its_fix(views, mount, mistake, fixes, words):
    C_true, C, _, _, _ = views
    X = mistake(_robot_poses(C_true, mount))
    report = check_poses(X, C, camera_mount=mount, square_size_m=SQUARE, T_target_offset=_configured_offset(mount))
    finding = report.finding(PoseCheckCode.CONVENTION)
    assert finding is not None, report.disagreement
    assert set(finding.fixes) == set(fixes) and set(report.fixes) == set(fixes)
    assert words in finding.message
    # under the fix everything else is as for correct poses
    assert report.codes() == (PoseCheckCode.CONVENTION,), [f.message for f in report.findings]
    np.testing.assert_allclose(
        apply_convention(X, report.fixes)[:, :3, 3], _robot_poses(C_true, mount)[:, :3, 3], atol=1e-9
    )


@pytest.mark.parametrize("mount", ["static", "tracked"])
def test_a_worn_arm_passes_as_given_and_its_mistakes_are_still_named(views, mount):
    """2 mm / 0.3° of arm noise, ten times a good arm's: the noise floors adapt to the best fit."""
    C_true, C, _, _, _ = views
    X = _robot_poses(C_true, mount, seed=5, noise_mm=2.0, noise_deg=0.3)
    offset = {"T_target_offset": _configured_offset(mount), "square_size_m": SQUARE}
    assert PoseCheckCode.CONVENTION not in check_poses(X, C, camera_mount=mount, **offset).codes()
    for mistake, fixes in (
        (lambda X: np.array([invert_transform(T) for T in X]), ("invert",)),
        (_w_first, ("w_first",)),
        (_mm, ("millimetres",)),
    ):
        assert check_poses(mistake(X), C, camera_mount=mount, **offset).fixes == fixes


@pytest.mark.parametrize("mount", ["static", "tracked"])
def test_a_swapped_mount_is_named_with_both_fixes(views, mount):
    C_true, C, _, _, _ = views
    other = "tracked" if mount == "static" else "static"
    report = check_poses(
        _robot_poses(C_true, mount), C, camera_mount=other, square_size_m=SQUARE, estimate_target_offset=True
    )
    finding = report.finding(PoseCheckCode.CONVENTION)
    assert finding is not None and finding.fixes == ("invert",)
    assert f"camera_mount: {mount}" in finding.message and "invert them" in finding.message


def test_a_missing_target_offset_is_reported(views):
    C_true, C, _, _, _ = views
    report = check_poses(_robot_poses(C_true, "static"), C, camera_mount="static", square_size_m=SQUARE)
    finding = report.finding(PoseCheckCode.TARGET_OFFSET_MISSING)
    assert finding is not None and "estimate_target_offset: true" in finding.message
    assert report.codes() == (PoseCheckCode.TARGET_OFFSET_MISSING,)
    np.testing.assert_allclose(report.T_offset[:3, 3], T_TRACKED_TARGET[:3, 3], atol=2e-3)
    assert check_poses(_robot_poses(C_true, "static"), C, square_size_m=SQUARE, estimate_target_offset=True).ok


@pytest.mark.parametrize("mount", ["static", "tracked"])
@pytest.mark.parametrize("error", [0.03, -0.03])
def test_a_square_size_3_percent_off_is_reported(views, mount, error):
    """The board printed 3 % off: PnP with the configured size scales every camera translation."""
    C_true, C, detections, _, intrinsics = views
    configured = SQUARE * (1 + error)
    C_configured = camera_poses_from_views(
        [d.object_points * (1 + error) for d in detections],
        [d.image_points for d in detections],
        intrinsics.intrinsics,
        intrinsics.distortion,
    )
    report = check_poses(
        _robot_poses(C_true, mount),
        C_configured,
        camera_mount=mount,
        square_size_m=configured,
        T_target_offset=_configured_offset(mount),
    )
    assert report.codes() == (PoseCheckCode.SQUARE_SIZE_MISMATCH,), [f.message for f in report.findings]
    assert abs(report.square_size_m - SQUARE) < 0.005 * SQUARE
    assert f"not the configured {1e3 * configured:.2f} mm" in report.findings[0].message


@pytest.mark.parametrize("mount", ["static", "tracked"])
def test_single_bad_poses_are_named(views, mount):
    """Two views 1.5-2° off (the real wrist set's pair), the others at a real arm's noise."""
    C_true, C, _, _, _ = views
    X = _robot_poses(C_true, mount)
    for view, degrees in ((3, 1.5), (9, 2.0)):
        axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
        X[view, :3, :3] = X[view, :3, :3] @ rodrigues_to_matrix(axis * math.radians(degrees))
    report = check_poses(X, C, camera_mount=mount, square_size_m=SQUARE, T_target_offset=_configured_offset(mount))
    finding = report.finding(PoseCheckCode.BAD_POSES)
    assert finding is not None and finding.views == (3, 9), report.per_view_angle_deg
    assert report.codes() == (PoseCheckCode.BAD_POSES,), [f.message for f in report.findings]
    assert "views 3 (" in finding.message and "drop them" in finding.message


def test_poses_of_another_run_are_inconsistent_not_a_convention(views):
    C_true, C, _, _, _ = views
    X = _robot_poses(C_true, "static")
    shuffled = X[np.random.default_rng(3).permutation(len(X))]
    report = check_poses(shuffled, C, square_size_m=SQUARE, T_target_offset=T_TRACKED_TARGET)
    assert report.codes() == (PoseCheckCode.INCONSISTENT,)
    assert "no usual convention mistake" in report.findings[0].message


def test_too_few_views_and_no_rotation_are_reported_not_raised(views):
    C_true, C, _, _, _ = views
    X = _robot_poses(C_true, "static")
    assert check_poses(X[:2], C[:2]).codes() == (PoseCheckCode.TOO_FEW_VIEWS,)
    translated = np.repeat(np.eye(4)[None], 5, axis=0)
    translated[:, :3, 3] = np.random.default_rng(0).normal(size=(5, 3))
    assert check_poses(translated, translated).codes() == (PoseCheckCode.TOO_LITTLE_ROTATION,)


def test_bad_arguments_raise_with_the_argument_named():
    from camcal_ros.core.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="shape"):
        check_poses(np.zeros((3, 4, 4)), np.zeros((4, 4, 4)))
    with pytest.raises(InvalidInputError, match="camera_mount"):
        check_poses(np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (3, 1, 1)), camera_mount="wrist")
    with pytest.raises(InvalidInputError, match="unknown convention fix"):
        apply_convention(np.tile(np.eye(4), (3, 1, 1)), ["degrees"])


@pytest.mark.parametrize("mount", ["static", "tracked"])
def test_a_good_arm_never_has_bad_poses_named(views, mount):
    """Ten noise draws at a good arm's 0.2 mm / 0.02°: no finding at all (no false alarms)."""
    C_true, C, _, _, _ = views
    for seed in range(10):
        X = _robot_poses(C_true, mount, seed=100 + seed)
        report = check_poses(X, C, camera_mount=mount, square_size_m=SQUARE, T_target_offset=_configured_offset(mount))
        assert report.ok, (seed, [f.message for f in report.findings])


@pytest.mark.parametrize("mount", ["static", "tracked"])
def test_conventions_are_named_before_any_calibration(views, mount):
    """PnP with an uncalibrated driver's camera_info (fx = 0.8 width, 15 % low; no distortion) still tells the
    mistakes apart; offset and scale need calibrated intrinsics and are not judged (intrinsics_trusted=False)."""
    from camcal_ros.core.intrinsics import Distortion, Intrinsics

    C_true, _, detections, _, _ = views
    nominal = Intrinsics(fx=512.0, fy=512.0, cx=319.5, cy=239.5)
    C = camera_poses_from_views(
        [d.object_points for d in detections], [d.image_points for d in detections], nominal, Distortion("none")
    )
    X = _robot_poses(C_true, mount)
    options = {"camera_mount": mount, "square_size_m": SQUARE, "intrinsics_trusted": False}
    assert check_poses(X, C, **options).ok
    for mistake, fixes in (
        (lambda X: np.array([invert_transform(T) for T in X]), ("invert",)),
        (_w_first, ("w_first",)),
        (_mm, ("millimetres",)),
    ):
        report = check_poses(mistake(X), C, **options)
        assert report.fixes == fixes and report.codes() == (PoseCheckCode.CONVENTION,)


def test_from_detections_with_a_planar_calibration_of_the_same_views(views):
    """The entry point the node and the CLI call: detections in, diagnosis out (planar intrinsics, BA poses)."""
    from camcal_ros.core.pose_checks import check_poses_against_views

    C_true, _, detections, _, _ = views
    X = _robot_poses(C_true, "tracked")
    inverted = np.array([invert_transform(T) for T in X])
    args = ([d.object_points for d in detections], [d.image_points for d in detections], (640, 480))
    assert check_poses_against_views(X, *args, camera_mount="tracked", square_size_m=SQUARE).ok
    report = check_poses_against_views(inverted, *args, camera_mount="tracked", square_size_m=SQUARE)
    assert report.fixes == ("invert",) and "camera_mount: static" in report.findings[0].message
