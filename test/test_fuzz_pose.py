"""Fuzzing tracked poses: a bad pose is rejected with a reason, never crashes the session.

Motion capture glitches: NaN when markers are occluded, a zero or
unnormalised quaternion from a buggy bridge, a translation of 1e300 m, stamps
that repeat or run backwards. Every such pose must be *rejected* (counted,
with a reason) or turned into a finite rigid transform; none may raise out of
the conversion, the pose buffer or the session, and no interpolated pose may
be non-finite or non-rigid.

Profiles: ``CAMCAL_FUZZ_PROFILE=ci`` (default) or ``long`` (``bench/fuzz_long.py``); see ``fuzz_settings.py``.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from fuzz_settings import fuzz
from hypothesis import event, given
from hypothesis import strategies as st

from camcal_ros.core.errors import CalibrationError, InvalidInputError
from camcal_ros.core.sync import (
    IMAGE_TOO_OLD,
    NO_POSE_YET,
    POSE_GAP,
    POSE_STALE,
    WAITING_FOR_POSE,
    PoseBuffer,
    check_transform,
)

# ----------------------------------------------------------------------------- strategies

nasty = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 5e-324, 1e-300, 1e-9, 1e150, 1e300,
                         1.7976931348623157e308, -1.7976931348623157e308])
components = st.floats(allow_nan=True, allow_infinity=True) | nasty | st.floats(-2.0, 2.0)


@st.composite
def quaternions(draw):
    """(x, y, z, w): a unit quaternion, one scaled slightly or wildly, or arbitrary components."""
    kind = draw(st.integers(0, 3))
    if kind == 3:
        return tuple(draw(components) for _ in range(4))
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    if not np.linalg.norm(q) > 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    q = q / np.linalg.norm(q)
    scale = {0: 1.0, 1: 1.0 + draw(st.floats(-2e-3, 2e-3)), 2: draw(st.floats(1e-12, 1e12))}[kind]
    return tuple(float(v) for v in q * scale)


translations = st.tuples(components, components, components) | st.tuples(
    st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10))


def rigid_problem(T: np.ndarray) -> str:
    """The test's own definition of a usable pose (independent of check_transform)."""
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return "not a finite (4, 4)"
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or not np.linalg.det(R) > 0:
        return "rotation not proper orthonormal"
    if not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        return "bottom row not [0, 0, 0, 1]"
    return ""


