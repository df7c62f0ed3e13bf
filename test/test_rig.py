"""Joint rig calibration on synthetic rigs with ground truth (camcal_ros.sim.rig).

Corner noise is Gaussian, 0.2 px per coordinate, seeded. The tests check what a
user relies on: the relative poses come back within their reported sigma as
often as a Gaussian sigma promises, non-overlapping cameras are related through
the tracked poses, a known camera stays fixed, and bad input is refused with
a typed error.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from camcal_ros.core import detect
from camcal_ros.core.errors import (
    ConfigurationError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidInputError,
)
from camcal_ros.core.rig import calibrate_rig_known_poses, calibrate_rig_planar, rig_gate_failures
from camcal_ros.core.transforms import matrix_to_rodrigues, rodrigues_to_matrix
from camcal_ros.sim import rig as simrig

NOISE_PX = 0.2


def _z_scores(result, scene, k: int) -> np.ndarray:
    """Error of T_cam0_camk over its formal sigma: (rotation x y z, translation x y z)."""
    T, T_true = result.T_cam0_camk[k], scene.T_cam0_camk(k)
    rot = np.degrees(matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T))
    trans = 1e3 * (T[:3, 3] - T_true[:3, 3])
    std = result.relative_std[k]
    return np.concatenate([rot / np.array(std.rotation_deg), trans / np.array(std.translation_mm)])


def test_stereo_rig_recovers_truth_and_reports_every_camera():
    rng = np.random.default_rng(11)
    scene = simrig.stereo_rig()
    views = simrig.planar_observations(scene, 15, rng, noise_px=NOISE_PX)
    result = calibrate_rig_planar(views.object_points, views.image_points, (640, 480), camera_names=scene.names)
    assert result.success and result.camera_names == ("left", "right")
    # 4.5 sigma per component: a miss at this level is a bug, not noise (p ~ 1e-5 per component)
    assert np.all(np.abs(_z_scores(result, scene, 1)) < 4.5)
    assert abs(result.baseline_m() - 0.1) < 1e-3
    for cam, truth in zip(result.cameras, scene.cameras):
        assert abs(cam.intrinsics.fx - truth.intrinsics.fx) < 5 * cam.std["fx"]
        assert cam.rms_px == pytest.approx(NOISE_PX * math.sqrt(2), rel=0.15)
        assert len(cam.views_used) == 15
    assert result.sigma_px == pytest.approx(NOISE_PX, rel=0.15)
    # the cross-validated sigma sees the same noise as the formal one (jackknife, 15 groups: +-40 %)
    ratio = result.cross_validated_std[1].baseline_mm / result.relative_std[1].baseline_mm
    assert 0.4 < ratio < 2.5
    report = json.loads(json.dumps(result.to_dict()))
    assert report["transforms"][0]["name"] == "T_left_right"
    assert report["transforms"][0]["std"]["baseline_mm"] > 0
    assert set(report["cameras"]) == {"left", "right"}


def test_reported_sigma_covers_the_error_as_often_as_it_promises():
    """Monte Carlo over 20 seeded stereo rigs: |error| < 1 sigma for 68 % and
    < 2 sigma for 95 % of the 120 normalised components, if sigma is right.
    Bounds: binomial with n = 120 (components of one trial are correlated, so
    wider than 3 binomial sigmas): 1 sigma in [0.54, 0.82], 2 sigma >= 0.88."""
    scene = simrig.stereo_rig()
    z = []
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        views = simrig.planar_observations(scene, 10, rng, noise_px=NOISE_PX)
        result = calibrate_rig_planar(views.object_points, views.image_points, (640, 480), cross_validation_groups=0)
        z.append(_z_scores(result, scene, 1))
    z = np.abs(np.concatenate(z))
    assert 0.54 <= np.mean(z < 1.0) <= 0.82
    assert np.mean(z < 2.0) >= 0.88


@pytest.mark.parametrize("overlapping", [True, False])
def test_three_camera_rig_recovers_both_relative_poses(overlapping):
    """Not overlapping: the outer cameras never see a board together; the middle
    camera links them, and the planar rig still relates all three."""
    rng = np.random.default_rng(21)
    scene = simrig.three_camera_rig(overlapping)
    views = simrig.planar_observations(scene, 24, rng, noise_px=NOISE_PX, require_all=overlapping)
    if not overlapping:
        both = [o1 is not None and o2 is not None for o1, o2 in zip(views.object_points[1], views.object_points[2])]
        assert not any(both)
    result = calibrate_rig_planar(views.object_points, views.image_points, (640, 480), camera_names=scene.names)
    for k in (1, 2):
        assert np.all(np.abs(_z_scores(result, scene, k)) < 4.5)
    # the pair neither is camera 0: its own transform and sigma (cross-covariance included)
    assert [t.name for t in result.transforms] == ["T_mid_left", "T_mid_right", "T_left_right"]
    left_right = result.transform("left", "right")
    T_true = np.linalg.inv(scene.T_cam0_camk(1)) @ scene.T_cam0_camk(2)
    err_mm = 1e3 * (left_right.T_parent_child[:3, 3] - T_true[:3, 3])
    assert np.all(np.abs(err_mm) < 4.5 * np.array(left_right.std.translation_mm))
    np.testing.assert_allclose(left_right.T_parent_child, result.T_cama_camb("left", "right"), atol=1e-12)
    # the reverse direction: the same baseline and baseline sigma
    right_left = result.transform("right", "left")
    np.testing.assert_allclose(right_left.T_parent_child, np.linalg.inv(left_right.T_parent_child), atol=1e-12)
    assert right_left.std.baseline_mm == pytest.approx(left_right.std.baseline_mm, rel=1e-9)
    assert right_left.std.angle_deg == pytest.approx(left_right.std.angle_deg, rel=1e-9)


@pytest.mark.parametrize("camera_on_tracked", [False, True])
def test_non_overlapping_pair_is_calibrated_into_one_frame_through_tracked_poses(camera_on_tracked):
    """Two cameras back to back never see the board together; with tracked poses
    the relative pose comes back within its reported sigma (4.5 sigma per
    component) and the frames of the mode are reported."""
    rng = np.random.default_rng(31)
    scene = simrig.non_overlapping_pair()
    views = simrig.known_pose_observations(scene, 12, rng, noise_px=NOISE_PX, camera_on_tracked=camera_on_tracked)
    result = calibrate_rig_known_poses(
        views.object_points,
        views.image_points,
        views.T_world_tracked,
        (640, 480),
        camera_on_tracked=camera_on_tracked,
        camera_names=scene.names,
    )
    assert result.mode == ("camera_on_tracked" if camera_on_tracked else "known_poses")
    assert np.all(np.abs(_z_scores(result, scene, 1)) < 4.5)
    offset = result.T_world_target if camera_on_tracked else result.T_tracked_target
    assert np.linalg.norm(offset[:3, 3] - views.T_offset[:3, 3]) < 2e-3
    per_camera = result.T_camera_tracked if camera_on_tracked else result.T_camera_world
    for T, cam in zip(per_camera, scene.cameras):
        assert np.linalg.norm(np.linalg.inv(T)[:3, 3] - cam.T_base_camera[:3, 3]) < 3e-3
    assert result.cross_validated_std[1] is not None


def test_non_overlapping_pair_on_renders_is_within_its_reported_sigma():
    """The same back-to-back pair, now from rendered images through the detector
    (its errors are neither Gaussian nor independent): over 2 seeded scenes of 10
    tracked views per camera every component is within 3.5 sigma and at least
    9 of the 12 within 2 sigma."""
    scene = simrig.non_overlapping_pair()
    z = []
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        views = simrig.known_pose_observations(scene, 10, rng, noise_px=0.0)
        images = simrig.render_observations(scene, views.T_camera_target, rng)
        obj: list[list] = [[], []]
        img: list[list] = [[], []]
        poses: list[list] = [[], []]
        for k in range(2):
            for j, image in enumerate(images[k]):
                det = detect(image, scene.target)
                assert det is not None  # the board is whole in every render
                obj[k].append(det.object_points)
                img[k].append(det.image_points)
                poses[k].append(views.T_world_tracked[k][j])
        result = calibrate_rig_known_poses(obj, img, poses, (640, 480), cross_validation_groups=0)
        z.append(_z_scores(result, scene, 1))
    z_all = np.abs(np.concatenate(z))
    assert np.all(z_all < 3.5)
    assert np.sum(z_all < 2.0) >= 9


def test_known_pose_sigma_covers_the_error_as_often_as_it_promises():
    """8 seeded non-overlapping pairs (48 normalised components): 1 sigma holds
    50-86 % of them and 2 sigma at least 85 % (Gaussian: 68 %, 95 %; the bounds
    are ~3 binomial sigmas at n = 48). Too small a sigma fails the first bound
    and the second, too large a sigma the first."""
    scene = simrig.non_overlapping_pair()
    z = []
    for seed in range(8):
        rng = np.random.default_rng(200 + seed)
        views = simrig.known_pose_observations(scene, 8, rng, noise_px=NOISE_PX)
        result = calibrate_rig_known_poses(
            views.object_points, views.image_points, views.T_world_tracked, (640, 480), cross_validation_groups=0
        )
        z.append(_z_scores(result, scene, 1))
    z = np.abs(np.concatenate(z))
    assert 0.5 <= np.mean(z < 1.0) <= 0.86
    assert np.mean(z < 2.0) >= 0.85


def test_a_camera_with_too_few_tracked_poses_for_its_own_hand_eye_joins_through_the_others():
    """The back camera saw the board only twice: too few poses to fix the target
    offset alone (3 needed), but the front camera's 12 fix it; the back camera
    starts from that offset and the joint solve relates the two within 4.5 sigma."""
    rng = np.random.default_rng(33)
    scene = simrig.non_overlapping_pair()
    views = simrig.known_pose_observations(scene, 12, rng, noise_px=NOISE_PX)
    result = calibrate_rig_known_poses(
        [views.object_points[0], views.object_points[1][:2]],
        [views.image_points[0], views.image_points[1][:2]],
        [views.T_world_tracked[0], views.T_world_tracked[1][:2]],
        (640, 480),
        camera_names=scene.names,
        cross_validation_groups=0,
    )
    assert result.cameras[1].views_used == (0, 1)
    assert np.all(np.abs(_z_scores(result, scene, 1)) < 4.5)
    with pytest.raises(DegenerateGeometryError, match="no camera's tracked poses determine"):
        calibrate_rig_known_poses(
            [views.object_points[0][:2], views.object_points[1][:2]],
            [views.image_points[0][:2], views.image_points[1][:2]],
            [views.T_world_tracked[0][:2], views.T_world_tracked[1][:2]],
            (640, 480),
        )


def test_a_known_camera_stays_fixed_and_the_other_is_calibrated_against_it():
    rng = np.random.default_rng(41)
    scene = simrig.stereo_rig()
    views = simrig.planar_observations(scene, 12, rng, noise_px=NOISE_PX)
    left = scene.cameras[0]
    result = calibrate_rig_planar(
        views.object_points, views.image_points, (640, 480), known_cameras={0: (left.intrinsics, left.distortion)}
    )
    assert result.cameras[0].intrinsics == left.intrinsics
    assert result.cameras[0].distortion == left.distortion
    assert result.cameras[0].std == {}
    assert "fx" in result.cameras[1].std
    assert np.all(np.abs(_z_scores(result, scene, 1)) < 4.5)


def test_views_seen_by_one_camera_only_still_help_its_intrinsics():
    """A view only the right camera saw enters the joint solve (its pose is a
    view block of its own), so the right camera's sigma shrinks."""
    rng = np.random.default_rng(51)
    scene = simrig.stereo_rig()
    shared = simrig.planar_observations(scene, 8, rng, noise_px=NOISE_PX)
    base = calibrate_rig_planar(shared.object_points, shared.image_points, (640, 480), cross_validation_groups=0)
    extra = simrig.planar_observations(scene, 10, rng, noise_px=NOISE_PX)
    obj = [shared.object_points[0] + [None] * 10, shared.object_points[1] + extra.object_points[1]]
    img = [shared.image_points[0] + [None] * 10, shared.image_points[1] + extra.image_points[1]]
    more = calibrate_rig_planar(obj, img, (640, 480), cross_validation_groups=0)
    assert more.cameras[1].views_used == tuple(range(18))
    assert more.cameras[0].views_used == tuple(range(8))
    assert more.cameras[1].std["fx"] < 0.8 * base.cameras[1].std["fx"]


