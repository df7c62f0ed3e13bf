"""Synthetic chessboard scenes with exact ground truth (corners, not images).

The accuracy and solver-speed benchmarks need *corner sets*: the projection of
a 9x6 board through a known camera, plus Gaussian noise. Rendering images would
mix detector error into a solver comparison, so these scenes skip it.

Frames: ``T_camera_target`` maps target-frame points (metres, board plane
``z = 0``, ``z`` into the board, as :mod:`camcal_ros.core.targets`) into the
camera optical frame. For the known-pose problem a static camera sees a target
carried by a tracked body: ``T_camera_target = T_camera_world @ T_world_tracked``
with the target frame equal to the tracked frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.projection import project

#: The benchmark board: 9x6 inner corners, 25 mm squares (the issue's target).
BOARD_COLS, BOARD_ROWS, SQUARE_SIZE_M = 9, 6, 0.025
IMAGE_SIZE = (640, 480)

#: Ground-truth distortion (plumb_bob, k3 = 0): k1, k2, p1, p2, k3.
TRUE_DISTORTION = Distortion("plumb_bob", (-0.28, 0.07, 0.001, -0.0005, 0.0))

#: The two benchmark cameras. The principal points are off-centre on purpose,
#: so that an estimator that starts from the image centre must actually move.
CAMERAS = {
    "A (fx=fy=600)": Intrinsics(fx=600.0, fy=600.0, cx=321.3, cy=238.7),
    "B (fx=900, fy=905)": Intrinsics(fx=900.0, fy=905.0, cx=316.4, cy=244.1),
}


def board_points(cols: int = BOARD_COLS, rows: int = BOARD_ROWS, square_size_m: float = SQUARE_SIZE_M) -> np.ndarray:
    """Inner-corner coordinates in the target frame, row-major (as OpenCV orders them).

    Returns
    -------
    ndarray, shape (cols*rows, 3)
        ``(x, y, 0)`` in metres; point ``r*cols + c`` is column ``c`` of row ``r``.
    """
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.column_stack([c.ravel() * square_size_m, r.ravel() * square_size_m, np.zeros(cols * rows)])


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``T`` (4, 4) applied to ``points`` (N, 3)."""
    return points @ T[:3, :3].T + T[:3, 3]


