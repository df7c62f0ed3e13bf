"""One pose rule for the node and for recordings: a bad tracked pose is refused with its reason."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.bag.messages import pose_to_matrix
from camcal_ros.core.pose_validation import (
    NON_FINITE,
    QUATERNION,
    QUATERNION_NORM_TOLERANCE,
    InvalidPoseError,
    pose_to_transform,
)


def test_a_unit_quaternion_gives_its_rotation_and_the_exact_translation():
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = Rotation.random(random_state=rng).as_quat()  # (x, y, z, w), as geometry_msgs
        t = rng.normal(scale=2.0, size=3)
        T = pose_to_transform(t, q)
        np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
        assert np.array_equal(T[:3, 3], t) and np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


def test_float32_rounding_is_normalised_a_wrong_norm_is_refused():
    q = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_quat()
    # float32 trackers: |q| - 1 ~ 1e-7, far inside the tolerance
    T = pose_to_transform([0.1, 0.2, 0.3], q.astype(np.float32))
    np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-6)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    for scale in (1.0 + 2 * QUATERNION_NORM_TOLERANCE, 0.5, 0.0, 1e200):
        with pytest.raises(InvalidPoseError) as info:
            pose_to_transform([0.0, 0.0, 0.0], q * scale)
        assert info.value.reason == QUATERNION and "norm" in str(info.value)


@pytest.mark.parametrize("position, quaternion", [
    ((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),  # markers occluded: many trackers publish NaN
    ((0.0, 0.0, 0.0), (0.0, 0.0, math.inf, 1.0)),
    ((0.0, "x", 0.0), (0.0, 0.0, 0.0, 1.0)),
])
def test_non_finite_or_non_numeric_values_are_refused_as_non_finite(position, quaternion):
    with pytest.raises(InvalidPoseError) as info:
        pose_to_transform(position, quaternion)
    assert info.value.reason == NON_FINITE


def test_a_recorded_pose_goes_through_the_same_rule():
    """bag.messages (offline calibration) refuses what the node refuses, with the same error."""
    pose = {"pose": {"position": {"x": 0.0, "y": 0.0, "z": 1.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 + 2 * QUATERNION_NORM_TOLERANCE}}}
    with pytest.raises(InvalidPoseError) as info:
        pose_to_matrix(pose)
    assert info.value.reason == QUATERNION
    pose["pose"]["orientation"]["w"] = 1.0
    np.testing.assert_array_equal(pose_to_matrix(pose), pose_to_transform([0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]))