def test_gross_corner_outliers_are_rejected_per_camera_and_the_truth_recovered():
    """Six corners moved by 8 px (40 sigma): with outlier_k_sigma = 4 exactly those
    are rejected, each listed by the camera that saw it, and the baseline comes
    back within 4.5 sigma; without rejection they bias it."""
    rng = np.random.default_rng(91)
    scene = simrig.stereo_rig()
    views = simrig.planar_observations(scene, 12, rng, noise_px=NOISE_PX)
    img = [[uv.copy() for uv in cam] for cam in views.image_points]
    moved = {(0, 2, 5), (0, 7, 40), (1, 3, 0), (1, 3, 30), (1, 9, 12), (1, 11, 53)}
    for k, i, n in moved:
        img[k][i][n] += 8.0 / math.sqrt(2)
    result = calibrate_rig_planar(views.object_points, img, (640, 480), outlier_k_sigma=4.0, cross_validation_groups=0)
    found = {(k, v, p) for k, cam in enumerate(result.cameras) for v, p, _ in cam.outliers}
    assert found == moved
    assert "6 outlier corners rejected" in result.message
    assert np.all(np.abs(_z_scores(result, scene, 1)) < 4.5)
    assert result.sigma_px == pytest.approx(NOISE_PX, rel=0.15)
    plain = calibrate_rig_planar(views.object_points, img, (640, 480), cross_validation_groups=0)
    assert plain.sigma_px > 1.5 * NOISE_PX  # the outliers inflate the noise estimate when kept


