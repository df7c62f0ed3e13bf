"""With few views the estimated tracked-pose noise is itself uncertain, and the
reported std says so.

The pose sigmas of ``pose_sigma_m/rad="auto"`` are REML estimates from at most
3V redundant pose coordinates each. Plugged in as if exact they made the
covariance too small at 5 views (truth outside 3 sigma in ~1-3 % of the
(trial, parameter) pairs, extrinsic outside its 99.7 % ellipsoid in ~5 % of the
trials); the covariance is now integrated over their posterior
(:func:`camcal_ros.core.uncertainty.pose_noise_posterior`). These tests check
the coverage where it matters, that nothing changes with many views, and the
quadrature against a dense, independent evaluation of the same integral.
"""

from __future__ import annotations

import json
import functools
import math

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from scipy.spatial.transform import Rotation
from test_uncertainty import POSE_NAMES, T_CAMERA_WORLD, noisy_pose_scene, perturb_poses

from camcal_ros.core import calibrate as _core
from camcal_ros.core.calibrate import MAX_POSE_SIGMA_M, MAX_POSE_SIGMA_RAD, MIN_POSE_SIGMA_M, MIN_POSE_SIGMA_RAD
from camcal_ros.core.uncertainty import estimate_uncertainty

# These Monte Carlos check the formal covariance; the jackknife, model check and projection
# grid each result also carries (cross_validate=True) are tested in test_calibrate_*.py.
calibrate_known_poses = functools.partial(_core.calibrate_known_poses, cross_validate=False)

TRUTH = dict(fx=800.0, fy=795.0, cx=330.0, cy=245.0, k1=-0.25, k2=0.09)
NAMES = list(TRUTH) + POSE_NAMES
CHI2_6_997 = 20.06  # chi2_6 quantile at 0.997
AUTO = dict(pose_sigma_m="auto", pose_sigma_rad="auto")


def errors_of(result):
    """(12,) errors of fx, fy, cx, cy, k1, k2 and T_camera_world (left perturbation)."""
    values = dict(zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()))
    values.update(result.distortion.as_dict())
    T = result.T_camera_world
    rotation = Rotation.from_matrix(T[:3, :3] @ T_CAMERA_WORLD[:3, :3].T).as_rotvec()
    return np.r_[[values[n] - TRUTH[n] for n in TRUTH], rotation, T[:3, 3] - T_CAMERA_WORLD[:3, 3]]


def coverage(errors, covariances, index):
    """Per-parameter |z| < 1 and < 3 fractions (12,) and the 6-dof chi-square coverage."""
    std = np.sqrt(np.array([np.diag(c)[index] for c in covariances]))
    z = np.abs(errors / std)
    pose = index[6:]
    maha2 = [e[6:] @ np.linalg.solve(c[np.ix_(pose, pose)], e[6:]) for e, c in zip(errors, covariances)]
    return np.mean(z < 1, axis=0), np.mean(z < 3, axis=0), np.mean(np.array(maha2) < CHI2_6_997)


@pytest.mark.slow  # 25 s on the 2-core machine (full suite, --durations)
def test_five_views_std_is_honest_with_estimated_pose_noise():
    """300 scenes of 5 views (new geometry, pixel and pose noise each time), 0.3 px,
    0.5 mm / 0.05 deg. An honest std puts 99.7 % within 3 sigma, 68.3 % within 1
    sigma. Measured on these trials: integrated 0.987 / 0.998 / 0.990 / 0.72 (chi2
    of the extrinsic / pooled 3 sigma / worst parameter's 3 sigma / pooled 1 sigma),
    plug-in 0.943 / 0.992 / 0.963 / 0.67. Tolerances: the chi-square fraction's
    binomial std at 300 trials is 0.003 at 99.7 %, so 0.975 is 7 std below it
    (and 2.5 above the plug-in); the pooled 3-sigma fraction of 3600 correlated
    pairs has a std of ~0.0015, 0.995 is 1.5 below 0.997; the worst of 12
    parameters (std 0.003 each) must reach 0.98. At 5 views the integrated std
    is slightly conservative (a uniform prior keeps some mass on pose noise the
    images cannot rule out): the 1-sigma fraction may reach 0.76, not beyond."""
    rng = np.random.default_rng(61)
    obj = chessboard(9, 6, 0.025)
    sigma_m, sigma_rad = 0.5e-3, math.radians(0.05)
    errors, integrated, plugin, inside = [], [], [], []
    for _ in range(300):
        poses = random_poses(rng, 5, obj)
        T_world_tracked = [np.linalg.inv(T_CAMERA_WORLD) @ T for T in poses]
        O, clean = observe(rng, obj, poses, noise_px=0.0)
        I = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean]
        result = calibrate_known_poses(
            O, I, perturb_poses(rng, T_world_tracked, sigma_m, sigma_rad), IMAGE_SIZE, fix="k3", **AUTO
        )
        errors.append(errors_of(result))
        integrated.append(result.covariance)
        p = result.problem
        plugin.append(estimate_uncertainty(p.bundle, p.solution, p.pixel_noise_px).covariance)
        vc = result.variance_components
        inside.append(
            [
                vc["pose_sigma_rad_interval"][0] <= sigma_rad <= vc["pose_sigma_rad_interval"][1],
                vc["pose_sigma_m_interval"][0] <= sigma_m <= vc["pose_sigma_m_interval"][1],
            ]
        )
    index = [result.parameter_names.index(n) for n in NAMES]
    errors = np.array(errors)
    within1, within3, chi2 = coverage(errors, integrated, index)
    assert chi2 >= 0.975, chi2
    assert within3.mean() >= 0.995 and within3.min() >= 0.98, within3
    assert 0.64 <= within1.mean() <= 0.76, within1
    # the same solves with the estimated sigmas plugged in fall short: the scene is one
    # where the correction matters (and the estimates are the same: only std changed)
    _, plugin3, plugin_chi2 = coverage(errors, plugin, index)
    assert plugin_chi2 < 0.97 and plugin3.mean() < within3.mean(), (plugin_chi2, plugin3)
    # the reported 95 % intervals of the pose sigmas hold the truth about as often
    # (credible intervals under a uniform prior; binomial std 0.013)
    assert np.all(np.mean(inside, axis=0) >= 0.9), np.mean(inside, axis=0)


