"""Synthetic calibration scenes for the solver tests, projected with OpenCV.

Pixels come from ``cv2.projectPoints`` / ``cv2.fisheye.projectPoints``, not from
camcal's own camera model, so the solver is checked against an independent
implementation of the lens models.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from camcal_ros.core import make_transform

IMAGE_SIZE = (640, 480)
#: a webcam-like camera (distortion like the OpenCV left sample camera)
K_TRUE = np.array([[800.0, 0.0, 330.0], [0.0, 795.0, 245.0], [0.0, 0.0, 1.0]])
D_TRUE = np.array([-0.25, 0.09, 0.001, -0.0005, 0.0])


def chessboard(cols: int = 9, rows: int = 6, square_m: float = 0.03) -> np.ndarray:
    """Inner corners (cols * rows, 3) in the target frame, row-major, z = 0."""
    obj = np.zeros((cols * rows, 3))
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return obj


def project(obj, T_camera_target, K, D, fisheye=False) -> np.ndarray:
    """(N, 2) pixels of target points through OpenCV's models."""
    rvec = cv2.Rodrigues(T_camera_target[:3, :3])[0]
    tvec = T_camera_target[:3, 3]
    if fisheye:
        uv, _ = cv2.fisheye.projectPoints(obj[:, None, :], rvec, tvec, K, D)
    else:
        uv, _ = cv2.projectPoints(obj, rvec, tvec, K, D)
    return uv.reshape(-1, 2)


def random_poses(
    rng,
    n_views,
    obj,
    K=K_TRUE,
    D=D_TRUE,
    fisheye=False,
    distance_m=(0.4, 1.2),
    max_tilt_deg=40.0,
    image_size=IMAGE_SIZE,
    margin_px=5.0,
):
    """Target poses ``T_camera_target`` (list of (4, 4)) whose projections stay inside the image.

    Tilts about x and y uniform in +-``max_tilt_deg``, roll +-23 deg, board centre aimed
    at a random point of the central 60 % of the image, at ``distance_m``.
    """
    centre = obj.mean(axis=0)
    poses = []
    w, h = image_size
    while len(poses) < n_views:
        tilt = np.deg2rad(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
        R = Rotation.from_euler("xyz", [tilt[0], tilt[1], rng.uniform(-0.4, 0.4)]).as_matrix()
        z = rng.uniform(*distance_m)
        u, v = rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h
        ray = np.linalg.solve(K, [u, v, 1.0])
        T = make_transform(R, ray / ray[2] * z - R @ centre)
        uv = project(obj, T, K, D, fisheye)
        inside = (
            (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px)
            & (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px)
        )
        if inside.all():
            poses.append(T)
    return poses


def observe(rng, obj, poses, K=K_TRUE, D=D_TRUE, noise_px=0.3, fisheye=False, obj_true=None):
    """Per-view (object_points, image_points) lists with Gaussian pixel noise.

    ``obj_true`` (e.g. a warped board) is what is imaged; ``obj`` what is reported.
    """
    imaged = obj if obj_true is None else obj_true
    object_points, image_points = [], []
    for T in poses:
        uv = project(imaged, T, K, D, fisheye)
        object_points.append(obj.copy())
        image_points.append(uv + rng.normal(0.0, noise_px, uv.shape))
    return object_points, image_points


def planar_scene(rng, n_views, noise_px=0.3, K=K_TRUE, D=D_TRUE, **kwargs):
    """(object_points, image_points, poses) of a 9x6 board in ``n_views`` random poses."""
    obj = chessboard()
    poses = random_poses(rng, n_views, obj, K, D, **kwargs)
    O, I = observe(rng, obj, poses, K, D, noise_px, kwargs.get("fisheye", False))
    return O, I, poses