def test_cameras_that_share_no_view_are_refused_with_the_way_out():
    rng = np.random.default_rng(61)
    scene = simrig.stereo_rig()
    views = simrig.planar_observations(scene, 8, rng, noise_px=NOISE_PX)
    obj = [views.object_points[0][:4] + [None] * 4, [None] * 4 + views.object_points[1][4:]]
    img = [views.image_points[0][:4] + [None] * 4, [None] * 4 + views.image_points[1][4:]]
    with pytest.raises(DegenerateGeometryError, match="calibrate_rig_known_poses"):
        calibrate_rig_planar(obj, img, (640, 480))


def test_malformed_rig_input_is_a_typed_error():
    rng = np.random.default_rng(71)
    views = simrig.planar_observations(simrig.stereo_rig(), 4, rng)
    with pytest.raises(InsufficientDataError, match="at least 2 cameras"):
        calibrate_rig_planar(views.object_points[:1], views.image_points[:1], (640, 480))
    with pytest.raises(InvalidInputError, match="one entry per rig view"):
        calibrate_rig_planar(
            [views.object_points[0], views.object_points[1][:3]],
            [views.image_points[0], views.image_points[1][:3]],
            (640, 480),
        )
    with pytest.raises(InsufficientDataError, match="'right' saw the target in none"):
        calibrate_rig_planar(
            views.object_points[:1] + [[None] * 4],
            views.image_points[:1] + [[None] * 4],
            (640, 480),
            camera_names=("left", "right"),
        )


