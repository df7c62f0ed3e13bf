"""Cross-validated standard deviations: the grouped leave-views-out jackknife.

The formal covariance ``sigma^2 (J^T W J)^-1`` (:mod:`uncertainty`) counts pixel
noise only. On real images the estimate also moves with what the model does
not hold (board warp, model misfit, corner bias), and leaving one view out at a
time, fx, cx, cy vary 1.3-12x more than the formal 1 sigma (issue 12). The
jackknife measures that spread directly from the data.

Method
------
The used views are dealt into ``G = min(V, max_groups)`` groups (view ``i`` to
group ``i mod G``). Each group is left out in turn and the bundle adjustment
re-solved, starting from the converged solution (so each re-solve takes a few
iterations). With ``theta_g`` the shared parameters without group ``g`` and
``theta_bar`` their mean, the delete-a-group jackknife variance is (Efron &
Stein 1981; Shao & Tu, "The Jackknife and Bootstrap", 1995, section 2.1)::

    var_jack = (G - 1) / G * sum_g (theta_g - theta_bar)^2

(``G = V``: the leave-one-view-out jackknife). Rotations of the hand-eye
transforms enter as the rotation vector of ``R_g R_hat^T`` (left perturbation,
as :mod:`bundle`), so the names and units are those of ``std``.

Cost: ``G`` warm-started solves of a problem ``(G - 1) / G`` the size: at
``max_groups = 20`` about 20 x 3-10 Levenberg-Marquardt iterations. The outlier
mask and the robust loss of the final solve are kept; pose-noise weights are
held at the solve's.

What it cannot see: a bias shared by every view (a wrong square size, a
systematic corner shift) moves every ``theta_g`` alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import bundle
from .transforms import matrix_to_rodrigues

__all__ = ["CrossValidation", "jackknife", "DEFAULT_MAX_GROUPS"]

#: Groups at most (cost bound): with more views, each group holds several.
DEFAULT_MAX_GROUPS = 20
#: Fewer views than this give no cross-validated std (3 groups give a variance
#: with 2 degrees of freedom: a factor-of-3 uncertainty on sigma is worse than none).
MIN_GROUPS = 5
#: Iterations per re-solve at most (warm start: a few usually suffice).
_MAX_ITERATIONS = 50


@dataclass(frozen=True)
class CrossValidation:
    """Jackknife spread of the shared parameters.

    Attributes
    ----------
    std : dict
        Name (as ``CalibrationResult.parameter_names``) -> cross-validated
        standard deviation (same units as ``std``); NaN where a re-solve failed.
    groups : int
        Groups left out in turn (``views`` when each group is one view).
    views : int
        Views in the solve.
    failed : int
        Re-solves that did not converge to a finite solution (left out).
    reason : str
        Why ``std`` is empty, or ``""``.
    """

    std: dict
    groups: int
    views: int
    failed: int = 0
    reason: str = ""

    def to_dict(self) -> dict:
        return {
            "method": "grouped leave-views-out jackknife",
            "groups": self.groups,
            "views": self.views,
            "failed": self.failed,
            "reason": self.reason,
        }


def _shared_offsets(problem, state, reference) -> np.ndarray:
    """Shared parameters of ``state`` minus those of ``reference``, in ``problem.shared_names`` order."""
    parts = [(state.camera - reference.camera)[problem.camera.free_index]]
    if problem.warp_basis is not None:
        parts.append(state.warp - reference.warp)
    if isinstance(problem, bundle.ChainBundle):
        parts.append(matrix_to_rodrigues(state.R_A @ reference.R_A.T).reshape(3))
        parts.append(state.t_A - reference.t_A)
        if problem.estimate_B:
            parts.append(matrix_to_rodrigues(state.R_B @ reference.R_B.T).reshape(3))
            parts.append(state.t_B - reference.t_B)
    return np.concatenate(parts)


def _without_views(problem, state, keep: np.ndarray):
    """Problem and state restricted to the view rows ``keep``."""
    fields = {
        "object_points": problem.object_points[keep],
        "observed": problem.observed[keep],
        "mask": problem.mask[keep],
    }
    if problem.warp_basis is not None:
        fields["warp_basis"] = problem.warp_basis[keep]
    if isinstance(problem, bundle.ChainBundle):
        fields.update(R_X=problem.R_X[keep], t_X=problem.t_X[keep])
        if state.delta is not None:
            state = replace(state, delta=state.delta[keep])
        return replace(problem, **fields), state
    return replace(problem, **fields), replace(
        state, R_camera_target=state.R_camera_target[keep], t_camera_target=state.t_camera_target[keep]
    )


def jackknife(
    problem,
    solution: bundle.BundleSolution,
    *,
    loss: str | None,
    loss_scale: float,
    max_groups: int = DEFAULT_MAX_GROUPS,
    ftol: float = 1e-10,
) -> CrossValidation:
    """Cross-validated std of the shared parameters of a solved bundle (module notes).

    Parameters
    ----------
    problem : bundle.PlanarBundle or bundle.ChainBundle
        The solved problem (final inlier mask).
    solution : bundle.BundleSolution
        Its solution; every re-solve starts there.
    loss, loss_scale
        The robust loss of the solve.
    max_groups : int
        Groups at most (each re-solve costs about one warm-started solve).
    """
    names = problem.shared_names
    n_views = problem.mask.shape[0]
    groups = min(n_views, int(max_groups))
    if groups < MIN_GROUPS:
        return CrossValidation(
            {},
            groups,
            n_views,
            reason=f"{n_views} views: the jackknife needs at least {MIN_GROUPS} (collect more views)",
        )
    reference = solution.state
    offsets, failed = [], 0
    membership = np.arange(n_views) % groups
    for g in range(groups):
        keep = np.nonzero(membership != g)[0]
        sub_problem, sub_state = _without_views(problem, reference, keep)
        sol = bundle.solve(
            sub_problem,
            sub_state,
            loss=loss,
            loss_scale=loss_scale,
            max_iterations=_MAX_ITERATIONS,
            ftol=ftol,
            initial_damping=1e-8,
        )
        offset = _shared_offsets(problem, sol.state, reference) if math.isfinite(sol.cost) else None
        if offset is None or not np.all(np.isfinite(offset)):
            failed += 1
            continue
        offsets.append(offset)
    if len(offsets) < MIN_GROUPS:
        return CrossValidation(
            dict.fromkeys(names, math.nan),
            groups,
            n_views,
            failed,
            reason=f"{failed} of {groups} leave-out solves failed",
        )
    theta = np.array(offsets)  # (G', P)
    n = len(theta)
    variance = (n - 1) / n * np.sum((theta - theta.mean(axis=0)) ** 2, axis=0)
    return CrossValidation({name: float(math.sqrt(v)) for name, v in zip(names, variance)}, groups, n_views, failed)
