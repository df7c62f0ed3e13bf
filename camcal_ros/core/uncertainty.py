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

Uncertain variance components
-----------------------------
``sigma_px^2 N^-1`` with the *estimated* pose sigmas plugged in treats them as
exact. A pose group's redundancy is at most ``3V``, so with few views its REML
estimate scatters widely (at 5 views and 0.05 deg it is below 1/50 of the truth
in a fifth of the scenes) and the plug-in covariance is too small exactly where
the estimate is low: at 5 views the extrinsic fell outside its 99.7 % region in
5 % of the trials, single parameters outside 3 sigma in up to 4 %. The usual
remedies fall short here (both tried): a Kenward-Roger-type correction
(Kackar-Harville term plus the plug-in bias, from the Helmert matrix) is a
local expansion that fails at the boundary ``sigma -> 0``, where the trouble
is (still 3 % outside the 99.7 % region at 5 views), and a Student-t factor
from Satterthwaite's degrees of freedom cannot make both the 1-sigma and the
3-sigma interval right once those fall below ~8 (the 1-sigma coverage of the
extrinsic's roll rose to 80 %).

:func:`pose_noise_posterior` instead integrates over the variance components.
With ``s_k = log(sigma_k / sigma_px)`` (``lambda_k = exp(-2 s_k)``) the REML
likelihood of the problem linearised at the solve, the pixel variance profiled
out, is::

    l(s) = -1/2 [(2N - P_shared) log q(s) + 6V (s_rot + s_trans) + log det N(s)]

(``q(s)`` the minimised ``r^T W r + delta^T Lambda delta`` and ``N(s)`` the
information at those prior weights). An estimated sigma gets a uniform prior
over ``[MIN, MAX]_POSE_SIGMA_*`` (density ``e^s`` in ``s``): uniform on the
standard deviation is the usual weakly informative choice for a variance
component with few groups, and unlike a uniform prior on ``log sigma`` it is
proper at 0, where the likelihood stays flat (Gelman, "Prior distributions for
variance parameters in hierarchical models", Bayesian Analysis 1(3), 2006).
The reported covariance is the posterior mean of ``(x - x_hat)(x - x_hat)^T``
about the reported estimate,
``E[theta_px(s) N(s)^-1] + E[(x_hat(s) - x_hat)(x_hat(s) - x_hat)^T]``, whose
second term is the Kackar-Harville inflation (the estimate moves with the
weights); ``theta_px(s) = sigma_px^2 q(s) / q(s_hat)`` is the pixel variance's
conditional estimate. The integral is a tensor quadrature over the estimated
``s_k``: a box bracketing each posterior where its log density has dropped by
``_POSTERIOR_DROP`` (from the solve's ``s_hat`` along each axis), trapezoid
nodes over it or, where the posterior of ``s_k`` is close to a Gaussian, Gauss-
Hermite nodes. Each node is one linearised Schur solve, batched over nodes.
The estimate itself does not change. With many views the posterior shrinks to
a point and the covariance to the plug-in one (+0.2 % std at 400 views).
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
    posterior : PoseNoisePosterior or None
        With estimated pose sigmas (a :class:`PoseNoisePrior` given): the
        integration over them, whose covariances ``covariance`` and
        ``pose_covariance`` are; None otherwise (the plug-in ``sigma^2 N^-1``).
    plugin_covariance : (P, P) array or None
        With ``posterior``: the plug-in covariance it replaced.
    """

    covariance: np.ndarray
    pose_covariance: np.ndarray | None
    sigma_px: float
    n_points: int
    n_parameters: int
    degrees_of_freedom: int
    singular: bool
    posterior: PoseNoisePosterior | None = None
    plugin_covariance: np.ndarray | None = None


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
        Y = np.matmul(ne.view_blocks()[0], V_inv)  # (V, P, 6)
        view_blocks = V_inv + np.matmul(Y.transpose(0, 2, 1), np.matmul(S_inv, Y))
    return S_inv, view_blocks, singular


def _weighted_ssr(problem, solution) -> float:
    """``r^T W r`` of the image residuals (IRLS weights), pixels^2."""
    s = np.where(problem.mask, np.einsum("vnk,vnk->vn", solution.residuals, solution.residuals), 0.0)
    return float(np.sum(solution.weights * s))


def estimate_uncertainty(
    problem,
    solution: bundle.BundleSolution,
    observed_pixel_noise_px=None,
    pose_noise_prior: PoseNoisePrior | None = None,
) -> Uncertainty:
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
    pose_noise_prior : PoseNoisePrior, optional
        With a pose prior whose sigmas were estimated: integrate the
        covariances over their posterior (:func:`pose_noise_posterior`; module
        notes) instead of plugging the estimates in.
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
    covariance = sigma2 * S_inv
    pose_covariance = sigma2 * view_blocks if view_blocks is not None else None
    posterior = None
    prior_diagonal = bundle.pose_prior_diagonal(problem)
    if prior_diagonal is not None and pose_noise_prior is not None and not singular and sigma2 > 0:
        delta = solution.state.delta if solution.state.delta is not None else np.zeros((n_views, 6))
        posterior = pose_noise_posterior(
            solution.normal_equations,
            prior_diagonal,
            delta,
            _weighted_ssr(problem, solution),
            n_points,
            sigma2,
            pose_noise_prior,
        )
    return Uncertainty(
        covariance=posterior.covariance if posterior is not None else covariance,
        pose_covariance=posterior.pose_covariance if posterior is not None else pose_covariance,
        sigma_px=math.sqrt(sigma2) if sigma2 >= 0 else math.nan,
        n_points=n_points,
        n_parameters=n_params,
        degrees_of_freedom=dof,
        singular=singular,
        posterior=posterior,
        plugin_covariance=covariance if posterior is not None else None,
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
        if self.helmert is None or self.weighted_ssr is None:
            return None
        H, q = self.helmert, np.asarray(self.weighted_ssr) / sigma_px**2
        rhs = q[estimated] - H[np.ix_(estimated, ~estimated)] @ theta[~estimated]
        try:
            theta[estimated] = np.linalg.solve(H[np.ix_(estimated, estimated)], rhs)
        except np.linalg.LinAlgError:
            return None
        return theta if np.all(np.isfinite(theta)) else None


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
    return S_inv, V_inv, np.matmul(ne.view_blocks()[0], V_inv)


def variance_components_at(
    ne: bundle.NormalEquations, lam: np.ndarray, delta: np.ndarray, ssr_px2: float, n_points: int, inverse=None
) -> VarianceComponents:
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
    n_views, n_shared = ne.view_blocks()[0].shape[:2]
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


# --------------------------------------------------------------------------- uncertain pose noise

#: Log-density drop (nats) that bounds the quadrature box of an estimated sigma:
#: beyond it lies ~1e-4 of the posterior (a Gaussian's 4.5 sigma, or the e^-10
#: tail of the uniform prior towards sigma = 0).
_POSTERIOR_DROP = 10.0
#: Trapezoid nodes per estimated sigma over its box (in log sigma): 17 keep the std
#: within 0.3 % of a 61-node rule at 5 views, where the posterior is widest.
_TRAPEZOID_NODES = 17
#: Gauss-Hermite nodes where the posterior of log sigma is close to a Gaussian:
#: its box is interior, symmetric about the estimate within this fraction, and
#: narrower than this (log sigma; a Gaussian of std < 0.32).
_HERMITE_NODES = 5
_HERMITE_ASYMMETRY = 0.25
_HERMITE_MAX_WIDTH = 2.0
#: Bracketing steps in log sigma (doubling from the first) and bisections of each end.
_BRACKET_STEPS = 0.02 * 2.0 ** np.arange(12)
_BRACKET_BISECTIONS = 4
#: A trapezoid box grows by half its width at an end holding more than this share
#: of the mass (the brackets follow the axes; a tilted posterior can reach past them).
_EDGE_MASS = 1e-4
_MAX_BOX_GROWTH = 4
#: Views x nodes per batch: keeps the (nodes, V, P, 6) arrays at a few MB.
_BATCH_VIEW_NODES = 8192


@dataclass(frozen=True)
class PoseNoisePrior:
    """Which tracked-pose sigmas were estimated, for :func:`pose_noise_posterior`.

    Attributes
    ----------
    sigma_rad, sigma_m : (float, float) or None
        Range of an estimated sigma (rotation rad, translation m; per axis),
        over which it gets a uniform prior; None for a sigma that was held.
    pixel_noise_px : float
        The pixel noise the solve's prior weights were built with
        (``lambda = pixel_noise_px^2 / sigma^2``, :mod:`bundle`).
    """

    sigma_rad: tuple[float, float] | None
    sigma_m: tuple[float, float] | None
    pixel_noise_px: float


@dataclass(frozen=True)
class PoseNoisePosterior:
    """Covariances integrated over the posterior of the estimated pose sigmas.

    Attributes
    ----------
    covariance : (P, P) array
        Posterior mean of ``(x - x_hat)(x - x_hat)^T`` of the shared parameters
        about the solve's estimate (module notes).
    pose_covariance : (V, 6, 6) array
        The same for each view's pose correction.
    sigma_rad_interval, sigma_m_interval : (2,) array or None
        2.5 % and 97.5 % posterior quantiles of an estimated sigma (rad, m);
        None for a held one.
    evaluations : int
        Linearised solves (quadrature nodes and brackets) it took.
    quadrature : (str, str)
        Rule along the rotation and translation sigma: ``"trapezoid"``,
        ``"hermite"`` (near-Gaussian posterior) or ``"held"``.
    """

    covariance: np.ndarray
    pose_covariance: np.ndarray
    sigma_rad_interval: np.ndarray | None
    sigma_m_interval: np.ndarray | None
    evaluations: int
    quadrature: tuple[str, str] = ("held", "held")


class _LinearisedPrior:
    """A pose-prior problem linearised at its solve, minimised again for other
    prior weights, many weights at a time.

    ``ne`` holds the prior ``diag(lam)``; removing it leaves the image blocks,
    and for weights ``lam'`` the minimiser of the linearised problem is one
    Schur solve, the image square sum at it
    ``|r0 + J d|^2 = ssr0 + 2 g^T d + d^T J^T W J d`` (as the variance-component
    iteration of :mod:`calibrate` computes it).
    """

    def __init__(self, ne: bundle.NormalEquations, lam: np.ndarray, delta: np.ndarray, ssr_px2: float):
        idx = np.arange(6)
        self.ne = ne
        self.W, Vb, g_views = ne.view_blocks()
        self.V_img = Vb.copy()
        self.V_img[:, idx, idx] -= lam
        self.g_img = g_views - lam * delta  # (V, 6)
        self.delta = delta
        self.ssr_px2 = float(ssr_px2)
        V, P = self.W.shape[:2]
        self.W_flat = self.W.transpose(1, 0, 2).reshape(P, 6 * V)  # (P, 6V)

    def evaluate(self, lam_pairs: np.ndarray, blocks: bool = False) -> dict:
        """Minimise at each row of ``lam_pairs`` (G, 2) (rotation, translation weights).

        Returns ``q`` (G,) the minimised ``r^T W r + delta^T Lambda delta``,
        ``logdet`` (G,) ``log det N``, ``S_inv`` (G, P, P), ``d`` (G, P) the
        shared step from the linearisation point and, with ``blocks``, the view
        blocks of ``N^-1`` (G, V, 6, 6) and the correction steps ``dv`` (G, V, 6).
        """
        ne = self.ne
        G = len(lam_pairs)
        V, P = self.W.shape[:2]
        idx = np.arange(6)
        lam = np.repeat(lam_pairs, 3, axis=1)  # (G, 6)
        Vb = np.repeat(self.V_img[None], G, axis=0)
        Vb[:, :, idx, idx] += lam[:, None, :]
        V_inv = np.linalg.inv(Vb)  # (G, V, 6, 6)
        Y = np.matmul(self.W[None], V_inv)  # (G, V, P, 6)
        Y_flat = Y.transpose(0, 2, 1, 3).reshape(G, P, 6 * V)
        S = ne.U - np.matmul(Y_flat, self.W_flat.T)
        S_inv = np.linalg.inv(S)
        g_views = self.g_img[None] + lam[:, None, :] * self.delta[None]  # (G, V, 6)
        rhs = -ne.g_shared + np.matmul(Y_flat, g_views.reshape(G, 6 * V, 1))[..., 0]
        d = np.matmul(S_inv, rhs[..., None])[..., 0]  # (G, P)
        WT_d = (d @ self.W_flat).reshape(G, V, 6)
        dv = -np.matmul(V_inv, (g_views + WT_d)[..., None])[..., 0]  # (G, V, 6)
        quad = (
            np.einsum("gp,gp->g", d @ ne.U, d)
            + 2.0 * np.einsum("gvk,gvk->g", WT_d, dv)
            + np.einsum("gvk,gvk->g", np.matmul(self.V_img[None], dv[..., None])[..., 0], dv)
        )
        ssr = self.ssr_px2 + 2.0 * (d @ ne.g_shared + np.einsum("vk,gvk->g", self.g_img, dv)) + quad
        corrected = self.delta[None] + dv
        q = np.maximum(ssr, 0.0) + np.einsum("gk,gvk->g", lam, corrected * corrected)
        sign_S, logdet_S = np.linalg.slogdet(S)
        sign_V, logdet_V = np.linalg.slogdet(Vb)
        logdet = np.where((sign_S > 0) & np.all(sign_V > 0, axis=1), logdet_S + logdet_V.sum(axis=1), np.nan)
        out = {"q": q, "logdet": logdet, "S_inv": S_inv, "d": d}
        if blocks:
            out["view_blocks"] = V_inv + np.matmul(Y.transpose(0, 1, 3, 2), np.matmul(S_inv[:, None], Y))
            out["dv"] = dv
        return out


def pose_noise_posterior(
    ne: bundle.NormalEquations,
    lam: np.ndarray,
    delta: np.ndarray,
    ssr_px2: float,
    n_points: int,
    sigma2_px: float,
    prior: PoseNoisePrior,
) -> PoseNoisePosterior | None:
    """Covariances integrated over the posterior of the estimated pose sigmas (module notes).

    Parameters
    ----------
    ne : bundle.NormalEquations
        At the solve, prior ``diag(lam)`` included (pixel units).
    lam : (6,) array
        The solve's prior diagonal (pixel^2 per rad^2, per m^2).
    delta : (V, 6) array
        The pose corrections at the solve.
    ssr_px2 : float
        ``r^T W r`` of the image residuals there, pixels^2.
    n_points : int
        Observed 2-D points.
    sigma2_px : float
        Pixel variance of the plug-in covariance (estimated or stated), px^2.
    prior : PoseNoisePrior
        Which sigmas were estimated, and their ranges.

    Returns
    -------
    PoseNoisePosterior or None
        None if no sigma was estimated or the likelihood cannot be evaluated
        (no redundancy, a perfect fit, singular blocks): keep the plug-in.
    """
    estimated = np.array([prior.sigma_rad is not None, prior.sigma_m is not None])
    n_views, n_shared = ne.view_blocks()[0].shape[:2]
    dof = 2 * n_points - n_shared
    if not estimated.any() or dof <= 0 or not sigma2_px > 0:
        return None
    family = _LinearisedPrior(ne, lam, delta, ssr_px2)
    # s = log(sigma / pixel_noise_px) of rotation and translation; s_hat the solve's
    s_hat = -0.5 * np.log(np.array([lam[0], lam[3]]))
    bounds = np.array(
        [
            np.log(np.asarray(b, dtype=float) / prior.pixel_noise_px) if b is not None else (s, s)
            for b, s in zip((prior.sigma_rad, prior.sigma_m), s_hat)
        ]
    )
    s_hat = np.clip(s_hat, bounds[:, 0], bounds[:, 1])

    def log_density(out, s):
        """REML log likelihood (pixel variance profiled out) + uniform prior in sigma."""
        with np.errstate(divide="ignore", invalid="ignore"):
            ll = -0.5 * (dof * np.log(out["q"]) + 6 * n_views * s.sum(axis=1) + out["logdet"])
        return ll + s[:, estimated].sum(axis=1)

    batch = max(1, _BATCH_VIEW_NODES // n_views)

    def evaluate(s, blocks=False):
        parts = []
        for start in range(0, len(s), batch):
            out = family.evaluate(np.exp(-2.0 * s[start : start + batch]), blocks)
            out["log_density"] = log_density(out, s[start : start + batch])
            parts.append(out)
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def integrate(nodes, log_node_weights, at_hat):
        """Weights of the nodes (G,), the shared covariance and the view blocks'
        weighted sum, accumulated a batch at a time (the per-node (V, 6, 6)
        blocks are never all held) against the largest log weight so far."""
        q_hat, d_hat, dv_hat = at_hat["q"][0], at_hat["d"][0], at_hat["dv"][0]
        log_w, covariance, pose_sum, reference = [], 0.0, 0.0, -np.inf
        for start in range(0, len(nodes), batch):
            s = nodes[start : start + batch]
            out = family.evaluate(np.exp(-2.0 * s), blocks=True)
            lw = log_density(out, s) + log_node_weights[start : start + batch]
            if not np.all(np.isfinite(lw)):
                return None
            if lw.max() > reference:
                scale = math.exp(reference - lw.max()) if np.isfinite(reference) else 0.0
                covariance, pose_sum, reference = covariance * scale, pose_sum * scale, float(lw.max())
            w = np.exp(lw - reference)
            theta = sigma2_px * out["q"] / q_hat  # the pixel variance's conditional estimate
            d, dv = out["d"] - d_hat, out["dv"] - dv_hat
            covariance = (
                covariance + np.einsum("g,gpq->pq", w * theta, out["S_inv"]) + np.einsum("g,gp,gq->pq", w, d, d)
            )
            pose_sum = (
                pose_sum
                + np.einsum("g,gvkl->vkl", w * theta, out["view_blocks"])
                + np.einsum("g,gvk,gvl->vkl", w, dv, dv)
            )
            log_w.append(lw)
        w = np.exp(np.concatenate(log_w) - reference)
        total = w.sum()
        return w / total, covariance / total, pose_sum / total

    try:
        box, n_evaluations = _bracket(evaluate, s_hat, bounds, estimated)
        if box is None:
            return None
        at_hat = evaluate(s_hat[None], blocks=True)
        if not (at_hat["q"][0] > 0 and np.isfinite(at_hat["log_density"][0])):
            return None
        lo, hi, interior = box
        for _ in range(_MAX_BOX_GROWTH + 1):
            axes = [_quadrature_nodes(a, s_hat, lo, hi, interior, estimated) for a in range(2)]
            nodes = np.stack(np.meshgrid(axes[0][0], axes[1][0], indexing="ij"), axis=-1).reshape(-1, 2)
            integrated = integrate(nodes, np.log(np.outer(axes[0][1], axes[1][1]).ravel()), at_hat)
            n_evaluations += len(nodes)
            if integrated is None:
                return None
            w, covariance, pose_covariance = integrated
            # a trapezoid box whose end still holds mass grows (unless at the prior's bound)
            grow = False
            marginals = w.reshape(len(axes[0][0]), len(axes[1][0]))
            for a in range(2):
                if not estimated[a] or axes[a][2]:
                    continue
                m = marginals.sum(axis=1 - a)
                width = hi[a] - lo[a]
                if m[0] > _EDGE_MASS and lo[a] > bounds[a, 0]:
                    lo[a], grow = max(lo[a] - 0.5 * width, bounds[a, 0]), True
                if m[-1] > _EDGE_MASS and hi[a] < bounds[a, 1]:
                    hi[a], grow = min(hi[a] + 0.5 * width, bounds[a, 1]), True
            if not grow:
                break
    except np.linalg.LinAlgError:
        return None
    intervals: list[np.ndarray | None] = []
    for a in range(2):
        if not estimated[a]:
            intervals.append(None)
            continue
        if axes[a][2]:  # Gauss-Hermite: 5 nodes say little about the tails; the moments do
            mean = float(w @ nodes[:, a])
            sd = math.sqrt(max(float(w @ (nodes[:, a] - mean) ** 2), 0.0))
            quantiles = mean + 1.959964 * sd * np.array([-1.0, 1.0])
        else:
            density = marginals.sum(axis=1 - a) / axes[a][1]
            quantiles = _marginal_quantiles(axes[a][0], density, (0.025, 0.975))
        intervals.append(prior.pixel_noise_px * np.exp(np.clip(quantiles, bounds[a, 0], bounds[a, 1])))
    return PoseNoisePosterior(
        covariance=0.5 * (covariance + covariance.T),
        pose_covariance=0.5 * (pose_covariance + pose_covariance.transpose(0, 2, 1)),
        sigma_rad_interval=intervals[0],
        sigma_m_interval=intervals[1],
        evaluations=n_evaluations,
        quadrature=(_rule(estimated[0], axes[0][2]), _rule(estimated[1], axes[1][2])),
    )


def _rule(estimated: bool, hermite: bool) -> str:
    """Quadrature rule name of one axis of :class:`PoseNoisePosterior`."""
    return "held" if not estimated else "hermite" if hermite else "trapezoid"


def _bracket(evaluate, s_hat, bounds, estimated):
    """Box ``(lo, hi, interior)`` around the posterior along each estimated axis.

    From ``s_hat`` each end steps out by doubling steps (batched, in two
    stages: most posteriors end within the first six) until the log density is
    ``_POSTERIOR_DROP`` below the best value seen on that side, then bisects to
    that crossing; an end that reaches the prior's bound stays there
    (``interior`` false). Returns ``(None, n)`` if the density cannot be
    evaluated, with ``n`` the evaluations.
    """
    sides = [(a, sign) for a in np.nonzero(estimated)[0] for sign in (1.0, -1.0)]
    n_steps = len(_BRACKET_STEPS)
    reach = [
        np.abs(np.clip(s_hat[a] + sign * _BRACKET_STEPS, bounds[a, 0], bounds[a, 1]) - s_hat[a]) for a, sign in sides
    ]
    values = [np.full(n_steps, -np.inf) for _ in sides]
    done = np.zeros(len(sides), dtype=bool)
    centre, n_evaluations = None, 0
    for stage in (slice(0, n_steps // 2), slice(n_steps // 2, n_steps)):
        todo = [j for j in range(len(sides)) if not done[j]]
        if not todo:
            break
        rows = [s_hat] if centre is None else []
        for j in todo:
            a, sign = sides[j]
            for k in range(stage.start, stage.stop):
                row = s_hat.copy()
                row[a] = s_hat[a] + sign * reach[j][k]
                rows.append(row)
        density = np.nan_to_num(evaluate(np.array(rows))["log_density"], nan=-np.inf)
        n_evaluations += len(rows)
        if centre is None:
            centre, density = density[0], density[1:]
            if not np.isfinite(centre):
                return None, n_evaluations
        for i, j in enumerate(todo):
            values[j][stage] = density[i * (stage.stop - stage.start) : (i + 1) * (stage.stop - stage.start)]
            seen = values[j][: stage.stop]
            best = np.maximum.accumulate(np.r_[centre, seen])
            at_bound = reach[j][stage.stop - 1] == reach[j][-1]
            if np.any(seen < best[:-1] - _POSTERIOR_DROP) or at_bound:
                done[j] = True
                if at_bound:  # the steps beyond are the bound itself
                    values[j][stage.stop :] = values[j][stage.stop - 1]
    inner, outer, threshold, dropped = [], [], [], []
    for j in range(len(sides)):
        best = np.maximum.accumulate(np.r_[centre, values[j]])  # best up to and including each step
        below = np.nonzero(values[j] < best[:-1] - _POSTERIOR_DROP)[0]
        if below.size:
            k = below[0]
            inner.append(reach[j][k - 1] if k else 0.0)
            outer.append(reach[j][k])
            threshold.append(best[k] - _POSTERIOR_DROP)
            dropped.append(True)
        else:
            inner.append(reach[j][-1])
            outer.append(reach[j][-1])
            threshold.append(-np.inf)
            dropped.append(False)
    inner, outer, threshold = np.array(inner), np.array(outer), np.array(threshold)
    for _ in range(_BRACKET_BISECTIONS):
        mid = 0.5 * (inner + outer)
        s = np.repeat(s_hat[None], len(sides), axis=0)
        for j, (a, sign) in enumerate(sides):
            s[j, a] = s_hat[a] + sign * mid[j]
        values = np.nan_to_num(evaluate(s)["log_density"], nan=-np.inf)
        n_evaluations += len(s)
        below = values < threshold
        outer = np.where(below, mid, outer)
        inner = np.where(below, inner, mid)
    lo, hi = s_hat.copy(), s_hat.copy()
    interior = np.zeros((2, 2), dtype=bool)  # (axis, [low end, high end])
    for j, (a, sign) in enumerate(sides):
        if sign > 0:
            hi[a], interior[a, 1] = s_hat[a] + outer[j], dropped[j]
        else:
            lo[a], interior[a, 0] = s_hat[a] - outer[j], dropped[j]
    return (lo, hi, interior), n_evaluations


def _quadrature_nodes(a, s_hat, lo, hi, interior, estimated):
    """Nodes, weights (``integral f ds ~ sum w f(s_i)``) and whether Gauss-Hermite, of axis ``a``."""
    if not estimated[a]:
        return np.array([s_hat[a]]), np.ones(1), True
    width = hi[a] - lo[a]
    symmetric = abs((hi[a] - s_hat[a]) - (s_hat[a] - lo[a])) <= _HERMITE_ASYMMETRY * width
    if interior[a].all() and width < _HERMITE_MAX_WIDTH and symmetric:
        # a Gaussian through the box ends at the drop: sd = width / (2 sqrt(2 drop))
        x, w = np.polynomial.hermite.hermgauss(_HERMITE_NODES)
        sd = width / (2.0 * math.sqrt(2.0 * _POSTERIOR_DROP))
        return 0.5 * (lo[a] + hi[a]) + math.sqrt(2.0) * sd * x, math.sqrt(2.0) * sd * w * np.exp(x * x), True
    nodes = np.linspace(lo[a], hi[a], _TRAPEZOID_NODES)
    w = np.full(_TRAPEZOID_NODES, nodes[1] - nodes[0])
    w[[0, -1]] *= 0.5
    return nodes, w, False


def _marginal_quantiles(nodes, density, quantiles):
    """Quantiles of a density known at uniform ``nodes``, log-linear between them
    (exact for the exponential and near-Gaussian tails of these posteriors)."""
    h = nodes[1] - nodes[0]
    log_f = np.log(np.maximum(density, 1e-300))
    b = np.diff(log_f) / h  # log-slope in each cell
    f0 = np.exp(log_f[:-1])
    with np.errstate(over="ignore", invalid="ignore"):
        mass = np.where(np.abs(b * h) > 1e-9, f0 * np.expm1(b * h) / np.where(b == 0.0, 1.0, b), f0 * h)
    cdf = np.r_[0.0, np.cumsum(mass)]
    out = []
    for target in np.asarray(quantiles) * cdf[-1]:
        i = int(np.clip(np.searchsorted(cdf, target) - 1, 0, len(mass) - 1))
        rest = target - cdf[i]
        if abs(b[i] * h) > 1e-9:
            x = math.log1p(max(b[i] * rest / f0[i], -1.0 + 1e-12)) / b[i]
        else:
            x = rest / f0[i]
        out.append(nodes[i] + min(max(x, 0.0), h))
    return np.array(out)