def test_baseline_gate_names_the_pair_and_what_to_do():
    rng = np.random.default_rng(81)
    views = simrig.planar_observations(simrig.stereo_rig(), 6, rng, noise_px=NOISE_PX)
    result = calibrate_rig_planar(views.object_points, views.image_points, (640, 480), camera_names=("l", "r"))
    assert rig_gate_failures(result, 10.0) == []
    failed = rig_gate_failures(result, 1e-4)
    assert len(failed) == 1 and "l->r" in failed[0] and "add views" in failed[0]


# --------------------------------------------------------------------------- tracked-pose noise

#: A real arm's tracking noise, 1-sigma per axis (README: 5-8x less gain than exact poses here).
POSE_SIGMA_M = 0.5e-3
POSE_SIGMA_RAD = math.radians(0.05)


def _tracked(T_world_tracked: np.ndarray, rng) -> np.ndarray:
    """The tracker's measurement of a true pose: ``[exp([w]x) R, t + tau]``,
    ``w ~ N(0, POSE_SIGMA_RAD^2 I)`` about world axes, ``tau ~ N(0, POSE_SIGMA_M^2 I)``."""
    T = np.array(T_world_tracked, dtype=float)
    T[:3, :3] = rodrigues_to_matrix(rng.normal(0.0, POSE_SIGMA_RAD, 3)) @ T[:3, :3]
    T[:3, 3] += rng.normal(0.0, POSE_SIGMA_M, 3)
    return T