def test_with_many_views_the_integration_changes_nothing():
    """The posterior of the pose sigmas narrows like 1/sqrt(views): at 100 views the
    integrated std is the plug-in one within 1 %, at 20 within 10 %, while at 5
    views it can be far wider (the 5-view scenes of the Monte-Carlo: up to 2x)."""
    rng = np.random.default_rng(62)
    inflation = {}
    for n_views in (5, 20, 100):
        O, clean, X = noisy_pose_scene(rng, n_views=n_views)
        I = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean]
        result = calibrate_known_poses(
            O, I, perturb_poses(rng, X, 0.5e-3, math.radians(0.05)), IMAGE_SIZE, fix="k3", **AUTO
        )
        p = result.problem
        plugin = estimate_uncertainty(p.bundle, p.solution, p.pixel_noise_px)
        ratio = np.sqrt(np.diag(result.covariance) / np.diag(plugin.covariance))
        assert np.all(ratio >= 1.0 - 1e-9), ratio  # integrating over the sigmas only adds
        assert result.variance_components["std_inflation"] == pytest.approx(ratio.max(), rel=1e-12)
        inflation[n_views] = ratio.max()
        # the kept problem recomputes the same covariance; the JSON report carries the summary
        np.testing.assert_allclose(p.uncertainty().covariance, result.covariance, rtol=1e-12)
        report = json.loads(json.dumps(result.to_dict()))["variance_components"]
        assert report["std_inflation"] == pytest.approx(ratio.max())
        lo, hi = report["pose_sigma_m_interval"]
        assert (
            lo < result.pose_sigma_m < hi
            and report["pose_sigma_rad_interval"][0] < report["pose_sigma_rad_interval"][1]
        )
    assert inflation[100] < 1.01 and inflation[20] < 1.1 and inflation[5] > inflation[20], inflation


