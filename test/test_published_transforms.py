"""The published edges: frames, re-hanging on camera_link, uncertainty in mm / degrees, the URDF joint.

Synthetic known-pose scenes of calibration_scenes (0.3 px noise, exact tracked
poses, seeded): the formal covariance is then the right one, so the true error
of every published edge must pass a 6-dof chi-square test at 0.1 %
(``CHI2_6_999``); per-axis figures are checked against the covariance they come
from. Perturbation Jacobians are checked against finite differences of the
transforms themselves.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from calibration_scenes import chessboard, observe, random_poses
from scipy.spatial.transform import Rotation

from camcal_ros.core import calibrate_known_poses, make_transform
from camcal_ros.core import invert_transform as inv
from camcal_ros.core.published_transforms import (
    FrameTransform,
    _inverse_jacobian,
    _right_factor_jacobian,
    attach_to_child_frame,
    calibrated_transforms,
    pose_noise_summary,
    static_lookup,
    transform_uncertainty,
    urdf_joint,
)
from camcal_ros.core.tf_buffer import TfBuffer
from camcal_ros.report.schema import build_report

#: 99.9 % quantile of chi-square with 6 degrees of freedom.
CHI2_6_999 = 22.458
T_CAMERA_WORLD = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [0.1, -0.05, 0.3])
T_TRACKED_TARGET = make_transform(Rotation.from_rotvec([0.3, 0.1, -0.2]).as_matrix(), [0.02, -0.03, 0.05])
#: A URDF's camera_link -> camera_optical_frame (REP 103: z forward from x forward) with a small offset.
T_LINK_OPTICAL = make_transform(
    Rotation.from_euler("xyz", [-math.pi / 2, 0, -math.pi / 2]).as_matrix(), [0.01, 0.02, 0]
)
FRAMES = {"world_frame": "world", "tracked_frame": "tool0", "optical_frame": "cam_optical", "target_frame": "board"}


def _perturbation(T_est: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """Left perturbation (rotation vector about the parent's axes, translation) taking T_true to T_est."""
    return np.r_[Rotation.from_matrix(T_est[:3, :3] @ T_true[:3, :3].T).as_rotvec(), T_est[:3, 3] - T_true[:3, 3]]


def _perturbed(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(delta[:3]).as_matrix() @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + delta[3:]
    return out


def _random_transform(rng) -> np.ndarray:
    return make_transform(Rotation.from_rotvec(rng.normal(0, 1, 3)).as_matrix(), rng.normal(0, 0.5, 3))


def test_perturbation_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    T, C = _random_transform(rng), _random_transform(rng)
    eps = 1e-6
    for jacobian, function in (
        (_inverse_jacobian(T), inv),
        (_right_factor_jacobian(T, C), lambda X: X @ C),
    ):
        numeric = np.column_stack(
            [_perturbation(function(_perturbed(T, eps * e)), function(T)) / eps for e in np.eye(6)]
        )
        np.testing.assert_allclose(jacobian, numeric, atol=1e-5)


def test_edge_rehung_on_camera_link_composes_back_to_the_calibrated_one():
    rng = np.random.default_rng(5)
    edge = FrameTransform("world", "cam_optical", _random_transform(rng), "T_camera_world", np.eye(6) * 1e-6)
    link = attach_to_child_frame(edge, "camera_link", T_LINK_OPTICAL)
    assert (link.parent, link.child) == ("world", "camera_link")
    np.testing.assert_allclose(link.T_parent_child @ T_LINK_OPTICAL, edge.T_parent_child, atol=1e-12)
    # the rotation's uncertainty is the optical frame's; the link's origin sits off the optical one,
    # so its position is less certain (a lever arm on the rotation)
    np.testing.assert_allclose(link.covariance[:3, :3], edge.covariance[:3, :3])
    assert np.trace(link.covariance[3:, 3:]) > np.trace(edge.covariance[3:, 3:])


def test_urdf_joint_rpy_rebuilds_the_rotation_and_the_snippet_parses():
    rng = np.random.default_rng(8)
    edge = FrameTransform("tool0", "camera_link", _random_transform(rng), "T_camera_tracked")
    joint = urdf_joint(edge)
    roll, pitch, yaw = joint["rpy"]

    def axis(i, a):
        return Rotation.from_rotvec(np.eye(3)[i] * a).as_matrix()

    # URDF: fixed-axis roll about x, then pitch about y, then yaw about z
    np.testing.assert_allclose(axis(2, yaw) @ axis(1, pitch) @ axis(0, roll), edge.T_parent_child[:3, :3], atol=1e-12)
    np.testing.assert_allclose(joint["xyz"], edge.T_parent_child[:3, 3])
    element = ET.fromstring(joint["xacro"]).find("joint")
    assert element is not None and element.get("type") == "fixed"
    assert element.find("parent").get("link") == "tool0" and element.find("child").get("link") == "camera_link"
    origin = element.find("origin")
    np.testing.assert_allclose([float(v) for v in origin.get("xyz").split()], joint["xyz"], rtol=1e-8)
    np.testing.assert_allclose([float(v) for v in origin.get("rpy").split()], joint["rpy"], rtol=1e-8)


def test_static_lookup_takes_static_edges_only_and_names_what_is_missing():
    tree = TfBuffer()
    tree.add_matrix("camera_link", "cam_optical", 0, T_LINK_OPTICAL, static=True)
    T, why = static_lookup(tree, "camera_link", "cam_optical")
    assert why == "" and np.allclose(T, T_LINK_OPTICAL)
    T, why = static_lookup(tree, "camera_link", "other_optical")
    assert T is None and why == "no camera_link -> other_optical on /tf_static"
    tree.add_matrix("base", "moving_link", 1, np.eye(4))
    tree.add_matrix("base", "moving_link", 2, np.eye(4))
    tree.add_matrix("moving_link", "moving_optical", 0, np.eye(4), static=True)
    T, why = static_lookup(tree, "moving_link", "moving_optical")
    assert T is not None  # the one static edge
    T, why = static_lookup(tree, "base", "moving_optical")
    assert T is None and "base -> moving_link" in why and "moving joint" in why


@pytest.fixture(scope="module", params=["static", "tracked"])
def solved(request):
    """(mount, result, true published edges by child frame) of a seeded scene with exact poses."""
    rng = np.random.default_rng(21)
    obj = chessboard()
    poses = random_poses(rng, 25, obj)  # T_camera_target per view
    object_points, image_points = observe(rng, obj, poses, noise_px=0.3)
    if request.param == "static":
        T_world_tracked = [inv(T_CAMERA_WORLD) @ T @ inv(T_TRACKED_TARGET) for T in poses]
        result = calibrate_known_poses(
            object_points,
            image_points,
            T_world_tracked,
            (640, 480),
            estimate_target_offset=True,
            pose_sigma_m=None,
            pose_sigma_rad=None,
        )
        truth = {"cam_optical": inv(T_CAMERA_WORLD), "board": T_TRACKED_TARGET}
    else:
        T_camera_tracked, T_world_target = T_CAMERA_WORLD, T_TRACKED_TARGET  # reuse as the wrist mount
        # T_camera_target = T_camera_tracked inv(T_world_tracked) T_world_target
        T_world_tracked = [T_world_target @ inv(T) @ T_camera_tracked for T in poses]
        result = calibrate_known_poses(
            object_points,
            image_points,
            T_world_tracked,
            (640, 480),
            camera_on_tracked=True,
            estimate_target_offset=True,
            pose_sigma_m=None,
            pose_sigma_rad=None,
        )
        truth = {"cam_optical": inv(T_camera_tracked), "board": T_world_target}
    return request.param, result, truth


def test_published_edges_are_named_and_their_true_error_is_within_the_reported_uncertainty(solved):
    mount, result, truth = solved
    edges = calibrated_transforms(result, include_target_offset=True, **FRAMES)
    parent = "world" if mount == "static" else "tool0"
    assert [(e.parent, e.child) for e in edges] == [
        (parent, "cam_optical"),
        ("tool0" if mount == "static" else "world", "board"),
    ]
    for edge in edges:
        error = _perturbation(edge.T_parent_child, truth[edge.child])
        chi2 = float(error @ np.linalg.solve(edge.covariance, error))
        assert chi2 < CHI2_6_999, (edge.child, chi2, error)
        shown = transform_uncertainty(edge)["uncertainty"]
        for kind in ("formal", "cross_validated"):
            sigmas = shown[kind]
            assert sigmas is not None, kind
            values = [*sigmas["rotation_deg_xyz"], *sigmas["translation_mm_xyz"]]
            assert all(math.isfinite(v) and v > 0 for v in values), (kind, sigmas)
        std = np.sqrt(np.diag(edge.covariance))
        np.testing.assert_allclose(shown["formal"]["translation_mm_xyz"], std[3:] * 1e3)
        np.testing.assert_allclose(shown["formal"]["rotation_deg_xyz"], np.degrees(std[:3]))
        assert shown["formal"]["translation_mm"] == pytest.approx(1e3 * math.sqrt(np.sum(std[3:] ** 2)))


def test_rehung_edge_error_is_within_its_propagated_uncertainty(solved):
    _, result, truth = solved
    camera = calibrated_transforms(result, include_target_offset=True, **FRAMES)[0]
    link = attach_to_child_frame(camera, "camera_link", T_LINK_OPTICAL)
    T_true = truth["cam_optical"] @ inv(T_LINK_OPTICAL)
    error = _perturbation(link.T_parent_child, T_true)
    assert float(error @ np.linalg.solve(link.covariance, error)) < CHI2_6_999


def test_report_carries_the_edges_the_joint_and_the_pose_noise(solved):
    mount, result, _ = solved
    edges = calibrated_transforms(result, include_target_offset=True, **FRAMES)
    report = json.loads(json.dumps(build_report(result, edges=edges), allow_nan=False))
    assert report["report_version"] == 1
    assert [(t["parent"], t["child"]) for t in report["published_transforms"]] == [(e.parent, e.child) for e in edges]
    joint = report["calibrated_joint"]
    assert (joint["parent"], joint["child"]) == (edges[0].parent, "cam_optical")
    assert report["pose_noise_estimate"] == {
        "pose_noise": "exact",
        "estimated": False,
        "sigma_mm": 0.0,
        "sigma_deg": 0.0,
    }


def test_pose_noise_estimate_in_mm_and_degrees():
    rng = np.random.default_rng(4)
    obj = chessboard()
    poses = random_poses(rng, 25, obj)
    object_points, image_points = observe(rng, obj, poses, noise_px=0.3)
    sigma_m, sigma_rad = 0.5e-3, math.radians(0.05)
    T_world_tracked = []
    for T in poses:
        T_wt = inv(T_CAMERA_WORLD) @ T @ inv(T_TRACKED_TARGET)
        noisy = np.r_[rng.normal(0, sigma_rad, 3), rng.normal(0, sigma_m, 3)]
        T_world_tracked.append(_perturbed(T_wt, noisy))
    result = calibrate_known_poses(
        object_points, image_points, T_world_tracked, (640, 480), estimate_target_offset=True
    )
    summary = pose_noise_summary(result)
    assert summary["pose_noise"] == "auto" and summary["estimated"]
    assert summary["sigma_mm"] == pytest.approx(result.pose_sigma_m * 1e3)
    assert summary["sigma_deg"] == pytest.approx(math.degrees(result.pose_sigma_rad))
    # 25 views: the estimate is within a factor 2 of the simulated noise
    assert 0.25 < summary["sigma_mm"] < 1.0
    low, high = summary["sigma_mm_interval_95"]
    assert low <= summary["sigma_mm"] <= high
