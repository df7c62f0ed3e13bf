"""Parameter uncertainty of a solved calibration (linearised, Gaussian noise).

With residuals ``r`` (2N,), the jacobian ``J`` over all P free parameters and the
point weights ``W`` of the final (robust) iteration, the covariance of the
estimate is ``sigma^2 (J^T W J)^-1`` with ``sigma^2 = r^T W r / (2N - P)``
estimated from the residuals, or a stated detector noise. For the shared
parameters (intrinsics, distortion, warp, hand-eye transforms) the block of the
inverse is the inverse of the Schur complement ``S = U - sum W_i V_i^-1 W_i^T``
(the per-view blocks marginalised out), and each view's block is
``V_i^-1 + Y_i^T S^-1 Y_i`` with ``Y_i = W_i V_i^-1``: exactly the blocks of the
dense inverse, without forming it (see :mod:`camcal_ros.core.bundle`).

Noisy tracked poses
-------------------
When the known-pose problem models pose noise (per-view corrections ``delta_i``
with the prior ``Lambda = sigma_px^2 diag(sigma_rot^-2 I3, sigma_trans^-2 I3)``,
:mod:`camcal_ros.core.bundle`), the information matrix holds the image *and* the
prior terms, ``N = J^T W J + Lambda`` (pixel units), and ``sigma_px^2 N^-1`` is
the covariance with the pose noise propagated: what the shared parameters would
scatter by over repeated draws of pixel *and* pose noise.

:func:`variance_components` splits the residuals into three groups, image
coordinates, rotation and translation corrections, and gives each its
redundancy ``r_k = n_k - tr(N^-1 N_k)`` (``N_k`` the group's share of ``N``);
the redundancies sum to ``2N - P_shared``. ``sigma_k^2 = e_k / r_k`` (``e_k``
the group's weighted square sum) is Foerstner's (1979) iterated estimate of the
variance components, a simplified Helmert estimate that never goes negative;
:meth:`VarianceComponents.helmert_factors` solves Helmert's full equations
``sum_l [delta_kl (n_k - 2 tr(M_k)) + tr(M_k M_l)] theta_l = e_k / sigma_k^2``
(``M_k = N^-1 N_k``), which also account for how the groups share the
redundancy and converge in far fewer iterations (Koch, "Parameter estimation
and hypothesis testing in linear models", 1999, section 3.6; Foerstner 1979).
Both iterations have the REML estimate as their fixed point.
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
        Per-view block: the planar target pose, or the correction of a noisy
        tracked pose (rotation rad, translation m; see :mod:`bundle`).
    sigma_px : float
        Noise per measured coordinate used (estimated unless given), pixels.
    n_points, n_parameters, degrees_of_freedom : int
        ``degrees_of_freedom`` is ``2N - n_parameters``, plus ``6V`` pseudo-
        observations when the tracked poses carry a prior.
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


def _inverse_blocks(ne: bundle.NormalEquations):
    """``S^-1`` of the shared block, the view blocks of ``N^-1`` (or None), singular flag."""
    S, V_inv = bundle.marginal_information(ne)
    singular = False
    try:
        np.linalg.cholesky(S)
        S_inv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        S_inv = np.linalg.pinv(S)
        singular = True
    view_blocks = None
    if V_inv is not None:
        Y = np.matmul(ne.W, V_inv)  # (V, P, 6)
        view_blocks = V_inv + np.matmul(Y.transpose(0, 2, 1), np.matmul(S_inv, Y))
    return S_inv, view_blocks, singular


def _weighted_ssr(problem, solution) -> float:
    """``r^T W r`` of the image residuals (IRLS weights), pixels^2."""
    s = np.where(problem.mask, np.einsum("vnk,vnk->vn", solution.residuals, solution.residuals), 0.0)
    return float(np.sum(solution.weights * s))


def estimate_uncertainty(problem, solution: bundle.BundleSolution, observed_pixel_noise_px=None) -> Uncertainty:
    """Covariance of the shared block and of every view block at a solution.

    Parameters
    ----------
    problem : bundle.PlanarBundle or bundle.ChainBundle
        The solved problem (its mask marks the inliers).
    solution : bundle.BundleSolution
        From :func:`bundle.solve` on ``problem``.
    observed_pixel_noise_px : float, optional
        Known noise per coordinate; default: estimated from the weighted
        residuals (with a pose prior: image and prior terms over
        ``2N - P_shared``, which equals the image-only estimate once the
        variance components agree with the data, :func:`variance_components`).
        With a pose prior the covariance is ``sigma^2 N^-1`` at the prior
        weights of the solve: a stated noise scales the pose noise alike.
    """
    mask = problem.mask
    n_points = int(mask.sum())
    n_views = mask.shape[0] if problem.has_view_blocks else 0
    n_params = problem.n_shared + 6 * n_views
    has_prior = bundle.pose_prior_diagonal(problem) is not None
    dof = 2 * n_points - n_params + (6 * n_views if has_prior else 0)
    if observed_pixel_noise_px is None:
        ssr = _weighted_ssr(problem, solution) + 2.0 * bundle.pose_prior_cost(problem, solution.state)
        sigma2 = ssr / dof if dof > 0 else math.nan
    else:
        sigma2 = float(observed_pixel_noise_px) ** 2
    S_inv, view_blocks, singular = _inverse_blocks(solution.normal_equations)
    return Uncertainty(
        covariance=sigma2 * S_inv,
        pose_covariance=sigma2 * view_blocks if view_blocks is not None else None,
        sigma_px=math.sqrt(sigma2) if sigma2 >= 0 else math.nan,
        n_points=n_points,
        n_parameters=n_params,
        degrees_of_freedom=dof,
        singular=singular,
    )


@dataclass(frozen=True)
class VarianceComponents:
    """Square sums and redundancies of the residual groups of a pose-prior solve.

    Attributes
    ----------
    ssr_px2 : float
        ``r^T W r`` of the image coordinates, pixels^2.
    ssr_rotation_rad2, ssr_translation_m2 : float
        ``sum |w_i|^2`` (rad^2) and ``sum |tau_i|^2`` (m^2) of the pose corrections.
    redundancy_px, redundancy_rotation, redundancy_translation : float
        ``n_k - tr(N^-1 N_k)`` of each group (sum ``2N - P_shared``).
    helmert : (3, 3) array
        Helmert's matrix of the groups (image, rotation, translation), module notes.
    weighted_ssr : (3,) array
        ``e_k`` of each group times its weight in the solve's pixel units
        (``1, lambda_rot, lambda_trans``); over ``sigma_px^2`` it is ``e_k / sigma_k^2``.
    """

    ssr_px2: float
    ssr_rotation_rad2: float
    ssr_translation_m2: float
    redundancy_px: float
    redundancy_rotation: float
    redundancy_translation: float
    helmert: np.ndarray | None = None
    weighted_ssr: np.ndarray | None = None

    def helmert_factors(self, estimated, sigma_px: float) -> np.ndarray | None:
        """Helmert's variance factors ``theta`` (3,): ``sigma_k^2 <- theta_k sigma_k^2``.

        ``estimated`` (3 bools: image, rotation, translation) marks the groups
        whose variance is estimated; the others keep ``theta = 1``. ``sigma_px``
        is the pixel noise the solve's weights were built with. None if the
        equations are singular.
        """
        estimated = np.asarray(estimated, dtype=bool)
        theta = np.ones(3)
        if not estimated.any():
            return theta
        H, q = self.helmert, self.weighted_ssr / sigma_px**2
        rhs = q[estimated] - H[np.ix_(estimated, ~estimated)] @ theta[~estimated]
        try:
            theta[estimated] = np.linalg.solve(H[np.ix_(estimated, estimated)], rhs)
        except np.linalg.LinAlgError:
            return None
        return theta if np.all(np.isfinite(theta)) else None

    @property
    def sigma_px(self) -> float:
        """Image noise per coordinate, ``sqrt(ssr / redundancy)``, pixels."""
        return math.sqrt(self.ssr_px2 / self.redundancy_px) if self.redundancy_px > 0 else math.nan

    @property
    def sigma_rotation_rad(self) -> float:
        """Per-axis rotation noise of the tracked poses, radians."""
        r = self.redundancy_rotation
        return math.sqrt(self.ssr_rotation_rad2 / r) if r > 0 else math.nan

    @property
    def sigma_translation_m(self) -> float:
        """Per-axis translation noise of the tracked poses, metres."""
        r = self.redundancy_translation
        return math.sqrt(self.ssr_translation_m2 / r) if r > 0 else math.nan


def variance_components(problem, solution: bundle.BundleSolution) -> VarianceComponents:
    """Group square sums and redundancies at a solve with a pose prior (module notes)."""
    lam = bundle.pose_prior_diagonal(problem)
    if lam is None:
        raise ValueError("variance_components needs a problem with a pose prior (ChainBundle.pose_weight)")
    delta = solution.state.delta
    if delta is None:
        delta = np.zeros((problem.mask.shape[0], 6))
    return variance_components_at(
        solution.normal_equations, lam, delta, _weighted_ssr(problem, solution), int(problem.mask.sum())
    )


def inverse_blocks(ne: bundle.NormalEquations):
    """``(S^-1, V^-1, Y)`` of normal equations with view blocks: the inverse Schur
    complement (P, P), the inverse view blocks (V, 6, 6) and ``Y_i = W_i V_i^-1``
    (V, P, 6); pseudo-inverses where singular."""
    S, V_inv = bundle.marginal_information(ne)
    try:
        S_inv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        S_inv = np.linalg.pinv(S)
    return S_inv, V_inv, np.matmul(ne.W, V_inv)


def variance_components_at(ne: bundle.NormalEquations, lam: np.ndarray, delta: np.ndarray,
                           ssr_px2: float, n_points: int, inverse=None) -> VarianceComponents:
    """:class:`VarianceComponents` from normal equations that include the prior.

    Parameters
    ----------
    ne : bundle.NormalEquations
        ``N = J^T W J + Lambda`` in blocks (pixel units).
    lam : (6,) array
        ``diag(Lambda)``.
    delta : (V, 6) array
        The pose corrections at the solution.
    ssr_px2 : float
        ``r^T W r`` of the image residuals there.
    n_points : int
        Observed 2-D points.
    inverse : tuple, optional
        :func:`inverse_blocks` of ``ne`` if already computed.

    Notes
    -----
    ``tr(N^-1 N_rot) = lambda_rot sum_i tr([N^-1]_{w_i w_i})`` needs only the view
    blocks of ``N^-1`` (the Schur complement gives them); the image group's
    trace is the rest of ``tr(N^-1 N) = P_shared + 6V``.
    """
    n_views, n_shared = ne.W.shape[0], ne.W.shape[1]
    S_inv, V_inv, Y = inverse if inverse is not None else inverse_blocks(ne)
    SY = np.matmul(S_inv[None], Y)  # (V, P, 6)
    # view blocks of C = N^-1: C_ij = delta_ij V_i^-1 + Y_i^T S^-1 Y_j
    diag = np.diagonal(V_inv, axis1=1, axis2=2) + np.einsum("vpk,vpk->vk", Y, SY)  # (V, 6)
    share_rot = float(lam[0] * diag[:, :3].sum())
    share_trans = float(lam[3] * diag[:, 3:].sum())
    # ||C_ab||_F^2 over all view pairs (a, b: rotation, translation) without forming the
    # 6V x 6V block: sum_i ||Vinv_i[a,b]||^2 + 2 sum_i <Vinv_i[a,b], Y_i[:,a]^T S^-1 Y_i[:,b]>
    # + tr(S^-1 G_aa S^-1 G_bb), G_aa = sum_i Y_i[:,a] Y_i[:,a]^T
    cross = np.matmul(Y.transpose(0, 2, 1), SY)  # (V, 6, 6)
    local = (V_inv * (V_inv + 2.0 * cross)).reshape(n_views, 2, 3, 2, 3).sum(axis=(0, 2, 4))  # (2, 2)
    SG = [S_inv @ np.einsum("vpk,vqk->pq", Y[:, :, g], Y[:, :, g]) for g in (slice(0, 3), slice(3, 6))]
    frob = local + np.array([[np.sum(SG[a] * SG[b].T) for b in range(2)] for a in range(2)])
    lam_g = np.array([lam[0], lam[3]])
    tr_M = np.array([share_rot, share_trans])
    MM = np.outer(lam_g, lam_g) * frob  # tr(M_a M_b), a, b in (rotation, translation)
    u = n_shared + 6 * n_views
    H = np.empty((3, 3))
    n_k = np.array([2 * n_points, 3 * n_views, 3 * n_views], dtype=float)
    tr_img = u - tr_M.sum()
    tr_img_pose = tr_M - MM.sum(axis=1)  # tr(M_img M_a) = tr(M_a) - sum_b tr(M_a M_b)
    tr_img_img = u - 2.0 * tr_M.sum() + MM.sum()
    H[0, 0] = n_k[0] - 2.0 * tr_img + tr_img_img
    H[0, 1:] = H[1:, 0] = tr_img_pose
    H[1:, 1:] = MM
    H[1, 1] += n_k[1] - 2.0 * tr_M[0]
    H[2, 2] += n_k[2] - 2.0 * tr_M[1]
    ssr_rot = float(np.sum(delta[:, :3] ** 2))
    ssr_trans = float(np.sum(delta[:, 3:] ** 2))
    return VarianceComponents(
        ssr_px2=float(ssr_px2),
        ssr_rotation_rad2=ssr_rot,
        ssr_translation_m2=ssr_trans,
        redundancy_px=2 * n_points - n_shared - 6 * n_views + share_rot + share_trans,
        redundancy_rotation=3 * n_views - share_rot,
        redundancy_translation=3 * n_views - share_trans,
        helmert=H,
        # e_k / sigma_k^2 with sigma_px^2 = 1 in these pixel units and lambda = sigma_px^2 / sigma^2
        weighted_ssr=np.array([float(ssr_px2), lam[0] * ssr_rot, lam[3] * ssr_trans]),
    )
