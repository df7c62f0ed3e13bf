"""Synthetic ground truth for the node tests: a static camera, a tracked chessboard.

Eye-to-hand, as the node's known_pose mode assumes: the camera is fixed in the
world (``T_camera_world``), the board is mounted on a tracked body
(``T_tracked_target``) whose pose ``T_world_tracked`` motion capture reports,
so ``T_camera_target = T_camera_world @ T_world_tracked @ T_tracked_target``.

Views are chosen the way a person is told to move a board (corners near every
image border, tilted both ways, two distances), rendered exactly through the
lens model by :func:`camcal_ros.sim.render.render_target`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.targets import Chessboard
from camcal_ros.core.transforms import compose, invert_transform, make_transform, rodrigues_to_matrix
from camcal_ros.sim.render import render_target

IMAGE_SIZE = (480, 360)  # (width, height): small keeps rendering, transport and detection fast
INTRINSICS = Intrinsics(fx=400.0, fy=398.0, cx=243.5, cy=177.25)
DISTORTION = Distortion("plumb_bob", (-0.11, 0.06, 4e-4, -3e-4, 0.0))
BOARD = Chessboard(cols=9, rows=6, square_size_m=0.025)  # the defaults of config/camcal.yaml

# The camera 1.2 m up, looking down and sideways at the working volume.
T_CAMERA_WORLD = invert_transform(make_transform(rodrigues_to_matrix([2.1, 0.3, -0.2]), [0.4, -0.3, 1.2]))
# For estimate_target_offset: the board 3 cm off the tracked body's origin, turned a little.
# (Without it the node assumes the board frame is the tracked frame: identity.)
T_TRACKED_TARGET_OFFSET = make_transform(rodrigues_to_matrix([0.0, 0.0, 0.1]), [0.03, -0.01, 0.005])


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # (height, width) uint8
    T_world_tracked: np.ndarray  # (4, 4)
    T_camera_target: np.ndarray  # (4, 4)


def _view(u_frac: float, v_frac: float, depth_m: float, tilt_x_deg: float, tilt_y_deg: float) -> np.ndarray:
    """T_camera_target with the board centre on pixel ``(u_frac W, v_frac H)`` at ``depth_m``."""
    width, height = IMAGE_SIZE
    K = INTRINSICS.K
    ray = np.linalg.solve(K, [u_frac * width, v_frac * height, 1.0])
    centre_camera = depth_m * ray
    R = rodrigues_to_matrix([math.radians(tilt_x_deg), 0.0, 0.0]) @ rodrigues_to_matrix(
        [0.0, math.radians(tilt_y_deg), 0.0])
    centre_target = np.array([(BOARD.cols - 1) / 2, (BOARD.rows - 1) / 2, 0.0]) * BOARD.square_size_m
    return make_transform(R, centre_camera - R @ centre_target)


# (u, v, depth, tilt about x, tilt about y): borders and corners, both tilts, two depths.
VIEW_PLAN = [
    (0.28, 0.30, 0.55, 20, -25), (0.50, 0.28, 0.60, -25, 10), (0.72, 0.30, 0.55, 15, 25),
    (0.28, 0.50, 0.50, -20, 20), (0.50, 0.50, 0.45, 25, -20), (0.72, 0.50, 0.50, -15, -25),
    (0.28, 0.70, 0.55, 25, 15), (0.50, 0.72, 0.60, -20, -15), (0.72, 0.70, 0.55, 20, -20),
    (0.40, 0.40, 0.70, 30, 0), (0.60, 0.60, 0.70, 0, 30), (0.40, 0.60, 0.40, -10, -30),
    (0.60, 0.40, 0.40, -30, 5), (0.50, 0.45, 0.65, 15, 30),
]


def make_frames(T_tracked_target: np.ndarray = np.eye(4), seed: int = 11, noise_sigma: float = 1.5) -> list[Frame]:
    """Render every planned view (noise ``noise_sigma`` grey levels, slight defocus)."""
    rng = np.random.default_rng(seed)
    T_world_camera = invert_transform(T_CAMERA_WORLD)
    frames = []
    for plan in VIEW_PLAN:
        T_camera_target = _view(*plan)
        T_world_tracked = compose(T_world_camera, T_camera_target, invert_transform(T_tracked_target))
        image = render_target(BOARD, INTRINSICS, DISTORTION, T_camera_target, IMAGE_SIZE,
                              blur_sigma_px=0.6, noise_sigma=noise_sigma, rng=rng)
        frames.append(Frame(image, T_world_tracked, T_camera_target))
    return frames
