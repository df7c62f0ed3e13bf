"""Pose lookup at image stamps: a bounded, interpolating buffer of tracked poses.

Motion capture publishes the target's pose ``T_world_tracked`` at its own rate
(100-400 Hz); the camera stamps images at its own. An image gets a pose only by
*interpolation* between two poses that bracket its stamp, each within
``tolerance_s`` of it -- never by extrapolation, never from a single stale pose
(a 10 ms error on a board moving at 0.5 m/s is 5 mm, a calibration-ruining bias).

Interpolation: translation linearly, rotation by slerp
(:func:`~camcal_ros.core.transforms.interpolate_transform`): constant linear and
angular velocity between the two poses.

Stamps are nanoseconds on one clock (the ROS clock of both topics). Time going
backwards (a bag played in a loop, a simulator reset) clears the buffer and
returns a warning.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .transforms import interpolate_transform

#: Rejection / waiting reasons of :meth:`PoseBuffer.lookup` (stable keys for counting).
NO_POSE_YET = "no pose yet"
WAITING_FOR_POSE = "waiting for a later pose"
POSE_STALE = "pose stale"
POSE_GAP = "pose gap too large"
IMAGE_TOO_OLD = "image older than pose buffer"


@dataclass(frozen=True)
class PoseDecision:
    """What happened to one pose.

    Attributes
    ----------
    accepted : bool
    reason : str
        Why it was rejected, a sentence for a person ("" when accepted).
    warning : str or None
        Set when adding it reset the buffer (time went backwards).
    code : str
        Why it was rejected, a stable key for counting (one of the
        ``POSE_*`` constants; "" when accepted).
    """

    accepted: bool
    reason: str = ""
    warning: str | None = None
    code: str = ""


#: :attr:`PoseDecision.code` of a pose that is not a rigid transform, or not finite.
POSE_INVALID = "invalid"
#: ... of a pose whose stamp is not integer nanoseconds.
POSE_BAD_STAMP = "stamp"
#: ... of a pose in another frame than the world frame.
POSE_WRONG_FRAME = "frame"
#: ... of a pose whose stamp repeats the newest pose's.
POSE_DUPLICATE_STAMP = "duplicate_stamp"
#: ... of a pose offered in planar mode (poses are not used).
POSE_NOT_USED = "not_used"
#: ... of a pose too far from the world origin to be a measurement.
POSE_ABSURD = "absurd"
#: ... of a pose that jumped farther from the previous one than a target can move.
POSE_JUMP = "jump"

#: A tracked position farther than this from the world origin is no measurement (a
#: 1e300 m glitch, millimetres sent as metres of a far frame), metres.
MAX_POSE_DISTANCE_M = 1.0e5
#: Fastest a hand-held or robot-carried target moves, m/s, and what tracker noise adds,
#: metres: a pose farther from its predecessor (within 1 s) than both allow is a glitch
#: ("tracking lost" jumps, a 1 km outlier) and is dropped before it can poison a solve.
MAX_TARGET_SPEED_M_S = 20.0
POSE_JUMP_MARGIN_M = 0.5
#: Poses in a row rejected as jumps after which the buffer, not the stream, is taken to
#: be wrong (the tracker re-acquired elsewhere): it is restarted from the new pose.
MAX_JUMP_STREAK = 3


class PoseLookup(NamedTuple):
    """Result of :meth:`PoseBuffer.lookup`.

    ``T_world_tracked`` is ``(4, 4)`` or None; ``reason`` a stable key ("" on
    success) and ``detail`` a sentence with the numbers.
    """

    T_world_tracked: np.ndarray | None
    reason: str
    detail: str = ""


def check_transform(T: np.ndarray, orthonormal_tolerance: float = 1e-4) -> str:
    """Why ``T`` is not a rigid transform, or "" if it is.

    ``orthonormal_tolerance`` bounds ``max |R^T R - I|``; 1e-4 admits rotations
    built from float32 quaternions.
    """
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        return "pose is not numeric"
    if T.shape != (4, 4):
        return f"pose must be a (4, 4) transform, got shape {T.shape}"
    if not np.all(np.isfinite(T)):
        return "pose has non-finite values"
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-9:
        return f"pose bottom row must be [0, 0, 0, 1], got {T[3].tolist()}"
    R = T[:3, :3]
    # A rotation's entries lie in [-1, 1] (and max |R^T R - I| <= tol bounds them by
    # sqrt(1 + tol)), so a larger one is rejected before the product, whose squares
    # overflow for a 1e154 glitch.
    largest = float(np.max(np.abs(R)))
    if largest > 1.0 + orthonormal_tolerance:
        return f"pose rotation is not orthonormal (an entry of magnitude {largest:.3g}); normalise the quaternion"
    error = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if error > orthonormal_tolerance:
        return f"pose rotation is not orthonormal (max |R^T R - I| = {error:.2g}); normalise the quaternion"
    if np.linalg.det(R) <= 0:
        return "pose rotation is a reflection (det R < 0)"
    return ""


def _nearest_rigid(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation block projected onto SO(3) (polar decomposition).

    Poses pass :func:`check_transform` within 1e-4; storing them exactly
    orthonormal keeps the interpolation (which demands 1e-6) well defined.
    """
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = U @ Vt  # det > 0 already checked
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


