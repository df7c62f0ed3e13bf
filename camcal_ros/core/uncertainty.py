"""Parameter uncertainty of a solved calibration (linearised, Gaussian pixel noise).

With residuals ``r`` (2N,), the jacobian ``J`` over all P free parameters and the
point weights ``W`` of the final (robust) iteration, the covariance of the
estimate is ``sigma^2 (J^T W J)^-1`` with ``sigma^2 = r^T W r / (2N - P)``
estimated from the residuals, or a stated detector noise. For the shared
parameters (intrinsics, distortion, warp, hand-eye transforms) the block of the
inverse is the inverse of the Schur complement ``S = U - sum W_i V_i^-1 W_i^T``
(the per-view poses marginalised out), and each view's pose block is
``V_i^-1 + Y_i^T S^-1 Y_i`` with ``Y_i = W_i V_i^-1``: exactly the blocks of the
dense inverse, without forming it (see :mod:`camcal_ros.core.bundle`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import bundle


@dataclass(frozen=True)
class Uncertainty:
    """Covariances of a solution.

    Attributes
    ----------
    covariance : (P, P) array
        Shared parameters, in ``problem.shared_names`` order.
    pose_covariance : (V, 6, 6) array or None
        Per-view pose (rotation rad, translation m; left perturbation).
    sigma_px : float
        Noise per measured coordinate used (estimated unless given), pixels.
    n_points, n_parameters, degrees_of_freedom : int
    singular : bool
        The information matrix was singular (some parameter combination is not
        determined by the data); a pseudo-inverse was used and the std of those
        directions means nothing.
    """

    covariance: np.ndarray
    pose_covariance: np.ndarray | None
    sigma_px: float
    n_points: int
    n_parameters: int
    degrees_of_freedom: int
    singular: bool


def estimate_uncertainty(problem, solution: bundle.BundleSolution, observed_pixel_noise_px=None) -> Uncertainty:
    """Covariance of the shared block and of every pose block at a solution.

    Parameters
    ----------
    problem : bundle.PlanarBundle or bundle.ChainBundle
        The solved problem (its mask marks the inliers).
    solution : bundle.BundleSolution
        From :func:`bundle.solve` on ``problem``.
    observed_pixel_noise_px : float, optional
        Known noise per coordinate; default: estimated from the weighted residuals.
    """
    mask = problem.mask
    n_points = int(mask.sum())
    n_views = mask.shape[0] if problem.has_view_blocks else 0
    n_params = problem.n_shared + 6 * n_views
    dof = 2 * n_points - n_params
    if observed_pixel_noise_px is None:
        s = np.where(mask, np.einsum("vnk,vnk->vn", solution.residuals, solution.residuals), 0.0)
        sigma2 = float(np.sum(solution.weights * s)) / dof if dof > 0 else math.nan
    else:
        sigma2 = float(observed_pixel_noise_px) ** 2
    ne = solution.normal_equations
    S, V_inv = bundle.marginal_information(ne)
    singular = False
    try:
        np.linalg.cholesky(S)
        S_inv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        S_inv = np.linalg.pinv(S)
        singular = True
    pose_cov = None
    if V_inv is not None:
        Y = np.matmul(ne.W, V_inv)  # (V, P, 6)
        pose_cov = sigma2 * (V_inv + np.matmul(Y.transpose(0, 2, 1), np.matmul(S_inv, Y)))
    return Uncertainty(
        covariance=sigma2 * S_inv,
        pose_covariance=pose_cov,
        sigma_px=math.sqrt(sigma2) if sigma2 >= 0 else math.nan,
        n_points=n_points,
        n_parameters=n_params,
        degrees_of_freedom=dof,
        singular=singular,
    )
