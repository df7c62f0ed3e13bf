"""Initial estimates for tracked-target calibration: robot-world hand-eye and pose averaging.

The known-pose calibration observes ``T_camera_target_i = A X_i B`` with known
``X_i`` and two unknown rigid transforms (eye-to-hand: ``A = T_camera_world``,
``X_i = T_world_tracked_i``, ``B = T_tracked_target``; eye-in-hand:
``A = T_camera_tracked``, ``X_i = T_tracked_world_i``, ``B = T_world_target``).
This is the robot-world/hand-eye problem ``A X = Z B`` in another naming
(Zhuang, Roth & Sudhakar 1994; Shah 2013). :func:`solve_robot_world_hand_eye`
gives a linear estimate that the joint bundle adjustment then refines.
"""

from __future__ import annotations

import numpy as np

from .errors import DegenerateGeometryError, InsufficientDataError


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    """Closest proper rotation to a 3x3 matrix (Frobenius norm)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in radians of (..., 3, 3) matrices."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def solve_robot_world_hand_eye(
    R_C: np.ndarray, t_C: np.ndarray, R_X: np.ndarray, t_X: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linear least-squares solution of ``C_i = A X_i B`` for rigid ``A`` and ``B``.

    Rotations first: ``R_X_i R_B - R_A^T R_C_i = 0`` is linear in ``vec(R_B)`` and
    ``vec(R_A^T)``; its null vector, rescaled and projected onto SO(3), gives both
    (Shah, "Solving the robot-world/hand-eye calibration problem using the
    Kronecker product", 2013). Translations then solve
    ``R_A R_X_i t_B + t_A = t_C_i - R_A t_X_i`` by linear least squares.

    Parameters
    ----------
    R_C, t_C : (V, 3, 3), (V, 3) arrays
        Observed ``C_i`` (e.g. per-view ``T_camera_target`` from PnP).
    R_X, t_X : (V, 3, 3), (V, 3) arrays
        Known ``X_i``.

    Returns
    -------
    R_A, t_A, R_B, t_B

    Raises
    ------
    InsufficientDataError
        Fewer than 3 views.
    DegenerateGeometryError
        The ``X_i`` do not rotate about two different axes (pure translation
        or a single rotation axis leaves ``A`` and ``B`` entangled).
    """
    V = len(R_C)
    if V < 3:
        raise InsufficientDataError(
            f"estimating the target offset needs at least 3 poses with different rotations, got {V}"
        )
    eye = np.eye(3)
    # column-major vec: vec(X B) = (I kron X) vec(B), vec(Z C) = (C^T kron I) vec(Z)
    rows = np.concatenate(
        [
            np.stack([np.kron(eye, R_X[i]) for i in range(V)]),
            -np.stack([np.kron(R_C[i].T, eye) for i in range(V)]),
        ],
        axis=2,
    ).reshape(9 * V, 18)
    _, s, vt = np.linalg.svd(rows)
    if s[-2] <= 1e-3 * s[0]:
        raise DegenerateGeometryError(
            "the tracked poses do not rotate about two different axes (pure translation or a "
            "single rotation axis), so the target offset and the camera pose cannot be told "
            "apart; rotate the tracked frame about at least two different axes by 20 degrees or more"
        )
    x = vt[-1]
    R_B = x[:9].reshape(3, 3, order="F")
    Z = x[9:].reshape(3, 3, order="F")
    scale = np.cbrt(np.linalg.det(R_B))  # the null vector has arbitrary scale and sign
    if scale == 0:
        raise DegenerateGeometryError("hand-eye rotation estimate is singular; add poses with different rotations")
    R_B = _nearest_rotation(R_B / scale)
    R_A = _nearest_rotation(Z / scale).T
    A_rows = np.concatenate([np.matmul(R_A[None], R_X), np.broadcast_to(eye, (V, 3, 3))], axis=2)
    rhs = t_C - t_X @ R_A.T
    sol, *_ = np.linalg.lstsq(A_rows.reshape(3 * V, 6), rhs.reshape(-1), rcond=None)
    return R_A, sol[3:], R_B, sol[:3]


def robust_average_pose(R: np.ndarray, t: np.ndarray, iterations: int = 20) -> tuple[np.ndarray, np.ndarray, dict]:
    """Robust mean of rigid transforms: geometric median of rotations (chordal)
    and of translations, by Weiszfeld iterations.

    Parameters
    ----------
    R : (V, 3, 3) array
    t : (V, 3) array

    Returns
    -------
    R_mean, t_mean, spread
        ``spread`` holds the median rotation deviation (rad) and translation
        deviation (metres) of the inputs from the mean.
    """
    R_mean = _nearest_rotation(R.sum(axis=0))
    t_mean = np.median(t, axis=0)
    for _ in range(iterations):
        w_r = 1.0 / np.maximum(np.linalg.norm(R - R_mean, axis=(1, 2)), 1e-9)
        R_mean = _nearest_rotation(np.einsum("v,vij->ij", w_r, R))
        w_t = 1.0 / np.maximum(np.linalg.norm(t - t_mean, axis=1), 1e-12)
        t_mean = (w_t[:, None] * t).sum(axis=0) / w_t.sum()
    angle = rotation_angle(np.matmul(R, R_mean.T))
    spread = {
        "rotation_median_rad": float(np.median(angle)),
        "rotation_max_rad": float(angle.max()),
        "translation_median_m": float(np.median(np.linalg.norm(t - t_mean, axis=1))),
        "translation_max_m": float(np.linalg.norm(t - t_mean, axis=1).max()),
    }
    return R_mean, t_mean, spread
