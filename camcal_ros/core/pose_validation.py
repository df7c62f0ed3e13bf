"""Tracked poses from message values: one acceptance rule for the live node and for recordings.

A pose reaches the session either from the node (``ros.conversions``, rclpy
messages) or from a recording (``bag.messages``, decoded MCAP messages).
Both read the same ``(position, orientation)`` numbers and call
:func:`pose_to_transform`, so a recording calibrated offline sees exactly the
poses the node saw.

The rule
--------
* Every value must be finite: trackers publish NaN when the markers are
  occluded (reason :data:`NON_FINITE`).
* The quaternion's norm must be within ``tolerance`` of 1 (reason
  :data:`QUATERNION`). Trackers publish float32-rounded quaternions
  (``|q| - 1 ~ 1e-7``); a norm off by more than :data:`QUATERNION_NORM_TOLERANCE`
  is a bug upstream (an unnormalised or zero quaternion), and normalising it
  silently would hide it. Within tolerance the quaternion is normalised.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InvalidInputError
from .transforms import quaternion_to_matrix

__all__ = ["NON_FINITE", "QUATERNION", "QUATERNION_NORM_TOLERANCE", "InvalidPoseError", "pose_to_transform"]

#: Largest accepted deviation of a pose quaternion's norm from 1.
QUATERNION_NORM_TOLERANCE = 1e-3

#: :attr:`InvalidPoseError.reason` keys (the node counts rejections by them).
NON_FINITE = "non_finite"
QUATERNION = "quaternion"


class InvalidPoseError(InvalidInputError):
    """A pose that cannot be used; ``reason`` is :data:`NON_FINITE` or :data:`QUATERNION`."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def pose_to_transform(position, quaternion_xyzw, tolerance: float = QUATERNION_NORM_TOLERANCE) -> np.ndarray:
    """``T_parent_child`` (4, 4) from a position and an orientation quaternion.

    Parameters
    ----------
    position : array_like, shape (3,)
        Origin of the child frame in the parent frame, metres
        (``Pose.position`` / ``Transform.translation``).
    quaternion_xyzw : array_like, shape (4,)
        Orientation ``(x, y, z, w)`` (``geometry_msgs/Quaternion`` order).
    tolerance : float
        Largest accepted ``| |q| - 1 |``; see the module docstring.

    Returns
    -------
    ndarray, shape (4, 4)
        Maps child-frame points into the parent frame (for a tracker's
        ``PoseStamped`` in ``world``: ``T_world_tracked``). The translation is
        ``position`` exactly.

    Raises
    ------
    InvalidPoseError
        ``reason`` :data:`NON_FINITE` (NaN, inf, or not numbers) or
        :data:`QUATERNION` (norm off 1 by more than ``tolerance``).
    InvalidInputError
        If the shapes are wrong (a programming error, not a bad message).
    """
    try:
        t = np.array(position, dtype=np.float64)
        q = np.array(quaternion_xyzw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InvalidPoseError(
            NON_FINITE,
            f"pose values must be numbers, got a {type(position).__name__} translation and a "
            f"{type(quaternion_xyzw).__name__} rotation holding something else",
        ) from None
    if t.shape != (3,) or q.shape != (4,):
        raise InvalidInputError(f"pose needs a (3,) position and a (4,) quaternion, got {t.shape} and {q.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise InvalidPoseError(
            NON_FINITE, f"pose has non-finite values: translation {t.tolist()}, rotation {q.tolist()}"
        )
    norm = math.hypot(*q.tolist())  # scaled internally: no overflow warning for a 1e154 glitch
    if not abs(norm - 1.0) <= tolerance:
        raise InvalidPoseError(
            QUATERNION,
            f"orientation quaternion (x, y, z, w) = {q.tolist()} has norm {norm:.6g}, not 1 "
            f"(tolerance {tolerance:g}); the pose source publishes unnormalised rotations",
        )
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(q / norm)
    T[:3, 3] = t
    return T
