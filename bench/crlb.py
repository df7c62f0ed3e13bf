"""Cramér–Rao lower bounds for planar and known-pose calibration, from the truth.

With i.i.d. Gaussian corner noise of ``sigma`` px per coordinate, the Fisher
information of the parameters ``theta`` is ``J^T J / sigma^2``, ``J = d uv / d theta``
evaluated at the true ``theta``; no unbiased estimator has a covariance below
``sigma^2 (J^T J)^-1``. The intrinsic block of that inverse *marginalises* the
nuisance parameters (view poses, camera pose): it is the bound for an estimator
that must estimate them too.

Parameters (columns of ``J``)
-----------------------------
camera: ``fx, fy, cx, cy`` (skew fixed at 0), then the free distortion
coefficients (``k1, k2, p1, p2``; ``k3`` fixed at 0 as in every solver here).
planar: plus 6 per view (rotation, translation of ``T_camera_target``).
known-pose: plus 6 for ``T_camera_world`` only.
known-pose with tracker noise: plus 6 per view for the tracked pose, each with a
Gaussian prior of the tracker's standard deviations (information ``1/sigma^2``).

Pose perturbations are left-multiplied small motions ``exp(d) T``; the marginal
bound on the camera parameters does not depend on how poses are parameterised.
The Jacobian blocks come from :func:`camcal_ros.core.projection.project_points`.
"""

from __future__ import annotations

import numpy as np

from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.projection import project_points

from .scene import apply

INTRINSIC_COLUMNS = ("fx", "fy", "cx", "cy")  # skew is fixed
#: Free plumb_bob coefficients (k3 fixed) and their index in CameraInfo D order.
DISTORTION_COLUMNS = (("k1", 0), ("k2", 1), ("p1", 2), ("p2", 3))
CAMERA_PARAMETERS = INTRINSIC_COLUMNS + tuple(name for name, _ in DISTORTION_COLUMNS)


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _view_blocks(P_camera: np.ndarray, intrinsics: Intrinsics, distortion: Distortion):
    """Camera-parameter block (2N, 8) and d uv / d P block (N, 2, 3) of one view."""
    _, jac = project_points(P_camera, intrinsics, distortion, return_jacobians=True)
    n = P_camera.shape[0]
    cam = np.concatenate([jac.d_intrinsics[:, :, :4], jac.d_distortion[:, :, [i for _, i in DISTORTION_COLUMNS]]], axis=2)
    return cam.reshape(2 * n, -1), jac.d_points


def _pose_block(P_camera: np.ndarray, d_points: np.ndarray) -> np.ndarray:
    """d uv / d (rotation, translation) of ``exp(d) T``: dP = -[P]x dr + dt. (2N, 6)."""
    dP = np.concatenate([-_skew(P_camera), np.broadcast_to(np.eye(3), P_camera.shape + (3,))], axis=2)  # (N, 3, 6)
    return np.einsum("nij,njk->nik", d_points, dP).reshape(-1, 6)


def planar_jacobian(intrinsics, distortion, object_points, T_camera_target) -> np.ndarray:
    """``J`` (2*V*N, 8 + 6V) of the planar problem at the truth."""
    V = len(T_camera_target)
    n = object_points.shape[0]
    n_cam = len(CAMERA_PARAMETERS)
    J = np.zeros((2 * n * V, n_cam + 6 * V))
    for v, T in enumerate(T_camera_target):
        P = apply(T, object_points)
        cam, d_points = _view_blocks(P, intrinsics, distortion)
        rows = slice(2 * n * v, 2 * n * (v + 1))
        J[rows, :n_cam] = cam
        J[rows, n_cam + 6 * v:n_cam + 6 * (v + 1)] = _pose_block(P, d_points)
    return J


def known_pose_jacobian(intrinsics, distortion, object_points, T_camera_target, with_tracked_poses=False) -> np.ndarray:
    """``J`` of the known-pose problem: camera parameters and ``T_camera_world``.

    With ``with_tracked_poses``, 6 more columns per view for a small motion of the
    tracked body (right-multiplied, in its own frame: ``dP = R_camera_target (dr x X + dt)``).
    """
    V = len(T_camera_target)
    n = object_points.shape[0]
    n_cam = len(CAMERA_PARAMETERS)
    J = np.zeros((2 * n * V, n_cam + 6 + (6 * V if with_tracked_poses else 0)))
    for v, T in enumerate(T_camera_target):
        P = apply(T, object_points)
        cam, d_points = _view_blocks(P, intrinsics, distortion)
        rows = slice(2 * n * v, 2 * n * (v + 1))
        J[rows, :n_cam] = cam
        J[rows, n_cam:n_cam + 6] = _pose_block(P, d_points)
        if with_tracked_poses:
            R = T[:3, :3]
            dP = np.concatenate([R @ -_skew(object_points), np.broadcast_to(R, (n, 3, 3))], axis=2)
            col = n_cam + 6 + 6 * v
            J[rows, col:col + 6] = np.einsum("nij,njk->nik", d_points, dP).reshape(-1, 6)
    return J


