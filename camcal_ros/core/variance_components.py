"""Variance-component estimation of tracked-pose noise (research heuristics, in one place).

A known-pose calibration with noisy tracked poses has three residual groups:
image coordinates (pixel noise ``sigma_px``), the rotation and the translation
corrections of the tracked poses (``sigma_rad``, ``sigma_m`` per axis). Their
weights ``lambda_k = sigma_px^2 / sigma_k^2`` (pixel units, :mod:`bundle`) are
estimated from the data: Helmert's equations (Koch, "Parameter estimation and
hypothesis testing in linear models", 1999, section 3.6), with Foerstner's
(1979) simpler update ``sigma_k^2 = e_k / r_k`` as the fallback; both have the
REML estimate as their fixed point. The group square sums ``e_k`` and
redundancies ``r_k`` come from :func:`camcal_ros.core.uncertainty.variance_components_at`.

:func:`iterate_on_linearisation` runs that iteration on the problem linearised
at one nonlinear solve (no jacobian is evaluated); :mod:`calibrate` alternates
it with the nonlinear solve until the sigmas stop moving
(:attr:`VceTuning.max_solves`, :attr:`VceTuning.solve_rtol`).

Everything tunable is a named field of :class:`VceTuning`, whose docstring
says what each value protects against; :data:`DEFAULT_TUNING` is what the
library uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import bundle
from .uncertainty import VarianceComponents, inverse_blocks, variance_components_at

__all__ = [
    "VceTuning",
    "DEFAULT_TUNING",
    "PoseSigmaLimits",
    "POSE_SIGMA_LIMITS",
    "LinearVceOutcome",
    "iterate_on_linearisation",
    "largest_sigma_change",
]


@dataclass(frozen=True)
class PoseSigmaLimits:
    """Range an estimated tracked-pose sigma is kept in (1-sigma per axis).

    Attributes
    ----------
    min_m, min_rad : float
        Floors (metres, radians). A stated 0 becomes the floor, which keeps the
        prior weight finite, and the iteration cannot collapse an estimate to 0
        (a weight of infinity): below the floor the poses count as exact.
    max_m, max_rad : float
        Ceilings (5 cm, 2.9 deg). Beyond them the poses do not belong to the
        images (wrong frames, a wrong ``T_tracked_target``, a clock offset),
        which a bigger sigma would only hide; an estimate at the ceiling is
        flagged (``at_ceiling``) and the message says so.
    """

    min_m: float = 1e-7
    min_rad: float = 1e-7
    max_m: float = 0.05
    max_rad: float = 0.05

    @property
    def floors(self) -> np.ndarray:
        """(rotation rad, translation m)."""
        return np.array([self.min_rad, self.min_m])

    @property
    def ceilings(self) -> np.ndarray:
        """(rotation rad, translation m)."""
        return np.array([self.max_rad, self.max_m])


POSE_SIGMA_LIMITS = PoseSigmaLimits()


@dataclass(frozen=True)
class VceTuning:
    """Tuning of the variance-component iteration, each value with what it guards against.

    Attributes
    ----------
    max_solves : int
        Nonlinear solves at most (each followed by an iteration on its
        linearisation). Guards against a slow drift when a group's likelihood
        is flat: past 10 the sigmas move by less than the reported intervals.
    solve_rtol : float
        Relative change of every sigma between two solves that ends the
        alternation (1 %: far below the posterior spread of any sigma).
    linear_iterations : int
        Iterations on one linearisation at most; guards against a crawl of
        Foerstner's steps where Helmert's equations are singular.
    linear_rtol : float
        Distance to the fixed point (relative, per sigma) that ends the
        iteration on one linearisation.
    min_factor : float
        Variance factors are clipped to ``[min_factor, 1 / min_factor]`` per
        iteration. Guards against a negative Helmert factor (the REML estimate
        at 0: exact poses), which becomes a 10-fold shrink of the sigma per
        step instead of a log of a negative number.
    min_redundancy : float
        A group with less redundancy takes Foerstner's update: Helmert's row is
        ``0 = 0`` for a sigma at its floor.
    vanishing_redundancy : float
        A pose group whose redundancy falls below this while its sigma falls
        is settled: the images carry under half an observation's worth about
        it, and chasing it further towards 0 changes nothing but the iteration
        count.
    pixel_noise_guess_px : float
        Pixel noise (per coordinate) of the first solve's weights; the
        estimate replaces it after that solve. Only the start: 0.5 px is a
        typical detector's noise, within 10x of any real one.
    """

    max_solves: int = 10
    solve_rtol: float = 0.01
    linear_iterations: int = 100
    linear_rtol: float = 3e-3
    min_factor: float = 1e-2
    min_redundancy: float = 1e-2
    vanishing_redundancy: float = 0.5
    pixel_noise_guess_px: float = 0.5


DEFAULT_TUNING = VceTuning()


@dataclass(frozen=True)
class LinearVceOutcome:
    """What :func:`iterate_on_linearisation` found.

    Attributes
    ----------
    sigma_px : float
        Pixel noise per coordinate.
    sigma : (2,) array
        Rotation (rad) and translation (m) sigma per axis.
    iterations : int
    converged : bool
    components : VarianceComponents
        Square sums and redundancies at the last iteration.
    step : (d_shared (P,), d_views (V, 6))
        The step that minimises the linearised problem at the returned sigmas
        (a warm start for the next nonlinear solve).
    """

    sigma_px: float
    sigma: np.ndarray
    iterations: int
    converged: bool
    components: VarianceComponents
    step: tuple[np.ndarray, np.ndarray]


def iterate_on_linearisation(
    normal_equations: bundle.NormalEquations,
    *,
    prior_diagonal: np.ndarray,
    corrections: np.ndarray,
    image_ssr_px2: float,
    n_points: int,
    sigma_px: float,
    sigma: np.ndarray,
    estimated: np.ndarray,
    limits: PoseSigmaLimits = POSE_SIGMA_LIMITS,
    tuning: VceTuning = DEFAULT_TUNING,
) -> LinearVceOutcome:
    """Variance-component iteration on the problem linearised at a solve.

    Parameters
    ----------
    normal_equations : bundle.NormalEquations
        At the solve, with the prior ``diag(prior_diagonal)`` in the view blocks.
    prior_diagonal : (6,) array
        The solve's ``diag(Lambda)`` (pixel^2 per rad^2, per m^2).
    corrections : (V, 6) array
        The pose corrections ``delta_i`` at the solve (rad, m).
    image_ssr_px2 : float
        ``r^T W r`` of the image residuals there, pixels^2.
    n_points : int
        Observed 2-D points.
    sigma_px : float
        Pixel noise the solve was weighted with (per coordinate).
    sigma : (2,) array
        Rotation (rad) and translation (m) sigma of the solve.
    estimated : (2,) bool array
        Which of the two pose sigmas are estimated ("auto"); the others are held.

    Notes
    -----
    For other weights the linearised problem's minimiser is one Schur solve
    away, and the image square sum at it follows from the normal equations,
    ``|r0 + J d|^2 = ssr0 + 2 g^T d + d^T J^T W J d``, so no jacobian is
    evaluated. The update is Helmert's
    (:meth:`VarianceComponents.helmert_factors`): Foerstner's has the same fixed
    point but crawls (hundreds of iterations) where a pose group has little
    redundancy or its REML estimate is 0; it stays the fallback. A sigma held
    at its floor stays there (exact poses, up to the floor).
    """
    ne = normal_equations
    floors, ceilings = limits.floors, limits.ceilings
    estimated = np.asarray(estimated, dtype=bool)
    sigma = np.asarray(sigma, dtype=float)
    idx = np.arange(6)
    W, Vb_solve, g_solve = ne.view_blocks()
    Vb_img = Vb_solve.copy()
    Vb_img[:, idx, idx] -= prior_diagonal
    g_img = g_solve - prior_diagonal * corrections

    def minimise(sigma_px, sigma):
        """Prior diagonal, normal equations, inverse blocks and minimising step at these sigmas."""
        lam = np.repeat((sigma_px / sigma) ** 2, 3)
        Vb = Vb_img.copy()
        Vb[:, idx, idx] += lam
        g_views = g_img + lam * corrections
        full = bundle.NormalEquations(ne.U, ne.g_shared, W, Vb, g_views)
        inverse = inverse_blocks(full)
        S_inv, V_inv, Y = inverse
        d_shared = S_inv @ (-ne.g_shared + np.einsum("vpk,vk->p", Y, g_views))
        d_views = -np.einsum("vkl,vl->vk", V_inv, g_views + np.einsum("p,vpk->vk", d_shared, W))
        return lam, full, inverse, d_shared, d_views

    converged = False
    vc = None
    in_estimate = np.r_[True, estimated]  # the pixel noise is always estimated
    log_min = math.log(tuning.min_factor)
    damping = np.ones(3)  # exponent on Helmert's factor, halved each time it turns back
    previous_step = np.zeros(3)
    iteration = 0
    for iteration in range(1, tuning.linear_iterations + 1):  # noqa: B007 (returned after the loop)
        lam, full, inverse, d_shared, d_views = minimise(sigma_px, sigma)
        quad = (
            d_shared @ ne.U @ d_shared
            + 2.0 * float(np.einsum("p,vpk,vk->", d_shared, W, d_views))
            + float(np.einsum("vk,vkl,vl->", d_views, Vb_img, d_views))
        )
        ssr = max(image_ssr_px2 + 2.0 * (d_shared @ ne.g_shared + float(np.sum(g_img * d_views))) + quad, 0.0)
        vc = variance_components_at(full, lam, corrections + d_views, ssr, n_points, inverse)
        redundancy = np.array([vc.redundancy_px, vc.redundancy_rotation, vc.redundancy_translation])
        weighted_ssr = vc.weighted_ssr if vc.weighted_ssr is not None else np.zeros(3)
        # Foerstner's factor e_k / (r_k sigma_k^2), for groups that (nearly) lost their
        # redundancy or if Helmert's equations fail
        foerstner = np.where(redundancy > 0, weighted_ssr / sigma_px**2 / np.maximum(redundancy, 1e-300), 1.0)
        helmert = in_estimate & (redundancy > tuning.min_redundancy)
        theta = vc.helmert_factors(helmert, sigma_px)
        if theta is None:
            helmert[:] = False
            theta = foerstner
        # log factors; a negative Helmert factor (REML estimate below the present sigma,
        # possibly 0: exact poses) becomes the largest allowed decrease
        log_theta = np.log(np.clip(np.where(helmert, theta, foerstner), tuning.min_factor, 1.0 / tuning.min_factor))
        # Helmert's Newton-like step overshoots on a flat likelihood: damp it where it turns back
        damping = np.where(helmert & (log_theta * previous_step < 0), np.maximum(damping / 2.0, 1.0 / 16.0), damping)
        step = np.where(in_estimate, np.where(helmert, damping, 1.0) * log_theta, 0.0)
        step = np.clip(step, log_min, -log_min)
        previous_step = step
        new_px = sigma_px * math.exp(0.5 * step[0])
        new_sigma = np.where(estimated, np.clip(sigma * np.exp(0.5 * step[1:]), floors, ceilings), sigma)
        # distance to the fixed point: Helmert's undamped factor estimates it; Foerstner's
        # steps are a slow contraction, so where they are used the step is all there is
        distance = np.where(helmert, np.abs(np.exp(0.5 * log_theta) - 1.0), np.abs(np.exp(0.5 * step) - 1.0))
        pinned = np.r_[
            False, ((new_sigma <= floors) & (log_theta[1:] < 0)) | ((new_sigma >= ceilings) & (log_theta[1:] > 0))
        ]
        settled = np.r_[False, (redundancy[1:] < tuning.vanishing_redundancy) & (log_theta[1:] < 0)]
        change = float(np.max(np.where(in_estimate & ~pinned & ~settled, distance, 0.0)))
        sigma_px, sigma = new_px, new_sigma
        if change <= tuning.linear_rtol:
            converged = True
            break
    assert vc is not None  # linear_iterations >= 1
    _, _, _, d_shared, d_views = minimise(sigma_px, sigma)
    return LinearVceOutcome(sigma_px, sigma, iteration, converged, vc, (d_shared, d_views))


def largest_sigma_change(
    old_px: float,
    old: np.ndarray,
    new_px: float,
    new: np.ndarray,
    components: VarianceComponents,
    tuning: VceTuning = DEFAULT_TUNING,
) -> float:
    """Largest relative change of the sigmas between two solves, ignoring a pose
    group that is settled (falling with almost no redundancy left;
    :attr:`VceTuning.vanishing_redundancy`)."""
    redundancy = np.array([components.redundancy_rotation, components.redundancy_translation])
    settled = (redundancy < tuning.vanishing_redundancy) & (new <= old)
    moved = np.where(settled, 0.0, np.abs(new / old - 1.0))
    return max(abs(new_px / old_px - 1.0), float(np.max(moved)))
