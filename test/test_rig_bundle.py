"""The rig bundles' analytic jacobians against central differences of their residuals.

A wrong column would not stop the solver (Levenberg-Marquardt still descends
slowly) but it makes every reported sigma wrong, so each block is checked.
Tolerance: central differences with step 1e-6 agree to ~1e-6 relative; 1e-4
of the largest entry leaves room for the distortion's curvature.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from camcal_ros.core.bundle import CameraParameterization
from camcal_ros.core.rig import relative_pose_jacobian
from camcal_ros.core.rig_bundle import RigChainBundle, RigChainState, RigPlanarBundle, RigPlanarState
from camcal_ros.core.transforms import invert_transform, make_transform, matrix_to_rodrigues, rodrigues_to_matrix
from camcal_ros.sim import rig as simrig


def _numeric_jacobian(problem, state, n_shared: int, n_view: int, step: float = 1e-6) -> np.ndarray:
    """d residuals / d (shared, view) by central differences of ``retract``."""
    r0, _ = problem.evaluate(state, jacobians=False)
    V = r0.shape[0]
    cols = []
    for j in range(n_shared + n_view):
        out = []
        for sign in (1.0, -1.0):
            d_shared = np.zeros(n_shared)
            d_views = np.zeros((V, max(n_view, 1)))[:, :n_view]
            if j < n_shared:
                d_shared[j] = sign * step
            else:
                d_views[:, j - n_shared] = sign * step
            r, _ = problem.evaluate(problem.retract(state, d_shared, d_views if n_view else None), jacobians=False)
            out.append(r)
        cols.append((out[0] - out[1]) / (2 * step))
    return np.stack(cols, axis=-1)


def _assert_close(J, J_num, mask):
    J = np.where(mask[..., None, None], J, 0.0)
    J_num = np.where(mask[..., None, None], J_num, 0.0)
    scale = np.abs(J_num).max()
    assert np.abs(J - J_num).max() <= 1e-4 * scale


def test_planar_rig_jacobian_matches_central_differences():
    rng = np.random.default_rng(3)
    scene = simrig.three_camera_rig(overlapping=False)
    views = simrig.planar_observations(scene, 6, rng, noise_px=0.0, require_all=False)
    K, N = 3, len(scene.target.object_points)
    V = len(views.T_cam0_target)
    obj = np.zeros((V, K * N, 3))
    img = np.zeros((V, K * N, 2))
    mask = np.zeros((V, K * N), dtype=bool)
    for k in range(K):
        for i in range(V):
            if views.object_points[k][i] is not None:
                obj[i, k * N : (k + 1) * N] = views.object_points[k][i]
                img[i, k * N : (k + 1) * N] = views.image_points[k][i]
                mask[i, k * N : (k + 1) * N] = True
    assert not mask.all()  # some cameras miss some views: the masked rows are exercised
    params = (
        CameraParameterization.build("plumb_bob", frozenset({"skew"})),
        CameraParameterization.build(
            "plumb_bob", frozenset(("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"))
        ),
        CameraParameterization.build("plumb_bob", frozenset({"skew"}), aspect_ratio=1.002),
    )
    problem = RigPlanarBundle(obj, img, mask, params, scene.names)
    T_k0 = [invert_transform(scene.T_cam0_camk(k)) for k in range(K)]
    state = RigPlanarState(
        tuple(np.concatenate([c.intrinsics.as_array(), c.distortion.as_array()]) for c in scene.cameras),
        np.stack([T[:3, :3] for T in T_k0]),
        np.stack([T[:3, 3] for T in T_k0]),
        np.stack([T[:3, :3] for T in views.T_cam0_target]),
        np.stack([T[:3, 3] for T in views.T_cam0_target]),
    )
    r, J = problem.evaluate(state)
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(J))
    _assert_close(J, _numeric_jacobian(problem, state, problem.n_shared, 6), mask)
    assert len(problem.shared_names) == problem.n_shared


@pytest.mark.parametrize("pose_noise", [False, True])
@pytest.mark.parametrize("camera_on_tracked", [False, True])
def test_known_pose_rig_jacobian_matches_central_differences(camera_on_tracked, pose_noise):
    """With pose noise modelled each observation also has the 6 columns of its
    tracked-pose correction, checked at a nonzero correction (the exact SO(3)
    left jacobian matters there)."""
    rng = np.random.default_rng(4)
    scene = simrig.non_overlapping_pair()
    views = simrig.known_pose_observations(scene, 4, rng, noise_px=0.0, camera_on_tracked=camera_on_tracked)
    rows = [(k, j) for k in range(2) for j in range(4)]
    obj = np.stack([views.object_points[k][j] for k, j in rows])
    img = np.stack([views.image_points[k][j] for k, j in rows])
    X = np.stack([views.T_world_tracked[k][j] for k, j in rows])
    if camera_on_tracked:
        X = np.stack([invert_transform(T) for T in X])
    params = tuple(CameraParameterization.build("plumb_bob", frozenset({"skew"})) for _ in range(2))
    problem = RigChainBundle(
        obj,
        img,
        np.ones(obj.shape[:2], dtype=bool),
        np.array([k for k, _ in rows]),
        X[:, :3, :3],
        X[:, :3, 3],
        params,
        scene.names,
        pose_weight=np.array([1e6, 1e5]) if pose_noise else None,
        X_is_inverse=camera_on_tracked,
    )
    A = [invert_transform(c.T_base_camera) for c in scene.cameras]
    delta = np.zeros((len(rows), 6)) if pose_noise else None
    state = RigChainState(
        tuple(np.concatenate([c.intrinsics.as_array(), c.distortion.as_array()]) for c in scene.cameras),
        np.stack([T[:3, :3] for T in A]),
        np.stack([T[:3, 3] for T in A]),
        views.T_offset[:3, :3],
        views.T_offset[:3, 3],
        delta,
    )
    r, J = problem.evaluate(state)
    # noise-free observations at the true state (no correction): the residuals vanish
    assert np.abs(r).max() < 1e-9
    if pose_noise:
        state = dataclasses.replace(state, delta=rng.normal(0.0, [0.01] * 3 + [0.002] * 3, (len(rows), 6)))
        r, J = problem.evaluate(state)
        assert J.shape[-1] == problem.n_shared + 6 and np.abs(r).max() > 0.1
    _assert_close(J, _numeric_jacobian(problem, state, problem.n_shared, problem.n_view), problem.mask)


def test_relative_pose_jacobian_matches_central_differences():
    rng = np.random.default_rng(5)
    A0 = make_transform(rodrigues_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    Ak = make_transform(rodrigues_to_matrix(rng.normal(size=3)), rng.normal(size=3))

    def error(d0, dk):
        B0 = make_transform(rodrigues_to_matrix(d0[:3]) @ A0[:3, :3], A0[:3, 3] + d0[3:])
        Bk = make_transform(rodrigues_to_matrix(dk[:3]) @ Ak[:3, :3], Ak[:3, 3] + dk[3:])
        T, T_ref = B0 @ invert_transform(Bk), A0 @ invert_transform(Ak)
        return np.concatenate([matrix_to_rodrigues(T[:3, :3] @ T_ref[:3, :3].T), T[:3, 3] - T_ref[:3, 3]])

    J0, Jk = relative_pose_jacobian(A0, Ak)
    h = 1e-6
    eye = np.eye(6)
    num0 = np.stack([(error(h * e, 0 * e) - error(-h * e, 0 * e)) / (2 * h) for e in eye], axis=1)
    numk = np.stack([(error(0 * e, h * e) - error(0 * e, -h * e)) / (2 * h) for e in eye], axis=1)
    np.testing.assert_allclose(J0, num0, atol=1e-7)
    np.testing.assert_allclose(Jk, numk, atol=1e-7)