def _mount_z_scores(result, scene, camera_on_tracked: bool) -> np.ndarray:
    """Error of every camera's ``T_camk_world`` (or ``T_camk_tracked``) over its formal sigma
    (``result.std``: left perturbation about the camera's axes, rad and m)."""
    frame = "tracked" if camera_on_tracked else "world"
    mounts = result.T_camera_tracked if camera_on_tracked else result.T_camera_world
    z = []
    for name, T, cam in zip(result.camera_names, mounts, scene.cameras):
        T_true = np.linalg.inv(cam.T_base_camera)
        err = np.concatenate([matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T), T[:3, 3] - T_true[:3, 3]])
        std = [result.std[f"T_{name}_{frame}.{c}"] for c in ("rx", "ry", "rz", "tx", "ty", "tz")]
        z.append(err / np.array(std))
    return np.concatenate(z)


@pytest.mark.parametrize("camera_on_tracked", [False, True])
def test_tracked_pose_noise_is_estimated_and_every_sigma_stays_honest(camera_on_tracked):
    """10 seeded non-overlapping pairs, 12 views per camera, poses measured with
    0.5 mm / 0.05 deg noise per axis, corners 0.2 px. With ``pose_noise`` auto (the
    default, as for one camera) the truth of camera -> camera (60 components) and of
    world -> camera (120) is within 1 sigma for 50-86 % and within 2 sigma for at
    least 85 % (Gaussian: 68 %, 95 %; ~3 binomial sigmas at n = 60), and the noise
    is estimated within a factor 1.6. Taking the same poses as exact reports sigmas
    several times too small: under half the components within 2 sigma."""
    scene = simrig.non_overlapping_pair()
    z_rel, z_mount, z_exact, estimated = [], [], [], []
    for seed in range(10):
        rng = np.random.default_rng(400 + seed)
        views = simrig.known_pose_observations(scene, 12, rng, noise_px=NOISE_PX, camera_on_tracked=camera_on_tracked)
        poses = [[_tracked(T, rng) for T in per_camera] for per_camera in views.T_world_tracked]
        args = (views.object_points, views.image_points, poses, (640, 480))
        options = {"camera_on_tracked": camera_on_tracked, "cross_validation_groups": 0, "camera_names": scene.names}
        result = calibrate_rig_known_poses(*args, **options)
        assert result.pose_noise == "auto" and "Tracked-pose noise modelled (auto)" in result.message
        z_rel.append(_z_scores(result, scene, 1))
        z_mount.append(_mount_z_scores(result, scene, camera_on_tracked))
        estimated.append((result.pose_sigma_m, result.pose_sigma_rad))
        exact = calibrate_rig_known_poses(*args, **options, pose_sigma_m=None, pose_sigma_rad=None)
        assert exact.pose_noise == "exact" and exact.pose_sigma_m == 0.0
        z_exact.append(_z_scores(exact, scene, 1))
    for z in (np.abs(np.concatenate(z_rel)), np.abs(np.concatenate(z_mount))):
        assert 0.5 <= np.mean(z < 1.0) <= 0.86
        assert np.mean(z < 2.0) >= 0.85
    sigma_m, sigma_rad = np.median(estimated, axis=0)
    assert POSE_SIGMA_M / 1.6 < sigma_m < 1.6 * POSE_SIGMA_M
    assert POSE_SIGMA_RAD / 1.6 < sigma_rad < 1.6 * POSE_SIGMA_RAD
    assert np.mean(np.abs(np.concatenate(z_exact)) < 2.0) < 0.5


def test_tracked_pose_noise_on_renders_keeps_the_relative_pose_within_its_sigma():
    """The back-to-back pair rendered (detector corners) at the true poses, the poses
    then measured with 0.5 mm / 0.05 deg noise: over 5 seeded scenes of 10 views per
    camera, the camera -> camera (30 components) and world -> camera (60) truth is
    within 2 sigma for at least 85 % and within 3.5 sigma for every component (the
    detector's errors are neither Gaussian nor independent, the pose noise dominates)."""
    scene = simrig.non_overlapping_pair()
    z = []
    for seed in range(5):
        rng = np.random.default_rng(500 + seed)
        views = simrig.known_pose_observations(scene, 10, rng, noise_px=0.0)
        images = simrig.render_observations(scene, views.T_camera_target, rng)
        obj: list[list] = [[], []]
        img: list[list] = [[], []]
        for k in range(2):
            for image in images[k]:
                det = detect(image, scene.target)
                assert det is not None  # the board is whole in every render
                obj[k].append(det.object_points)
                img[k].append(det.image_points)
        poses = [[_tracked(T, rng) for T in per_camera] for per_camera in views.T_world_tracked]
        result = calibrate_rig_known_poses(
            obj, img, poses, (640, 480), camera_names=scene.names, cross_validation_groups=0
        )
        z.append(np.concatenate([_z_scores(result, scene, 1), _mount_z_scores(result, scene, False)]))
    z_all = np.abs(np.concatenate(z))
    assert np.mean(z_all < 2.0) >= 0.85
    assert np.all(z_all < 3.5)