def marginal_std(J: np.ndarray, sigma_px: float, prior_information: np.ndarray | None = None,
                 n_keep: int = len(CAMERA_PARAMETERS)) -> np.ndarray:
    """CRLB standard deviations of the first ``n_keep`` parameters.

    Parameters
    ----------
    J : (M, P) jacobian at the truth, pixels per parameter unit
    sigma_px : noise std per pixel coordinate
    prior_information : optional (P,) diagonal of prior information added to ``J^T J / sigma^2``
    """
    # Column scaling keeps the inversion well conditioned (fx ~ 1e-3 px/px vs k1 ~ 1e2 px).
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    Js = J / scale
    info = Js.T @ Js / sigma_px**2
    if prior_information is not None:
        info = info + np.diag(prior_information / scale**2)
    cov = np.linalg.inv(info)
    return np.sqrt(np.diag(cov)[:n_keep]) / scale[:n_keep]


def planar_crlb(scene, sigma_px: float) -> dict:
    """CRLB std per camera parameter for the planar problem (dict name -> std)."""
    J = planar_jacobian(scene.intrinsics, scene.distortion, scene.object_points, scene.T_camera_target)
    return dict(zip(CAMERA_PARAMETERS, (float(v) for v in marginal_std(J, sigma_px))))


def known_pose_crlb(scene, sigma_px: float, tracker_sigma_t_m: float = 0.0, tracker_sigma_r_deg: float = 0.0) -> dict:
    """CRLB std per camera parameter for the known-pose problem.

    With non-zero tracker noise, the tracked poses become nuisance parameters with
    Gaussian priors: the bound for an estimator that *models* the tracker noise.
    An estimator that takes the poses as exact is not bounded by it from below in
    general (it is biased), but cannot beat it on average either.
    """
    noisy = tracker_sigma_t_m > 0 or tracker_sigma_r_deg > 0
    J = known_pose_jacobian(scene.intrinsics, scene.distortion, scene.object_points, scene.T_camera_target,
                            with_tracked_poses=noisy)
    prior = None
    if noisy:
        n_fixed = len(CAMERA_PARAMETERS) + 6
        prior = np.zeros(J.shape[1])
        # a zero std means "exact": a huge but finite information keeps the inverse defined
        sigma_r = max(np.deg2rad(tracker_sigma_r_deg), 1e-12)
        sigma_t = max(tracker_sigma_t_m, 1e-12)
        per_view = np.r_[np.full(3, 1.0 / sigma_r**2), np.full(3, 1.0 / sigma_t**2)]
        prior[n_fixed:] = np.tile(per_view, scene.n_views)
    return dict(zip(CAMERA_PARAMETERS, (float(v) for v in marginal_std(J, sigma_px, prior))))


def planar_crlb_via_bundle(scene, sigma_px: float) -> dict:
    """The same planar bound from the solver's own jacobian assembly
    (:mod:`camcal_ros.core.bundle`), as a cross-check of :func:`planar_crlb`.

    Returns an empty dict if the bundle module is not importable or its
    interface differs from the one used here.
    """
    try:
        from camcal_ros.core import bundle
    except Exception:
        return {}
    try:
        V, N = scene.n_views, scene.object_points.shape[0]
        cam = bundle.CameraParameterization.build("plumb_bob", frozenset({"skew", "k3"}))
        obj = np.broadcast_to(scene.object_points, (V, N, 3)).copy()
        problem = bundle.PlanarBundle(obj, scene.uv_true.copy(), np.ones((V, N), bool), cam)
        full = np.r_[scene.intrinsics.as_array(), scene.distortion.as_array()]
        T = np.stack(scene.T_camera_target)
        state = bundle.PlanarState(full, np.zeros(2), T[:, :3, :3].copy(), T[:, :3, 3].copy())
        r, J_shared, J_pose = problem.evaluate(state, jacobians=True)
        ne = bundle.normal_equations(r, J_shared, J_pose, np.ones((V, N)))
        S, _ = bundle.marginal_information(ne)
        std = np.sqrt(np.diag(np.linalg.inv(S))) * sigma_px
        return dict(zip(cam.free_names, (float(s) for s in std)))
    except Exception:
        return {}
