"""Projection uncertainty over the image: where the calibration can be trusted.

mrcal's most useful picture (Kogan, mrcal docs, "Projection uncertainty"): for
a grid of pixels ``q``, the point seen there at a stated depth ``d`` is
projected again through the calibrated model, and the covariance of the
solution is propagated to that pixel::

    p = d * (x, y, 1)       (x, y) = undistort(q): the point, camera frame, metres
    dq = J_c dc + J_p dp    J_c = dq/d(intrinsics, distortion), J_p = dq/dp (projection.py)

``sqrt(lambda_max(Cov(dq)))`` (the worst direction, pixels) is reported per
cell. The point is not fixed in the camera frame, whose origin is itself
estimated, but in the frame the calibration defines:

- planar: mrcal's mean of the board frames. The point is mapped into each
  view's board frame and back through that view's perturbed pose ``(w_i, t_i)``
  (left perturbation, :mod:`bundle`) and averaged:
  ``dp = (1/V) sum_i (-[p - t_i]x w_i + dt_i)``. Without this the principal
  point's uncertainty, which trades against the board rotations, would show
  as several pixels everywhere;
- known poses: the world frame (``dp = -[p - t_A]x w_A + dt_A``, ``A`` =
  ``T_camera_world`` or ``T_camera_tracked``: the tracked frame).

The covariances are the formal ones (pixel noise, plus pose noise where
modelled, with the estimated sigmas plugged in): compare
``std_cross_validation`` for what else varies. The joint blocks come from the
normal equations (``Cov(c, d_i) = -S^-1 Y_i``, ``Cov(d_i, d_j) = delta_ij V_i^-1
+ Y_i^T S^-1 Y_j``, :mod:`uncertainty`).
"""

from __future__ import annotations

import math

import numpy as np

from . import bundle
from .intrinsics import Distortion, Intrinsics
from .projection import project_points, undistort_points

__all__ = ["projection_uncertainty_grid", "DEFAULT_GRID"]

#: Grid cells (columns, rows): 16 x 12 keeps a 4:3 image's cells square.
DEFAULT_GRID = (16, 12)


def _skew(p: np.ndarray) -> np.ndarray:
    """(G, 3) -> (G, 3, 3) cross-product matrices ``[p]x``."""
    out = np.zeros(p.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -p[..., 2], p[..., 1], -p[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = p[..., 2], -p[..., 1], p[..., 0]
    return out


def projection_uncertainty_grid(
    intrinsics: Intrinsics,
    distortion: Distortion,
    problem,
    solution,
    sigma2_px: float,
    image_size: tuple[int, int],
    distance_m: float,
    grid: tuple[int, int] = DEFAULT_GRID,
) -> dict:
    """Worst-direction 1-sigma reprojection uncertainty at a grid of pixels (module notes).

    Parameters
    ----------
    intrinsics, distortion
        The calibrated model.
    problem, solution
        The solved :class:`bundle.PlanarBundle` or :class:`bundle.ChainBundle`.
    sigma2_px : float
        Pixel variance per coordinate the covariance is scaled by (px^2).
    image_size : (width, height)
    distance_m : float
        Depth of the point along the optical axis (metres).
    grid : (columns, rows)

    Returns
    -------
    dict
        ``distance_m``; ``u`` (columns,) and ``v`` (rows,) the cell centres
        (pixels); ``std_px`` (rows, columns), NaN where the model cannot
        unproject the pixel (beyond the distortion's fold); ``frame`` the frame
        the point is fixed in; ``what``, a sentence saying what the figure is.
    """
    columns, rows = int(grid[0]), int(grid[1])
    width, height = image_size
    u = (np.arange(columns) + 0.5) * width / columns - 0.5
    v = (np.arange(rows) + 0.5) * height / rows - 0.5
    uu, vv = np.meshgrid(u, v)  # (rows, columns)
    pixels = np.column_stack([uu.ravel(), vv.ravel()])
    xy = undistort_points(pixels, intrinsics, distortion)
    ok = np.all(np.isfinite(xy), axis=1)
    std = np.full(len(pixels), math.nan)
    ne = solution.normal_equations
    S, V_inv = bundle.marginal_information(ne)
    S_inv = np.linalg.pinv(S)
    planar = isinstance(problem, bundle.PlanarBundle)
    frame = "mean of the board frames" if planar else "world (the known poses' frame)"
    if ok.any():
        p = float(distance_m) * np.column_stack([xy[ok], np.ones(int(ok.sum()))])  # (G, 3)
        _, jac = project_points(p, intrinsics, distortion, return_jacobians=True)
        G, P, n_cam = len(p), S.shape[0], problem.camera.n_free
        J_full = np.concatenate([jac.d_intrinsics, jac.d_distortion], axis=2)  # (G, 2, 5 + K)
        J_shared = np.zeros((G, 2, P))
        J_shared[:, :, :n_cam] = J_full @ problem.camera.select
        J_p = jac.d_points  # (G, 2, 3)
        if planar:
            state = solution.state
            n_views = len(state.t_camera_target)
            # A_i(p) = (1/V) [-[p - t_i]x, I]: (G, V, 3, 6)
            A = np.zeros((G, n_views, 3, 6))
            A[..., :3] = -_skew(p[:, None, :] - state.t_camera_target[None]) / n_views
            A[..., 3:] = np.eye(3) / n_views
            Y = np.matmul(ne.W, V_inv)  # (V, P, 6)
            B = np.einsum("vpk,gvjk->gpj", Y, A)  # sum_i Y_i A_i^T, (G, P, 3)
            cov_pp = np.einsum("gvik,vkl,gvjl->gij", A, V_inv, A) + np.einsum("gpi,pq,gqj->gij", B, S_inv, B)
            cov_cp = -np.einsum("pq,gqj->gpj", S_inv, B)  # (G, P, 3)
            JcS = np.einsum("gip,pq->giq", J_shared, S_inv)
            cov = (
                np.einsum("giq,gjq->gij", JcS, J_shared)
                + np.einsum("gip,gpk,gjk->gij", J_shared, cov_cp, J_p)
                + np.einsum("gik,gpk,gjp->gij", J_p, cov_cp, J_shared)
                + np.einsum("gik,gkl,gjl->gij", J_p, cov_pp, J_p)
            )
        else:
            # the point is fixed in the world: p moves with A's perturbation (w_A, dt_A)
            names = problem.shared_names
            first = names.index(problem.names_A[0])
            D = np.zeros((G, 3, P))
            D[:, :, first : first + 3] = -_skew(p - solution.state.t_A[None])
            D[:, :, first + 3 : first + 6] = np.eye(3)
            J = J_shared + J_p @ D
            cov = np.einsum("gip,pq,gjq->gij", J, S_inv, J)
        cov = float(sigma2_px) * cov
        half_trace = 0.5 * (cov[:, 0, 0] + cov[:, 1, 1])  # largest eigenvalue of each 2x2
        det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
        largest = half_trace + np.sqrt(np.maximum(half_trace**2 - det, 0.0))
        std[ok] = np.sqrt(np.maximum(largest, 0.0))
    return {
        "distance_m": float(distance_m),
        "u": u,
        "v": v,
        "std_px": std.reshape(rows, columns),
        "frame": frame,
        "what": (
            f"worst-direction 1-sigma reprojection uncertainty (px) of a point {distance_m:.3g} m in front of the "
            f"camera, fixed in the {frame}, from the formal covariance"
        ),
    }