def test_pose_noise_options_are_checked_up_front():
    scene = simrig.non_overlapping_pair()
    views = simrig.known_pose_observations(scene, 4, np.random.default_rng(1), noise_px=NOISE_PX)
    args = (views.object_points, views.image_points, views.T_world_tracked, (640, 480))
    with pytest.raises(ConfigurationError, match="pose_sigma_m must be None, a number >= 0 or 'auto'"):
        calibrate_rig_known_poses(*args, pose_sigma_m=-1.0)
    fixed = calibrate_rig_known_poses(
        *args, pose_sigma_m=1e-3, pose_sigma_rad=0.0, cross_validation_groups=0, camera_names=scene.names
    )
    assert fixed.pose_noise == "fixed" and fixed.pose_sigma_m == pytest.approx(1e-3)
    report = json.loads(json.dumps(fixed.to_dict()))
    assert report["pose_noise"] == "fixed" and report["std"]["T_front_world.tx"] > 0


def test_rendered_stereo_pair_is_within_its_reported_sigma_as_often_as_promised():
    """The stereo pair rendered (detector corners: neither Gaussian nor independent) over 5
    seeded scenes of 12 views: of the 30 normalised components of T_left_right at least 80 %
    are within 2 formal sigma (Gaussian: 95 %; 3 binomial sigmas at n = 30) and none beyond
    4; the 1.1x Cramer-Rao check of the same renders is bench/rig_accuracy.py's."""
    scene = simrig.stereo_rig()
    z = []
    for seed in range(5):
        rng = np.random.default_rng(600 + seed)
        views = simrig.planar_observations(scene, 12, rng, noise_px=0.0)
        images = simrig.render_views(scene, views.T_cam0_target, rng)
        obj: list[list] = [[], []]
        img: list[list] = [[], []]
        for k in range(2):
            for image in images[k]:
                det = detect(image, scene.target)
                obj[k].append(None if det is None else det.object_points)
                img[k].append(None if det is None else det.image_points)
        result = calibrate_rig_planar(obj, img, (640, 480), camera_names=scene.names, cross_validation_groups=0)
        z.append(_z_scores(result, scene, 1))
    z_all = np.abs(np.concatenate(z))
    assert np.mean(z_all < 2.0) >= 0.8
    assert np.all(z_all < 4.0)


def test_cameras_that_share_a_tracked_pose_get_a_conservative_sigma():
    """A stereo pair in known-pose mode sees most boards together: both cameras' observations
    then carry the same tracked pose, hence the same pose error, which the model treats as
    independent (the documented limitation). That errs on the safe side: over 10 seeded rigs
    the truth of camera -> camera is within 2 sigma for at least 95 % of the 60 components."""
    scene = simrig.stereo_rig()
    z = []
    for seed in range(10):
        rng = np.random.default_rng(700 + seed)
        views = simrig.known_pose_observations(scene, 12, rng, noise_px=NOISE_PX)
        measured: dict[bytes, np.ndarray] = {}  # one measurement per instant, whichever cameras saw it
        poses = [
            [measured.setdefault(T.tobytes(), _tracked(T, rng)) for T in per_camera]
            for per_camera in views.T_world_tracked
        ]
        assert len(measured) < sum(len(p) for p in poses)  # some instants are shared
        result = calibrate_rig_known_poses(
            views.object_points,
            views.image_points,
            poses,
            (640, 480),
            camera_names=scene.names,
            cross_validation_groups=0,
        )
        z.append(_z_scores(result, scene, 1))
    assert np.mean(np.abs(np.concatenate(z)) < 2.0) >= 0.95
