"""Pose lookup at image stamps: interpolation accuracy, bracketing rules, validation, memory bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core import sync
from camcal_ros.core.sync import PoseBuffer, check_transform, rotation_angle_rad

NS = 1_000_000_000


def _pose(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _truth(t_s: float) -> np.ndarray:
    """A smooth, non-constant-velocity trajectory: the board waved around (metres, radians)."""
    rotvec = np.array([0.4 * math.sin(1.3 * t_s), 0.3 * math.sin(0.9 * t_s + 1.0), 0.5 * math.sin(0.7 * t_s)])
    position = np.array([0.2 * math.sin(1.1 * t_s), 0.1 * math.cos(0.8 * t_s), 1.0 + 0.2 * math.sin(0.5 * t_s)])
    return _pose(Rotation.from_rotvec(rotvec).as_matrix(), position)


def test_constant_velocity_motion_is_interpolated_exactly():
    # slerp + lerp are exact for constant linear and angular velocity
    rng = np.random.default_rng(0)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    omega, velocity = 2.0, np.array([0.3, -0.1, 0.05])  # rad/s, m/s
    buffer = PoseBuffer()
    for k in range(50):
        t = k * 0.01
        buffer.add(_pose(Rotation.from_rotvec(axis * omega * t).as_matrix(), velocity * t), round(t * NS), "world")
    for t in rng.uniform(0.0, 0.49, size=30):
        T, reason, _ = buffer.lookup(int(round(t * 1e9)), tolerance_s=0.02)
        assert reason == ""
        t_exact = round(t * 1e9) / 1e9
        expected_R = Rotation.from_rotvec(axis * omega * t_exact).as_matrix()
        assert rotation_angle_rad(T[:3, :3], expected_R) < 1e-9
        np.testing.assert_allclose(T[:3, 3], velocity * t_exact, atol=1e-12)


def test_interpolation_error_on_curved_motion_is_within_second_order_bound():
    # 100 Hz motion capture; linear interpolation error <= dt^2 / 8 * max |acceleration|
    rate_hz = 100.0
    dt = 1.0 / rate_hz
    buffer = PoseBuffer()
    for k in range(0, 501):
        t = k * dt
        buffer.add(_truth(t), int(round(t * NS)), "world")
    rng = np.random.default_rng(1)
    stamps = rng.uniform(0.05, 4.95, size=200)
    worst_angle, worst_pos = 0.0, 0.0
    for t in stamps:
        stamp = int(round(t * NS))
        T, reason, _ = buffer.lookup(stamp, tolerance_s=dt)
        assert reason == ""
        truth = _truth(stamp / NS)
        worst_angle = max(worst_angle, rotation_angle_rad(T[:3, :3], truth[:3, :3]))
        worst_pos = max(worst_pos, float(np.linalg.norm(T[:3, 3] - truth[:3, 3])))
    # bounds from the trajectory's accelerations: position |a| <= 0.2*1.1^2 + 0.1*0.8^2 + 0.2*0.5^2;
    # angle: |d^2 rotvec / dt^2| <= 0.4*1.69 + 0.3*0.81 + 0.5*0.49, doubled for the rotvec/angular-rate mismatch
    pos_bound = dt**2 / 8 * (0.2 * 1.21 + 0.1 * 0.64 + 0.2 * 0.25)
    ang_bound = dt**2 / 8 * 2 * (0.4 * 1.69 + 0.3 * 0.81 + 0.5 * 0.49)
    assert worst_pos <= pos_bound
    assert worst_angle <= ang_bound
    # and it is real interpolation, not the nearest pose: that would be ~100x worse
    assert worst_pos < 1e-4


def test_exact_stamp_returns_that_pose():
    buffer = PoseBuffer()
    T0, T1 = _truth(0.0), _truth(0.01)
    buffer.add(T0, 0, "world")
    buffer.add(T1, 10_000_000, "world")
    T, reason, _ = buffer.lookup(10_000_000, tolerance_s=0.001)
    assert reason == ""
    np.testing.assert_allclose(T, T1, atol=1e-12)


def _two_poses(gap_s: float) -> PoseBuffer:
    buffer = PoseBuffer()
    buffer.add(_truth(0.0), 0, "world")
    buffer.add(_truth(gap_s), int(gap_s * NS), "world")
    return buffer


def test_bracketing_rules():
    assert PoseBuffer().lookup(5 * NS, 0.05).reason == sync.NO_POSE_YET

    buffer = _two_poses(0.04)
    assert buffer.lookup(int(0.02 * NS), 0.05).T_world_tracked is not None

    # each neighbour must be within tolerance: a 0.2 s hole in the pose stream is not bridged
    buffer = _two_poses(0.2)
    lookup = buffer.lookup(int(0.1 * NS), 0.05)
    assert lookup.T_world_tracked is None and lookup.reason == sync.POSE_GAP
    assert "pose gap too large" in lookup.detail

    # newer than every pose: never extrapolated
    buffer = _two_poses(0.04)
    near = buffer.lookup(int(0.06 * NS), 0.05)
    assert near.T_world_tracked is None and near.reason == sync.WAITING_FOR_POSE
    assert buffer.may_bracket_later(int(0.06 * NS))
    stale = buffer.lookup(int(0.84 * NS), 0.05)
    assert stale.reason == sync.POSE_STALE
    assert stale.detail == "pose stale: newest pose 0.8 s older than image"

    # older than the buffer
    buffer = PoseBuffer()
    buffer.add(_truth(1.0), 1 * NS, "world")
    buffer.add(_truth(1.01), int(1.01 * NS), "world")
    old = buffer.lookup(int(0.99 * NS), 0.05)
    assert old.reason == sync.IMAGE_TOO_OLD and "image older than pose buffer" in old.detail
    assert not buffer.may_bracket_later(int(0.99 * NS))


def test_late_pose_brackets_an_earlier_image():
    # the image (t = 0.015) arrives before the pose that follows it (t = 0.02)
    buffer = PoseBuffer()
    buffer.add(_truth(0.0), 0, "world")
    buffer.add(_truth(0.01), int(0.01 * NS), "world")
    stamp = int(0.015 * NS)
    assert buffer.lookup(stamp, 0.02).T_world_tracked is None
    buffer.add(_truth(0.02), int(0.02 * NS), "world")
    T, reason, _ = buffer.lookup(stamp, 0.02)
    assert reason == ""
    assert np.linalg.norm(T[:3, 3] - _truth(0.015)[:3, 3]) < 1e-5


@pytest.mark.parametrize(
    "T, fragment",
    [
        (np.full((4, 4), np.nan), "non-finite"),
        (np.eye(3), "(4, 4)"),
        (_pose(np.diag([1.0, 1.0, 1.02]), [0, 0, 1]), "orthonormal"),
        (_pose(np.diag([1.0, 1.0, -1.0]), [0, 0, 1]), "reflection"),
        (np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]]), "bottom row"),
    ],
)
def test_invalid_poses_are_rejected_with_reason(T, fragment):
    buffer = PoseBuffer()
    decision = buffer.add(T, 0, "world")
    assert not decision.accepted
    assert fragment in decision.reason
    assert len(buffer) == 0
    assert check_transform(T) == decision.reason


def test_nearly_orthonormal_pose_is_accepted_and_cleaned():
    # a float32 quaternion gives |R^T R - I| ~ 1e-7
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix().astype(np.float32).astype(np.float64)
    buffer = PoseBuffer()
    assert buffer.add(_pose(R, [0, 0, 1]), 0, "world").accepted
    assert buffer.add(_pose(R, [0, 0, 1.1]), int(0.01 * NS), "world").accepted
    T = buffer.lookup(int(0.005 * NS), 0.01).T_world_tracked
    assert np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() < 1e-12


def test_time_going_backwards_resets_with_warning():
    buffer = PoseBuffer()
    for k in range(10):
        assert buffer.add(_truth(10 + k * 0.01), int((10 + k * 0.01) * NS), "world").warning is None
    decision = buffer.add(_truth(1.0), 1 * NS, "world")
    assert decision.accepted
    assert decision.warning is not None and "backwards" in decision.warning
    assert len(buffer) == 1 and buffer.newest_stamp_ns == 1 * NS
    # the poses of the old timeline are gone: nothing brackets t = 10.05 any more
    assert buffer.lookup(int(10.05 * NS), 0.05).T_world_tracked is None


def test_repeated_stamp_is_rejected():
    buffer = PoseBuffer()
    buffer.add(_truth(0), 5, "world")
    decision = buffer.add(_truth(0), 5, "world")
    assert not decision.accepted and "repeats" in decision.reason


def test_memory_is_bounded_by_count_and_time():
    buffer = PoseBuffer(max_poses=500, window_s=2.0)
    T = _truth(0.0)
    for k in range(5000):  # 1 kHz for 5 s
        buffer.add(T, k * 1_000_000, "world")
    assert len(buffer) == 500
    buffer = PoseBuffer(max_poses=100_000, window_s=2.0)
    for k in range(1000):  # 100 Hz for 10 s
        buffer.add(T, k * 10_000_000, "world")
    assert len(buffer) <= 201  # 2 s at 100 Hz
    assert buffer.newest_stamp_ns - buffer.oldest_stamp_ns <= 2 * NS
    # a slow source keeps its last two poses whatever the window
    buffer = PoseBuffer(window_s=0.1)
    buffer.add(T, 0, "world")
    buffer.add(T, 5 * NS, "world")
    assert len(buffer) == 2


def test_world_frame_is_adopted_then_enforced():
    buffer = PoseBuffer()
    assert buffer.add(_truth(0), 0, "mocap").accepted
    assert buffer.world_frame == "mocap"
    decision = buffer.add(_truth(0), 1, "odom")
    assert not decision.accepted and "'odom'" in decision.reason and "'mocap'" in decision.reason
    fixed = PoseBuffer(world_frame="world")
    assert not fixed.add(_truth(0), 0, "mocap").accepted
    assert fixed.add(_truth(0), 0, "world").accepted


def _at(x_m: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x_m, 0.2, 1.0]
    return T


def test_absurd_and_jumping_poses_are_dropped_at_the_door():
    """A 1e300 m glitch or a 1 km jump every 40th pose of a 250 Hz tracker never enters the
    buffer (before: they were interpolated into views, then "M contains NaN" / "nearly
    coplanar" until reset); the poses around them are all kept."""
    buffer = PoseBuffer()
    period_ns = 4_000_000  # 250 Hz
    codes = []
    for k in range(200):
        x = 0.001 * k  # 0.25 m/s: a hand-held target
        T = _at(x)
        if k % 40 == 39:
            T = _at(1000.0)  # a 1 km glitch
        if k == 101:
            T = _at(1e300)
        decision = buffer.add(T, k * period_ns, "world")
        codes.append(decision.code)
    assert codes.count(sync.POSE_JUMP) == 5  # k = 39, 79, 119, 159, 199
    assert codes.count(sync.POSE_ABSURD) == 1
    assert all(c == "" for k, c in enumerate(codes) if k % 40 != 39 and k != 101)
    lookup = buffer.lookup(150 * period_ns + period_ns // 2, tolerance_s=0.05)
    assert lookup.T_world_tracked is not None
    np.testing.assert_allclose(lookup.T_world_tracked[0, 3], 0.1505, atol=1e-9)


def test_a_tracker_that_reacquires_elsewhere_restarts_the_buffer():
    buffer = PoseBuffer()
    assert buffer.add(_at(0.0), 0, "world").accepted
    first = buffer.add(_at(5.0), 10_000_000, "world")
    assert not first.accepted and first.code == sync.POSE_JUMP and "glitch" in first.reason
    assert not buffer.add(_at(5.0), 20_000_000, "world").accepted
    third = buffer.add(_at(5.0), 30_000_000, "world")  # three in a row agree: the buffer was the odd one
    assert third.accepted and "restarted" in third.warning
    assert len(buffer) == 1