def quaternion_matrix(q) -> np.ndarray:
    """Reference rotation of a unit quaternion (x, y, z, w), Shuster's formula."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# ----------------------------------------------------------------------------- core: check_transform, PoseBuffer


@st.composite
def matrices(draw):
    """(4, 4) candidates: rigid ones (possibly huge translations), perturbed ones, arbitrary ones."""
    kind = draw(st.integers(0, 2))
    T = np.eye(4)
    if kind < 2:
        q = np.array(draw(quaternions()))
        norm = math.hypot(*q) if np.all(np.isfinite(q)) else 0.0  # hypot: no overflow warning
        if kind == 0 and math.isfinite(norm) and norm > 1e-6:
            T[:3, :3] = quaternion_matrix(q / norm)
        T[:3, 3] = draw(translations)
        if kind == 1:
            i, j = draw(st.integers(0, 3)), draw(st.integers(0, 3))
            T[i, j] = draw(components)
    else:
        T = np.array([draw(components) for _ in range(16)]).reshape(4, 4)
    return T


@fuzz(400)
@given(matrices())
def test_check_transform_names_every_non_rigid_pose(T):
    problem = check_transform(T)
    assert isinstance(problem, str)
    if problem == "":
        # accepted: finite, proper rotation (to the documented 1e-4), exact bottom row to 1e-9
        assert np.all(np.isfinite(T))
        R = T[:3, :3]
        assert np.max(np.abs(R.T @ R - np.eye(3))) <= 1e-4 and np.linalg.det(R) > 0
    elif not np.all(np.isfinite(T)):
        assert "finite" in problem


stamps = st.integers(-(2**63), 2**63) | st.integers(0, 10**10) | st.sampled_from([0, 1, 2**63 - 1, 2**64])
LOOKUP_REASONS = {"", NO_POSE_YET, WAITING_FOR_POSE, POSE_STALE, POSE_GAP, IMAGE_TOO_OLD}


@fuzz(300)
@given(
    st.lists(st.tuples(matrices(), st.integers(0, 2 * 10**9), st.sampled_from(["world", "", "other"])),
             min_size=1, max_size=12),
    st.lists(st.integers(0, 2 * 10**9) | stamps, min_size=1, max_size=6),
    st.floats(1e-6, 5.0),
)
def test_pose_buffer_rejects_bad_poses_and_interpolates_only_rigid_ones(poses, lookups, tolerance_s):
    buffer = PoseBuffer(max_poses=8, window_s=1.0, world_frame="")
    for T, stamp_ns, frame in poses:
        decision = buffer.add(T, stamp_ns, frame)
        assert decision.accepted or decision.reason
        if check_transform(T):
            assert not decision.accepted, "a non-rigid pose was accepted"
    for stamp_ns in lookups:
        result = buffer.lookup(stamp_ns, tolerance_s)
        assert result.reason in LOOKUP_REASONS
        if result.T_world_tracked is None:
            assert result.reason
        else:
            assert rigid_problem(result.T_world_tracked) == "", result.detail


# ----------------------------------------------------------------------------- the session never raises on a pose


def _board_detection():
    """A real 9x6 chessboard seen at 0.6 m by a 600 px camera: passes the per-frame checks."""
    from camcal_ros.core.targets import Chessboard

    board = Chessboard(9, 6, 0.025)
    points = board.object_points - board.object_points.mean(axis=0)
    camera = points + [0.0, 0.0, 0.6]
    uv = 600.0 * camera[:, :2] / camera[:, 2:] + [320.0, 240.0]
    return SimpleNamespace(image_points=uv, object_points=board.object_points, ids=np.arange(len(uv)),
                           image_size=(640, 480), sharpness=1.0)


garbage_poses = st.sampled_from([None, "pose", [[1, 2], [3, 4]], np.zeros((3, 3)), np.eye(4, dtype=object),
                                 np.full((4, 4), "x"), 7])
garbage_stamps = st.sampled_from([None, "1", 1.5, -1, True, 2**70, np.int64(5), float("nan")])


@st.composite
def rigid_poses(draw):
    """Plausible tracker output: a rigid pose near the camera, moving a little."""
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)]) + [0.0, 0.0, 0.0, 2.0]
    T = np.eye(4)
    T[:3, :3] = quaternion_matrix(q / np.linalg.norm(q))
    T[:3, 3] = [draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5)), draw(st.floats(0.3, 2.0))]
    return T


@st.composite
def pose_streams(draw):
    """Mostly a 100 Hz stream of plausible poses (so images get interpolated poses), with glitches:
    garbage values, non-rigid or huge poses, repeated and backwards stamps, bad stamp types."""
    events, tick = [], draw(st.integers(0, 10))
    for _ in range(draw(st.integers(1, 24))):
        kind = draw(st.integers(0, 9))
        pose = draw(rigid_poses()) if kind < 6 else draw(matrices()) if kind < 8 else draw(garbage_poses)
        step = draw(st.sampled_from([1, 1, 1, 1, 2, 0, -3, 50]))
        tick = max(0, tick + step)
        stamp = 1_000_000_000 + tick * 10_000_000 if draw(st.integers(0, 9)) else draw(garbage_stamps)
        events.append((pose, stamp, draw(st.booleans())))
    return events


@pytest.mark.slow  # 6 s on the 2-core machine (full suite, --durations)
@fuzz(150)
@given(pose_streams())
def test_session_survives_any_pose_stream(events):
    """add_pose and add_detection are documented never to raise for bad input; poses they attach are rigid."""
    from camcal_ros.core.config import SessionConfig
    from camcal_ros.core.session import CalibrationSession

    session = CalibrationSession(SessionConfig(mode="known_pose", pose_sync_tolerance_s=0.05,
                                               output_dir="/nonexistent/camcal-fuzz"))
    detection = _board_detection()
    decisions = []
    for pose, stamp_ns, image_too in events:
        decision = session.add_pose(pose, stamp_ns, "world")
        assert decision.accepted or decision.reason
        if image_too and isinstance(stamp_ns, int) and not isinstance(stamp_ns, bool):
            decisions.append(session.add_detection(detection, stamp_ns - 5_000_000))  # between two poses
        decisions.extend(session.poll())
    for frame in decisions:
        event(f"frame {frame.status}" + (f": {frame.reason}" if frame.reason else ""))
        assert frame.status in ("accepted", "rejected", "pending")
        if frame.accepted:
            assert frame.view.T_world_tracked is not None
            assert rigid_problem(frame.view.T_world_tracked) == ""
    assert session.status()["poses_received"] == len(events)


# ----------------------------------------------------------------------------- message conversions


def _pose_dict(t, q) -> dict:
    return {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "world"},
            "pose": {"position": dict(zip("xyz", t)), "orientation": dict(zip("xyzw", q))}}


@fuzz(400)
@given(translations, quaternions())
def test_recorded_pose_gives_a_rigid_transform_or_a_typed_error(t, q):
    """bag.messages.pose_to_matrix (offline calibration from a recording)."""
    from camcal_ros.bag.messages import pose_to_matrix

    try:
        T = pose_to_matrix(_pose_dict(t, q))
    except Exception as exc:  # noqa: BLE001 - which exceptions escape is the property
        assert isinstance(exc, CalibrationError), f"undocumented {type(exc).__name__}: {exc}"
        assert str(exc).strip()
        return
    assert rigid_problem(T) == "", f"pose {t} {q} gave {T.tolist()}"
    assert np.array_equal(T[:3, 3], np.array(t, dtype=float))


def _ros_pose(t, q):
    geometry_msgs = pytest.importorskip("geometry_msgs.msg", reason="rclpy message packages not installed")
    msg = geometry_msgs.PoseStamped()
    msg.header.frame_id = "world"
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in t)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


@fuzz(400)
@given(translations, quaternions())
def test_ros_pose_gives_a_rigid_transform_or_a_rejection(t, q):
    """ros.conversions.pose_to_matrix (the live node): RejectedMessage 'non_finite' / 'quaternion' only."""
    msg = _ros_pose(t, q)
    from camcal_ros.ros import conversions

    try:
        T = conversions.pose_to_matrix(msg)
    except Exception as exc:  # noqa: BLE001
        assert isinstance(exc, conversions.RejectedMessage), f"undocumented {type(exc).__name__}: {exc}"
        assert exc.reason in ("non_finite", "quaternion"), exc.reason
        if all(math.isfinite(v) for v in (*t, *q)):
            assert exc.reason == "quaternion"
            assert abs(math.sqrt(sum(v * v for v in q)) - 1.0) > conversions.QUATERNION_NORM_TOLERANCE * 0.999
        return
    assert rigid_problem(T) == ""
    assert np.array_equal(T[:3, 3], np.array(t, dtype=float))
    norm = math.sqrt(sum(v * v for v in q))
    np.testing.assert_allclose(T[:3, :3], quaternion_matrix(np.array(q) / norm), atol=1e-12)


@fuzz(300)
@given(translations, quaternions())
def test_offline_and_live_pose_conversions_agree(t, q):
    """A recording calibrated offline must see the same poses the live node saw.

    ``camcal calibrate BAG`` converts poses with ``bag.messages.pose_to_matrix``,
    the node with ``ros.conversions.pose_to_matrix``; a pose one accepts and the
    other rejects (or maps differently) makes the two calibrations differ.
    """
    msg = _ros_pose(t, q)
    from camcal_ros.bag.messages import pose_to_matrix as offline
    from camcal_ros.ros import conversions

    try:
        live = conversions.pose_to_matrix(msg)
    except InvalidInputError:
        live = None
    try:
        recorded = offline(_pose_dict(t, q))
        if not np.all(np.isfinite(recorded)):
            recorded = None  # the session's PoseBuffer rejects it: same outcome as a rejection
    except InvalidInputError:
        recorded = None
    assert (live is None) == (recorded is None), f"live {'rejects' if live is None else 'accepts'} {t} {q}, offline does not"
    if live is not None:
        np.testing.assert_allclose(live, recorded, rtol=0, atol=1e-12)


def test_a_tracker_dropout_is_rejected_with_its_reason():
    """Occluded markers: many trackers publish NaN; the node counts it as 'non_finite'."""
    msg = _ros_pose((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    from camcal_ros.ros import conversions

    with pytest.raises(conversions.RejectedMessage) as info:
        conversions.pose_to_matrix(msg)
    assert info.value.reason == "non_finite"


# ----------------------------------------------------------------------------- pinned findings


@pytest.mark.parametrize("scale", [1.35e154, 1e200])
def test_check_transform_of_a_huge_rotation_block_warns_nothing(scale):
    """A glitching tracker must not make the pose check spam RuntimeWarnings (errors in this suite)."""
    T = np.eye(4)
    T[0, 0] = scale
    assert "orthonormal" in check_transform(T)


def test_recorded_pose_with_a_huge_quaternion_is_rejected_without_warnings():
    from camcal_ros.bag.messages import pose_to_matrix

    with pytest.raises(InvalidInputError):
        pose_to_matrix(_pose_dict((0.0, 0.0, 0.0), (1e200, 1e200, 0.0, 0.0)))


def test_live_pose_with_a_huge_quaternion_is_rejected_without_warnings():
    msg = _ros_pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.3407807929942597e154))
    from camcal_ros.ros import conversions

    with pytest.raises(conversions.RejectedMessage) as info:
        conversions.pose_to_matrix(msg)
    assert info.value.reason == "quaternion"