def dense_posterior(result, estimated, half_width=(14.0, 5.0), step=0.08):
    """The posterior covariance of the module notes, from the dense normal matrix on a
    fine trapezoid grid (independent of the batched Schur code): returns
    (covariance, s-grid weights, s nodes)."""
    problem, solution = result.problem.bundle, result.problem.solution
    ne = solution.normal_equations
    V, P = ne.W.shape[:2]
    n = P + 6 * V
    lam_used = np.repeat(problem.pose_weight, 3)
    N_img = np.zeros((n, n))
    N_img[:P, :P] = ne.U
    for i in range(V):
        v = slice(P + 6 * i, P + 6 * i + 6)
        N_img[:P, v], N_img[v, :P], N_img[v, v] = ne.W[i], ne.W[i].T, ne.Vb[i] - np.diag(lam_used)
    delta0 = solution.state.delta.ravel()
    g = np.r_[ne.g_shared, (ne.g_views - lam_used * solution.state.delta).ravel()]  # image gradient
    r2 = np.where(problem.mask, np.einsum("vnk,vnk->vn", solution.residuals, solution.residuals), 0.0)
    ssr0 = float(np.sum(r2 * solution.weights))
    dof = 2 * result.n_points - P
    sigma_w = result.problem.pixel_noise_px
    s_hat = -0.5 * np.log(problem.pose_weight)
    ranges = np.array([[MIN_POSE_SIGMA_RAD, MAX_POSE_SIGMA_RAD], [MIN_POSE_SIGMA_M, MAX_POSE_SIGMA_M]])
    bounds = np.log(ranges / sigma_w)
    axes = [
        np.arange(max(s_hat[a] - half_width[0], bounds[a, 0]), min(s_hat[a] + half_width[1], bounds[a, 1]), step)
        if estimated[a]
        else s_hat[a : a + 1]
        for a in range(2)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)

    def solve(S):
        """Minimiser, q, log density, [N^-1]_ss and step at each row of S (G, 2)."""
        lam = np.tile(np.repeat(np.exp(-2.0 * S), 3, axis=1), V)  # (G, 6V) prior diagonal
        N = np.repeat(N_img[None], len(S), axis=0)
        N[:, np.arange(P, n), np.arange(P, n)] += lam
        z = -np.linalg.solve(N, (g + np.c_[np.zeros((len(S), P)), lam * delta0])[..., None])[..., 0]
        zd = delta0 + z[:, P:]
        q = ssr0 + 2 * z @ g + np.einsum("gi,ij,gj->g", z, N_img, z) + np.einsum("gi,gi->g", lam * zd, zd)
        log_density = -0.5 * (dof * np.log(q) + 6 * V * S.sum(axis=1) + np.linalg.slogdet(N)[1])
        return q, log_density + S[:, estimated].sum(axis=1), np.linalg.inv(N)[:, :P, :P], z[:, :P]

    q_hat, _, _, z_hat = solve(s_hat[None])
    logs, covs, steps = [], [], []
    for chunk in np.array_split(grid, max(1, len(grid) // 400)):
        q, ld, C, z = solve(chunk)
        logs.append(ld)
        covs.append(result.sigma_px**2 * (q / q_hat)[:, None, None] * C)
        steps.append(z - z_hat)
    logs, covs, steps = np.concatenate(logs), np.concatenate(covs), np.concatenate(steps)
    w = np.exp(logs - logs.max())
    w /= w.sum()
    cov = np.einsum("g,gpq->pq", w, covs) + np.einsum("g,gp,gq->pq", w, steps, steps)
    return cov, w, grid


@pytest.mark.parametrize("case", ["both, 5 views", "rotation only, near Gaussian"])
def test_posterior_covariance_matches_a_dense_quadrature(case):
    """The batched quadrature (17 trapezoid nodes, or 5 Gauss-Hermite nodes where the
    posterior of log sigma is near Gaussian) against a dense evaluation of the same
    integral on a grid 0.08 wide in log sigma: std within 1 %, the covariance's
    correlations within 0.01, the ends of the 95 % intervals of the sigmas within
    15 % (0.14 in log sigma, a fraction of the 17-node rule's spacing of ~0.7 where
    the posterior reaches down to sigma = 0)."""
    rng = np.random.default_rng(63)
    if case == "both, 5 views":
        O, clean, X = noisy_pose_scene(rng, n_views=5)
        options, estimated, rules = AUTO, np.array([True, True]), ("trapezoid", "trapezoid")
        noise = (0.5e-3, math.radians(0.05))
    else:
        O, clean, X = noisy_pose_scene(rng, n_views=20)
        options, estimated = dict(pose_sigma_m=2e-3, pose_sigma_rad="auto"), np.array([True, False])
        rules = ("hermite", "held")
        noise = (2e-3, math.radians(0.2))
    I = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean]
    result = calibrate_known_poses(O, I, perturb_poses(rng, X, *noise), IMAGE_SIZE, fix="k3", **options)
    posterior = result.problem.uncertainty().posterior
    assert posterior.quadrature == rules  # the rule the case is meant to exercise
    dense, w, grid = dense_posterior(result, estimated)
    std, std_dense = np.sqrt(np.diag(result.covariance)), np.sqrt(np.diag(dense))
    np.testing.assert_allclose(std, std_dense, rtol=0.01)
    correlation = result.covariance / np.outer(std, std)
    np.testing.assert_allclose(correlation, dense / np.outer(std_dense, std_dense), atol=0.01)
    assert np.all(std > np.sqrt(np.diag(result.problem.uncertainty(None).plugin_covariance)))
    for a, interval in ((0, posterior.sigma_rad_interval), (1, posterior.sigma_m_interval)):
        if not estimated[a]:
            assert interval is None
            continue
        order = np.argsort(grid[:, a])
        cdf = np.cumsum(w[order])
        quantiles = np.exp(np.interp([0.025, 0.975], cdf, grid[order, a])) * result.problem.pixel_noise_px
        np.testing.assert_allclose(interval, quantiles, rtol=0.15)
