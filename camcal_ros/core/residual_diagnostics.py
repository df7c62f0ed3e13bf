"""Model-error diagnostics: is there structure in the residuals, and what removes it?

A fit can have a low RMS and still be wrong where it counts: a lens model too
poor for the corners, or a board that is not flat. Pixel noise has no mean
structure; model error has. Two tests, both against the estimated noise
``sigma`` (per coordinate, pixels):

Binned mean residuals
    The residuals are binned over the image (where the corner was seen) and
    over the board (which corner it was). For a bin of ``n`` residuals with mean
    ``m`` (2,), pure noise gives ``n |m|^2 / sigma^2 ~ chi2_2``; the sum over the
    bins is ``chi2`` with ``2 B`` degrees of freedom, and its p-value says how
    likely that much mean structure is under noise alone. (The fit absorbs part
    of the noise, so the test is slightly conservative.)

Nested models (does a richer model remove it?)
    The solve is repeated, warm-started from the solution, with the board warp
    freed (mrcal's 2-parameter flex) and with the next richer lens model
    (plumb_bob -> rational_polynomial: k4..k6 at 0 are the plumb_bob model
    exactly; none -> plumb_bob). With the same inliers, the likelihood-ratio
    statistic ``(2 C_0 - 2 C_1) / sigma^2 ~ chi2_k`` (``C`` the solve's cost,
    ``k`` the added parameters) tests whether the extra parameters are needed.

Advice is given only when a test is significant (``p < SIGNIFICANCE``) *and*
the effect matters (the richer fit lowers the RMS by at least
``MIN_RMS_GAIN``): with thousands of corners, effects far below what any user
cares about are significant.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.stats import chi2

from . import bundle
from .intrinsics import DISTORTION_COEFFICIENTS

__all__ = ["SIGNIFICANCE", "MIN_RMS_GAIN", "binned_mean_residuals", "radial_profile", "diagnose_solution"]

#: p-value below which mean structure counts as significant.
SIGNIFICANCE = 1e-3
#: Relative RMS reduction a richer model must bring before it is advised.
MIN_RMS_GAIN = 0.02
#: Bins with fewer residuals carry no mean (too noisy to test).
MIN_BIN_COUNT = 5
#: Grid over the image (columns, rows) and over the board.
IMAGE_BINS = (4, 3)
BOARD_BINS = (3, 3)
#: Rings of normalised radius for the radial profile, and the factor by which the
#: outer ring's RMS must exceed the inner ring's (and the noise) to "grow outward".
RADIAL_RINGS = 4
OUTWARD_GROWTH = 1.3

#: Iterations of a nested fit at most: it starts at the present solution, and a fit
#: stopped early lowers the cost less, so the test only gets more conservative.
NESTED_ITERATIONS = 20

#: The next richer lens model, to test whether the model is too poor.
RICHER_MODEL = {"none": "plumb_bob", "plumb_bob": "rational_polynomial"}


def binned_mean_residuals(positions, residuals, extent, bins, sigma_px: float) -> dict:
    """Mean residual per bin of ``positions`` and the chi-square test of that mean structure.

    Parameters
    ----------
    positions : (N, 2) array
        Where each residual is binned (pixels, or board metres).
    residuals : (N, 2) array
        ``projected - observed``, pixels.
    extent : ((x_min, x_max), (y_min, y_max))
    bins : (columns, rows)
    sigma_px : float
        Noise per coordinate.

    Returns
    -------
    dict
        ``extent``, ``bins``; ``count`` (rows, columns); ``mean_px`` (rows, columns, 2),
        NaN in bins with fewer than :data:`MIN_BIN_COUNT`; ``chi2``, ``dof``,
        ``p_value`` of the mean structure under noise alone; ``rms_of_means_px``.
    """
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    residuals = np.asarray(residuals, dtype=float).reshape(-1, 2)
    columns, rows = int(bins[0]), int(bins[1])
    (x0, x1), (y0, y1) = extent
    ix = np.clip(((positions[:, 0] - x0) / max(x1 - x0, 1e-300) * columns).astype(int), 0, columns - 1)
    iy = np.clip(((positions[:, 1] - y0) / max(y1 - y0, 1e-300) * rows).astype(int), 0, rows - 1)
    flat = iy * columns + ix
    count = np.bincount(flat, minlength=rows * columns).astype(float)
    sums = np.stack([np.bincount(flat, residuals[:, k], minlength=rows * columns) for k in range(2)], axis=1)
    used = count >= MIN_BIN_COUNT
    mean = np.full((rows * columns, 2), math.nan)
    mean[used] = sums[used] / count[used, None]
    statistic = float(np.sum(count[used] * np.sum(mean[used] ** 2, axis=1))) / sigma_px**2 if sigma_px > 0 else math.nan
    dof = int(2 * used.sum())
    p_value = float(chi2.sf(statistic, dof)) if dof and math.isfinite(statistic) else math.nan
    rms = float(np.sqrt(np.mean(np.sum(mean[used] ** 2, axis=1)))) if used.any() else math.nan
    return {
        "extent": [[float(x0), float(x1)], [float(y0), float(y1)]],
        "bins": [columns, rows],
        "count": count.reshape(rows, columns).astype(int),
        "mean_px": mean.reshape(rows, columns, 2),
        "chi2": statistic,
        "dof": dof,
        "p_value": p_value,
        "rms_of_means_px": rms,
    }


def radial_profile(observed, residuals, centre, image_size, sigma_px: float) -> dict:
    """Residual size per ring of normalised radius (0 the principal point, 1 the farthest corner).

    Returns ``ring_edges`` (R + 1,); ``rms_px`` (R,) the per-2-D-point RMS of each
    ring and ``mean_radial_px`` (R,) its mean radial component (NaN where fewer
    than :data:`MIN_BIN_COUNT`); ``grows_outward`` (bool): the outermost
    populated ring's RMS exceeds the innermost's by :data:`OUTWARD_GROWTH` and
    the noise (``sigma_px * sqrt(2)``) by as much.
    """
    observed = np.asarray(observed, dtype=float).reshape(-1, 2)
    residuals = np.asarray(residuals, dtype=float).reshape(-1, 2)
    offset = observed - np.asarray(centre, dtype=float)
    corner = max(np.hypot(c - centre[0], r - centre[1]) for c in (0, image_size[0]) for r in (0, image_size[1]))
    radius = np.hypot(offset[:, 0], offset[:, 1])
    unit = offset / np.maximum(radius, 1e-9)[:, None]
    radial = np.einsum("nk,nk->n", residuals, unit)
    squared = np.einsum("nk,nk->n", residuals, residuals)
    edges = np.linspace(0.0, 1.0, RADIAL_RINGS + 1)
    ring = np.clip((radius / corner * RADIAL_RINGS).astype(int), 0, RADIAL_RINGS - 1)
    mean = np.full(RADIAL_RINGS, math.nan)
    rms = np.full(RADIAL_RINGS, math.nan)
    for k in range(RADIAL_RINGS):
        inside = ring == k
        if inside.sum() >= MIN_BIN_COUNT:
            mean[k] = float(radial[inside].mean())
            rms[k] = math.sqrt(float(squared[inside].mean()))
    populated = np.nonzero(np.isfinite(rms))[0]
    grows = False
    if len(populated) >= 2:
        inner, outer = rms[populated[0]], rms[populated[-1]]
        grows = bool(outer > OUTWARD_GROWTH * inner and outer > OUTWARD_GROWTH * sigma_px * math.sqrt(2.0))
    return {"ring_edges": edges, "rms_px": rms, "mean_radial_px": mean, "grows_outward": grows}


def _nested_fit(problem, solution, kind: str, loss, loss_scale, ftol: float):
    """Warm-started solve with the board warp (``"warp"``) or the richer model
    (``"model"``) freed, on the same inliers; None if not applicable."""
    state = solution.state
    if kind == "warp":
        if problem.warp_basis is not None:
            return None
        richer = replace(problem, warp_basis=bundle.warp_basis(problem.object_points, problem.mask))
    else:
        model = problem.camera.model
        if model not in RICHER_MODEL:
            return None
        new_model = RICHER_MODEL[model]
        # the present model's fixed names stay fixed (a tied fy is not fixed: build folds it)
        fixed = set(problem.camera.full_names) - set(problem.camera.free_names)
        if problem.camera.aspect_ratio is not None:
            fixed.discard("fy")
        param = bundle.CameraParameterization.build(new_model, frozenset(fixed), problem.camera.aspect_ratio)
        # the richer model with its extra coefficients at 0 is the present one exactly
        camera = np.zeros(5 + len(DISTORTION_COEFFICIENTS[new_model]))
        camera[: len(state.camera)] = state.camera
        richer = replace(problem, camera=param)
        state = replace(state, camera=camera)
    extra = richer.n_shared - problem.n_shared
    sol = bundle.solve(
        richer,
        state,
        loss=loss,
        loss_scale=loss_scale,
        max_iterations=NESTED_ITERATIONS,
        ftol=ftol,
        initial_damping=1e-6,
    )
    if not math.isfinite(sol.cost):
        return None
    return sol, extra, richer


def diagnose_solution(
    problem,
    solution,
    *,
    sigma_px: float,
    image_size: tuple[int, int],
    principal_point: tuple[float, float],
    loss: str | None,
    loss_scale: float,
    ftol: float = 1e-10,
) -> dict:
    """Binned residual maps, the nested-model tests and the advice they give (module notes).

    Parameters
    ----------
    problem, solution
        A solved :class:`bundle.PlanarBundle` or :class:`bundle.ChainBundle`.
    sigma_px : float
        Estimated noise per coordinate, pixels.
    image_size : (width, height)
    principal_point : (cx, cy)
        Centre of the radial profile, pixels.
    loss, loss_scale, ftol
        As the solve.

    Returns
    -------
    dict
        ``image`` and ``board`` (:func:`binned_mean_residuals`), ``radial``
        (:func:`radial_profile`), ``tests`` (per richer fit: ``added``, ``rms_px``
        of both fits, ``statistic``, ``dof``, ``p_value``, ``significant``) and
        ``advice`` (sentences, possibly none).
    """
    mask = problem.mask
    residuals = solution.residuals[mask]
    observed = problem.observed[mask]
    board = problem.object_points[mask][:, :2]
    width, height = image_size
    out: dict[str, Any] = {
        "sigma_px": float(sigma_px),
        "image": binned_mean_residuals(
            observed, residuals, ((-0.5, width - 0.5), (-0.5, height - 0.5)), IMAGE_BINS, sigma_px
        ),
        "board": binned_mean_residuals(
            board,
            residuals,
            ((board[:, 0].min(), board[:, 0].max()), (board[:, 1].min(), board[:, 1].max())),
            BOARD_BINS,
            sigma_px,
        ),
        "radial": radial_profile(observed, residuals, principal_point, image_size, sigma_px),
        "tests": {},
        "advice": [],
    }
    n = int(mask.sum())
    rms0 = math.sqrt(float(np.sum(residuals**2)) / max(n, 1))
    for kind, added in (("warp", "board warp"), ("model", RICHER_MODEL.get(problem.camera.model, ""))):
        fit = _nested_fit(problem, solution, kind, loss, loss_scale, ftol)
        if fit is None:
            continue
        sol, extra, _ = fit
        rms1 = math.sqrt(float(np.sum(sol.residuals[mask] ** 2)) / max(n, 1))
        statistic = max(2.0 * (solution.cost - sol.cost), 0.0) / sigma_px**2 if sigma_px > 0 else math.nan
        p_value = float(chi2.sf(statistic, extra)) if math.isfinite(statistic) else math.nan
        out["tests"][kind] = {
            "added": added,
            "parameters": extra,
            "rms_px": rms0,
            "rms_px_richer": rms1,
            "statistic": statistic,
            "dof": extra,
            "p_value": p_value,
            "significant": bool(p_value < SIGNIFICANCE and rms1 <= (1.0 - MIN_RMS_GAIN) * rms0),
        }
    # the fit that helps most is advised; the other only if it helps nearly as much
    # (a misfit of the lens partly hides as warp, and the other way round)
    significant = sorted(
        (k for k, t in out["tests"].items() if t["significant"]), key=lambda k: out["tests"][k]["rms_px_richer"]
    )
    best_gain = rms0 - out["tests"][significant[0]]["rms_px_richer"] if significant else 0.0
    for kind in significant:
        test = out["tests"][kind]
        if rms0 - test["rms_px_richer"] < 0.5 * best_gain:
            test["significant"] = False
            test["note"] = "explained by the other test's fit"
            continue
        gain = (
            f"it lowers the RMS from {rms0:.3f} to {test['rms_px_richer']:.3f} px "
            f"(likelihood-ratio p = {test['p_value']:.1e})"
        )
        if kind == "warp":
            out["advice"].append(
                f"the board is not flat: enable board warp (estimate_board_warp, --board-warp); {gain}"
            )
        elif out["radial"]["grows_outward"]:
            out["advice"].append(f"residuals grow toward the corners: try {test['added']}; {gain}")
        else:
            out["advice"].append(f"the lens model leaves structure in the residuals: try {test['added']}; {gain}")
    if (
        not out["advice"]
        and out["image"]["p_value"] < SIGNIFICANCE
        and out["image"]["rms_of_means_px"] > 0.25 * sigma_px
    ):
        out["advice"].append(
            "the residuals have a mean pattern over the image that neither board warp nor a richer model removes "
            f"(chi2 {out['image']['chi2']:.0f} on {out['image']['dof']} dof): check the corner detection and the "
            "target's dimensions"
        )
    return out