class PoseBuffer:
    """Time-ordered poses of the tracked body, bounded in count and time span.

    Parameters
    ----------
    max_poses : int
        Most poses kept (the oldest go first).
    window_s : float
        Poses older than the newest by more than this are dropped.
    world_frame : str
        Required frame id of the poses; empty: the first pose's frame is adopted.
    orthonormal_tolerance : float
        See :func:`check_transform`.

    Notes
    -----
    Not thread-safe on its own; the session calls it under its lock.
    """

    def __init__(
        self,
        max_poses: int = 4096,
        window_s: float = 10.0,
        world_frame: str = "",
        orthonormal_tolerance: float = 1e-4,
    ) -> None:
        if max_poses < 2:
            raise ValueError("max_poses must be at least 2 (interpolation needs two poses)")
        self.max_poses = int(max_poses)
        self.window_ns = int(window_s * 1e9)
        self.orthonormal_tolerance = float(orthonormal_tolerance)
        self.world_frame = str(world_frame)
        self._stamps: list[int] = []
        self._poses: list[np.ndarray] = []
        self._jump_streak = 0

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def newest_stamp_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    @property
    def oldest_stamp_ns(self) -> int | None:
        return self._stamps[0] if self._stamps else None

    def clear(self) -> None:
        """Forget every pose (the adopted world frame is kept)."""
        self._stamps.clear()
        self._poses.clear()

    def add(self, T_world_tracked: np.ndarray, stamp_ns: int, frame_id: str = "") -> PoseDecision:
        """Add one pose.

        Parameters
        ----------
        T_world_tracked : ndarray, shape (4, 4)
            Maps points of the tracked body into the world frame.
        stamp_ns : int
            Pose stamp, nanoseconds.
        frame_id : str
            Header frame of the pose (the world frame).

        Returns
        -------
        PoseDecision
            Rejected (with the reason) for a non-rigid or non-finite pose, a
            repeated stamp or a different frame. A stamp older than the newest
            clears the buffer first and carries a ``warning``.
        """
        problem = check_transform(T_world_tracked, self.orthonormal_tolerance)
        if problem:
            return PoseDecision(False, problem, code=POSE_INVALID)
        try:
            stamp_ns = int(stamp_ns)
        except (TypeError, ValueError, OverflowError):
            return PoseDecision(False, f"pose stamp must be integer nanoseconds, got {stamp_ns!r}", code=POSE_BAD_STAMP)
        frame_id = str(frame_id)
        if self.world_frame and frame_id and frame_id != self.world_frame:
            return PoseDecision(
                False, f"pose frame '{frame_id}' is not the world frame '{self.world_frame}'", code=POSE_WRONG_FRAME
            )
        if not self.world_frame and frame_id:
            self.world_frame = frame_id

        warning = None
        newest = self.newest_stamp_ns
        if newest is not None and stamp_ns == newest:
            return PoseDecision(False, "pose stamp repeats the newest pose's", code=POSE_DUPLICATE_STAMP)
        if newest is not None and stamp_ns < newest:
            warning = (
                f"pose time went backwards by {(newest - stamp_ns) * 1e-9:.3f} s "
                "(bag replayed in a loop or simulated clock reset?): pose buffer cleared"
            )
            self.clear()

        position = np.asarray(T_world_tracked, dtype=np.float64)[:3, 3]
        distance_m = float(np.max(np.abs(position)))  # not the norm: 1e300 squared overflows
        if distance_m > MAX_POSE_DISTANCE_M:
            return PoseDecision(
                False,
                f"pose position {distance_m:.3g} m from the world origin (more than {MAX_POSE_DISTANCE_M:g} m): "
                "a tracker glitch or wrong units",
                code=POSE_ABSURD,
            )
        jump = self._jump_problem(position, stamp_ns)
        if jump:
            self._jump_streak += 1
            if self._jump_streak < MAX_JUMP_STREAK:
                return PoseDecision(False, jump, code=POSE_JUMP)
            warning = f"{MAX_JUMP_STREAK} poses in a row jumped ({jump}): pose buffer restarted from the new position"
            self.clear()
        self._jump_streak = 0

        T = _nearest_rigid(np.asarray(T_world_tracked, dtype=np.float64))
        T.setflags(write=False)
        self._stamps.append(stamp_ns)
        self._poses.append(T)
        self._trim()
        return PoseDecision(True, "", warning)

    def _jump_problem(self, position: np.ndarray, stamp_ns: int) -> str:
        """Why ``position`` cannot follow the newest pose within 1 s ("" if it can)."""
        if not self._stamps:
            return ""
        dt_s = abs(stamp_ns - self._stamps[-1]) * 1e-9
        if dt_s > 1.0:
            return ""
        moved_m = float(np.linalg.norm(position - self._poses[-1][:3, 3]))
        allowed_m = POSE_JUMP_MARGIN_M + MAX_TARGET_SPEED_M_S * dt_s
        if moved_m <= allowed_m:
            return ""
        return f"pose moved {moved_m:.3g} m in {dt_s * 1e3:.0f} ms (at most {allowed_m:.2f} m): a tracker glitch"

    def _trim(self) -> None:
        excess = len(self._stamps) - self.max_poses
        cutoff = self._stamps[-1] - self.window_ns
        # keep the two newest regardless: a slow pose source still brackets images
        old = bisect.bisect_left(self._stamps, cutoff, 0, max(0, len(self._stamps) - 2))
        drop = max(excess, old)
        if drop > 0:
            del self._stamps[:drop]
            del self._poses[:drop]

    def may_bracket_later(self, stamp_ns: int) -> bool:
        """True if a pose still to come could bracket ``stamp_ns`` (it is newer than every pose)."""
        newest = self.newest_stamp_ns
        return newest is None or int(stamp_ns) > newest

    def lookup(self, stamp_ns: int, tolerance_s: float) -> PoseLookup:
        """The pose at ``stamp_ns``, interpolated between the two poses bracketing it.

        Parameters
        ----------
        stamp_ns : int
            Image stamp, nanoseconds.
        tolerance_s : float
            Each bracketing pose must be within this many seconds of the stamp.

        Returns
        -------
        PoseLookup
            ``T_world_tracked`` (4, 4) or None with a reason: :data:`NO_POSE_YET`,
            :data:`WAITING_FOR_POSE` (image newer than every pose, the next pose
            may still bracket it), :data:`POSE_STALE` (same, but the newest pose
            is already beyond tolerance), :data:`POSE_GAP`, :data:`IMAGE_TOO_OLD`.
        """
        stamp_ns = int(stamp_ns)
        tolerance_ns = tolerance_s * 1e9
        stamps = self._stamps
        if not stamps:
            return PoseLookup(None, NO_POSE_YET, "no pose received yet")
        if stamp_ns > stamps[-1]:
            age_s = (stamp_ns - stamps[-1]) * 1e-9
            if stamp_ns - stamps[-1] > tolerance_ns:
                return PoseLookup(None, POSE_STALE, f"pose stale: newest pose {age_s:.3g} s older than image")
            return PoseLookup(
                None, WAITING_FOR_POSE, f"newest pose {age_s:.3g} s older than image; waiting for the next"
            )
        if stamp_ns < stamps[0]:
            return PoseLookup(
                None,
                IMAGE_TOO_OLD,
                f"image older than pose buffer: oldest pose {(stamps[0] - stamp_ns) * 1e-9:.3g} s newer than image",
            )
        i = bisect.bisect_left(stamps, stamp_ns)
        if stamps[i] == stamp_ns:
            return PoseLookup(np.array(self._poses[i]), "", "exact pose stamp")
        t0, t1 = stamps[i - 1], stamps[i]
        before_s, after_s = (stamp_ns - t0) * 1e-9, (t1 - stamp_ns) * 1e-9
        if stamp_ns - t0 > tolerance_ns or t1 - stamp_ns > tolerance_ns:
            return PoseLookup(
                None,
                POSE_GAP,
                f"pose gap too large: poses {before_s:.3g} s before and {after_s:.3g} s after the image, "
                f"tolerance {tolerance_s:g} s",
            )
        alpha = (stamp_ns - t0) / (t1 - t0)
        T = interpolate_transform(self._poses[i - 1], self._poses[i], alpha)
        return PoseLookup(T, "", f"interpolated between poses {before_s:.3g} s before and {after_s:.3g} s after")


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of the rotation taking ``R_a`` to ``R_b``, radians in [0, pi].

    ``atan2(sin, cos)`` of the relative rotation, accurate for small angles too
    (``acos`` of the trace loses half the digits near zero).
    """
    R = np.asarray(R_a).T @ np.asarray(R_b)
    sin = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    cos = 0.5 * (np.trace(R) - 1.0)
    return float(math.atan2(sin, cos))