def random_board_poses(
    n_views: int,
    intrinsics: Intrinsics,
    distortion: Distortion,
    rng: np.random.Generator,
    image_size=IMAGE_SIZE,
    distance_m=(0.4, 1.2),
    max_tilt_deg: float = 45.0,
    max_roll_deg: float = 30.0,
    margin_px: float = 8.0,
    object_points: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Board poses that keep every corner inside the image.

    Each pose: board centre at a uniform distance in ``distance_m`` along the ray
    of a uniform pixel, tilted by a uniform angle up to ``max_tilt_deg`` about a
    uniform in-plane axis, rolled up to ``max_roll_deg``; rejected and redrawn
    until all corners project at least ``margin_px`` inside the image.

    Returns
    -------
    list of ndarray (4, 4)
        ``T_camera_target`` per view.
    """
    obj = board_points() if object_points is None else object_points
    centre = 0.5 * (obj.min(axis=0) + obj.max(axis=0))
    w, h = image_size
    K_inv = np.linalg.inv(intrinsics.K)
    poses = []
    attempts = 0
    while len(poses) < n_views:
        attempts += 1
        if attempts > 200 * n_views + 1000:
            raise RuntimeError("could not place the board in the image; loosen the pose ranges")
        d = rng.uniform(*distance_m)
        tilt = np.deg2rad(rng.uniform(0.0, max_tilt_deg))
        phi = rng.uniform(0.0, 2 * np.pi)
        roll = np.deg2rad(rng.uniform(-max_roll_deg, max_roll_deg))
        R = _rotation(np.array([np.cos(phi), np.sin(phi), 0.0]), tilt) @ _rotation(np.array([0, 0, 1.0]), roll)
        pixel = np.array([rng.uniform(0.2 * w, 0.8 * w), rng.uniform(0.2 * h, 0.8 * h), 1.0])
        ray = K_inv @ pixel  # undistorted ray: good enough to aim, the check below is exact
        centre_camera = ray / ray[2] * d
        T = _transform(R, centre_camera - R @ centre)
        P = apply(T, obj)
        if np.any(P[:, 2] <= 0.05):
            continue
        uv = project(P, intrinsics, distortion)
        if np.all(np.isfinite(uv)) and np.all((uv >= margin_px) & (uv <= np.array([w - 1 - margin_px, h - 1 - margin_px]))):
            poses.append(T)
    return poses


#: A static camera looking down at the work volume (known-pose problem).
T_CAMERA_WORLD = _transform(_rotation(np.array([1.0, 0.3, 0.0]), np.deg2rad(110.0)), np.array([0.05, -0.10, 0.80]))


def tracked_poses(T_camera_target: list[np.ndarray], T_camera_world: np.ndarray = T_CAMERA_WORLD) -> list[np.ndarray]:
    """``T_world_tracked = inv(T_camera_world) @ T_camera_target`` per view."""
    T_world_camera = np.linalg.inv(T_camera_world)
    return [T_world_camera @ T for T in T_camera_target]


def perturb_poses(T_world_tracked: list[np.ndarray], sigma_t_m: float, sigma_r_deg: float,
                  rng: np.random.Generator) -> list[np.ndarray]:
    """Tracker noise: each pose right-multiplied by a random small motion.

    ``sigma_t_m`` and ``sigma_r_deg`` are per-axis standard deviations of the
    translation (metres) and rotation-vector components (degrees), in the tracked
    body's frame.
    """
    out = []
    for T in T_world_tracked:
        if sigma_t_m == 0.0 and sigma_r_deg == 0.0:
            out.append(T.copy())
            continue
        rvec = rng.normal(0.0, np.deg2rad(sigma_r_deg), 3)
        angle = np.linalg.norm(rvec)
        R = _rotation(rvec, angle) if angle > 0 else np.eye(3)
        out.append(T @ _transform(R, rng.normal(0.0, sigma_t_m, 3)))
    return out


@dataclass(frozen=True)
class Scene:
    """One fixed synthetic calibration scene and its noise-free corners.

    Attributes
    ----------
    intrinsics, distortion : ground truth
    object_points : ndarray (N, 3), target frame, metres
    T_camera_target : list of (4, 4), one per view
    uv_true : ndarray (V, N, 2), noise-free pixels
    """

    intrinsics: Intrinsics
    distortion: Distortion
    object_points: np.ndarray
    T_camera_target: tuple
    uv_true: np.ndarray
    image_size: tuple = IMAGE_SIZE

    @property
    def n_views(self) -> int:
        return len(self.T_camera_target)

    def noisy(self, sigma_px: float, rng: np.random.Generator) -> np.ndarray:
        """Corners with i.i.d. Gaussian noise of ``sigma_px`` per coordinate, (V, N, 2)."""
        return self.uv_true + rng.normal(0.0, sigma_px, self.uv_true.shape)

    @property
    def T_world_tracked(self) -> list[np.ndarray]:
        return tracked_poses(list(self.T_camera_target))


def make_scene(intrinsics: Intrinsics, n_views: int, seed: int, distortion: Distortion = TRUE_DISTORTION,
               image_size=IMAGE_SIZE, **pose_kwargs) -> Scene:
    """A seeded scene of ``n_views`` board poses through the given camera."""
    rng = np.random.default_rng(seed)
    obj = board_points()
    poses = random_board_poses(n_views, intrinsics, distortion, rng, image_size=image_size,
                               object_points=obj, **pose_kwargs)
    uv = np.stack([project(apply(T, obj), intrinsics, distortion) for T in poses])
    return Scene(intrinsics, distortion, obj, tuple(poses), uv, tuple(image_size))
