"""The reported uncertainty is honest: it predicts the actual scatter of the estimates.

Monte-Carlo design: the poses are fixed, only the pixel noise (sigma = 0.3 px)
is redrawn (and, for tracked poses with noise, the pose errors), so every trial
is a draw from the distribution the linearised covariance describes. For a
parameter whose error is Gaussian with the reported standard deviation,
|error| < 1 sigma holds with p = 0.683 and < 3 sigma with p = 0.997. With 200
trials the within-1-sigma fraction has a binomial standard deviation of 0.033,
so [0.58, 0.78] is a +-3-sigma band; the within-3-sigma fraction falls below
0.95 with probability < 1e-9 for an honest std.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from scipy.spatial.transform import Rotation

from camcal_ros.core import bundle, make_transform
from camcal_ros.core import calibrate as _core
from camcal_ros.core.transforms import rodrigues_to_matrix
from camcal_ros.core.uncertainty import variance_components

# These Monte Carlos check the formal covariance; the jackknife, model check and projection
# grid each result also carries (cross_validate=True) are tested in test_calibrate_*.py.
calibrate_known_poses = functools.partial(_core.calibrate_known_poses, cross_validate=False)
calibrate_planar = functools.partial(_core.calibrate_planar, cross_validate=False)

T_CAMERA_WORLD = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [0.1, -0.05, 0.3])
POSE_NAMES = [f"T_camera_world.{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz")]

TRUTH = dict(fx=800.0, fy=795.0, cx=330.0, cy=245.0, k1=-0.25, k2=0.09, p1=0.001, p2=-0.0005)


def values_of(result):
    values = dict(zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array()))
    values.update(result.distortion.as_dict())
    return values


def check_coverage(z: dict):
    for name, scores in z.items():
        scores = np.abs(np.array(scores))
        within1, within3 = np.mean(scores < 1.0), np.mean(scores < 3.0)
        assert within3 >= 0.95, (name, within3)
        assert 0.58 <= within1 <= 0.78, (name, within1)


def test_planar_std_is_honest():
    rng = np.random.default_rng(40)
    obj = chessboard()
    poses = random_poses(rng, 10, obj)
    clean = observe(rng, obj, poses, noise_px=0.0)
    z = {name: [] for name in TRUTH}
    for _ in range(200):
        I = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean[1]]
        result = calibrate_planar(clean[0], I, IMAGE_SIZE, fix="k3")
        values = values_of(result)
        for name, true in TRUTH.items():
            z[name].append((values[name] - true) / result.std[name])
    check_coverage(z)


def test_known_pose_std_is_honest():
    rng = np.random.default_rng(41)
    obj = chessboard()
    T_camera_world = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [0.1, -0.05, 0.3])
    poses = random_poses(rng, 10, obj)
    T_world_tracked = [np.linalg.inv(T_camera_world) @ T for T in poses]  # target = tracked frame
    clean = observe(rng, obj, poses, noise_px=0.0)
    names = list(TRUTH) + [f"T_camera_world.{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz")]
    z = {name: [] for name in names}
    for _ in range(200):
        I = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean[1]]
        result = calibrate_known_poses(clean[0], I, T_world_tracked, IMAGE_SIZE, fix="k3")
        values = values_of(result)
        T = result.T_camera_world
        values.update(zip(names[8:11], Rotation.from_matrix(T[:3, :3] @ T_camera_world[:3, :3].T).as_rotvec()))
        values.update(zip(names[11:], T[:3, 3] - T_camera_world[:3, 3]))
        truth = dict(TRUTH, **{n: 0.0 for n in names[8:]})
        for name in names:
            z[name].append((values[name] - truth[name]) / result.std[name])
    check_coverage(z)


def dense_jacobian(problem, state):
    """The full (2N, P + 6V) jacobian of a planar problem as one dense matrix."""
    _, J = problem.evaluate(state, True)
    V, N, _, T = J.shape
    P = problem.n_shared
    mask = np.repeat(problem.mask, 2, axis=1)  # (V, 2N)
    rows = []
    for v in range(V):
        block = np.zeros((2 * N, P + 6 * V))
        Jv = J[v].reshape(2 * N, T)
        block[:, :P] = Jv[:, :P]
        block[:, P + 6 * v : P + 6 * v + 6] = Jv[:, P:]
        rows.append(block[mask[v]])
    return np.vstack(rows)


def test_schur_marginal_equals_the_dense_inverse():
    rng = np.random.default_rng(42)
    obj = chessboard()
    poses = random_poses(rng, 6, obj)
    O, I = observe(rng, obj, poses)
    O[2], I[2] = O[2][:30], I[2][:30]  # padding and masks must not change anything
    result = calibrate_planar(O, I, IMAGE_SIZE, estimate_board_warp=True)
    problem, solution = result.problem.bundle, result.problem.solution
    J = dense_jacobian(problem, solution.state)
    P = problem.n_shared
    assert J.shape == (result.n_points * 2, result.n_parameters)
    residuals = solution.residuals[problem.mask].ravel()
    sigma2 = residuals @ residuals / (J.shape[0] - J.shape[1])
    full = sigma2 * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(result.covariance, full[:P, :P], rtol=1e-6)
    assert result.sigma_px**2 == pytest.approx(sigma2, rel=1e-12)
    rot = [np.sqrt(np.trace(full[P + 6 * v : P + 6 * v + 3, P + 6 * v : P + 6 * v + 3])) for v in range(6)]
    np.testing.assert_allclose(result.pose_std["rotation_rad"], rot, rtol=1e-6)
    np.testing.assert_allclose([result.std[n] for n in result.parameter_names], np.sqrt(np.diag(result.covariance)))
    assert np.allclose(result.covariance, result.covariance.T)
    assert np.all(np.linalg.eigvalsh(result.covariance) > 0)


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_jacobians_match_central_differences(model):
    """The analytic jacobians behind both the steps and the covariance. Central
    differences with step 1e-6 are accurate to ~1e-9 relative here; 1e-6 leaves
    room for the scale of each column."""
    rng = np.random.default_rng(43)
    coefficients = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}[model]
    V, N = 3, 12
    obj = np.zeros((V, N, 3))
    obj[..., :2] = rng.uniform(-0.1, 0.1, (V, N, 2))
    mask = np.ones((V, N), bool)
    camera = np.r_[800.0, 790.0, 320.0, 240.0, 0.5, rng.normal(0.0, 0.05, coefficients)]
    warp = np.array([0.003, -0.002])
    R = rodrigues_to_matrix(rng.normal(0.0, 0.3, (V, 3)))
    t = np.column_stack([rng.normal(0.0, 0.05, (V, 2)), rng.uniform(0.4, 0.8, V)])
    basis = bundle.warp_basis(obj, mask)
    for aspect in (None, 1.01):
        param = bundle.CameraParameterization.build(model, frozenset({"cy"}), aspect)
        planar = bundle.PlanarBundle(obj, np.zeros((V, N, 2)), mask, param, basis)
        R_X, t_X = rodrigues_to_matrix(rng.normal(0, 0.3, (V, 3))), rng.normal(0, 0.1, (V, 3))
        chain = bundle.ChainBundle(obj, np.zeros((V, N, 2)), mask, param, R_X, t_X, True, basis)
        chain_state = bundle.ChainState(camera, warp, R[0], np.array([0, 0, 0.7]), R[1], rng.normal(0, 0.05, 3))
        # noisy tracked poses: a correction per view (nonzero, so the SO(3) left jacobian is exercised)
        delta = np.column_stack([rng.normal(0, 0.2, (V, 3)), rng.normal(0, 0.01, (V, 3))])
        problems = [
            (planar, bundle.PlanarState(camera, warp, R, t), 6),
            (chain, chain_state, 0),
        ] + [
            (
                bundle.ChainBundle(
                    obj,
                    np.zeros((V, N, 2)),
                    mask,
                    param,
                    R_X,
                    t_X,
                    True,
                    basis,
                    pose_weight=np.array([1e4, 1e6]),
                    X_is_inverse=inverse,
                ),
                bundle.ChainState(camera, warp, R[0], np.array([0, 0, 0.7]), R[1], rng.normal(0, 0.05, 3), delta),
                6,
            )
            for inverse in (False, True)
        ]
        for problem, state, n_view in problems:
            _, J = problem.evaluate(state, True)
            P = problem.n_shared
            for k in range(P + n_view):
                d_shared, d_views = np.zeros(P), np.zeros((V, 6))
                if k < P:
                    d_shared[k] = 1e-6
                else:
                    d_views[:, k - P] = 1e-6
                plus, _ = problem.evaluate(problem.retract(state, d_shared, d_views), False)
                minus, _ = problem.evaluate(problem.retract(state, -d_shared, -d_views), False)
                numeric = (plus - minus) / 2e-6
                scale = max(1.0, np.abs(J[..., k]).max())
                assert np.abs(numeric - J[..., k]).max() < 1e-6 * scale, (type(problem).__name__, aspect, k)


def test_chunked_linearisation_matches_one_block():
    """Large problems are linearised a chunk of views at a time (cache-sized
    blocks); the normal equations must be the same sums."""
    rng = np.random.default_rng(45)
    obj = chessboard()
    poses = random_poses(rng, 11, obj)
    O, I = observe(rng, obj, poses)
    O[4], I[4] = O[4][:20], I[4][:20]
    result = calibrate_planar(O, I, IMAGE_SIZE, estimate_board_warp=True)
    problem, state = result.problem.bundle, result.problem.solution.state
    one = bundle._linearize(problem, state, "huber", 0.5, chunk=100)
    chunked = bundle._linearize(problem, state, "huber", 0.5, chunk=3)
    assert chunked[0] == pytest.approx(one[0], rel=1e-12)
    np.testing.assert_allclose(chunked[1], one[1])
    np.testing.assert_allclose(chunked[2], one[2])
    for name in ("U", "g_shared", "W", "Vb", "g_views"):
        np.testing.assert_allclose(getattr(chunked[3], name), getattr(one[3], name), rtol=1e-12, atol=1e-9)
    # and the pose prior of noisy tracked poses is added once, after the chunks are summed
    O, I, X = noisy_pose_scene(rng, n_views=7)
    noisy = calibrate_known_poses(
        O,
        [uv + rng.normal(0, 0.3, uv.shape) for uv in I],
        perturb_poses(rng, X, 0.5e-3, 1e-3),
        IMAGE_SIZE,
        fix="k3",
        pose_sigma_m=0.5e-3,
        pose_sigma_rad=1e-3,
    )
    problem, state = noisy.problem.bundle, noisy.problem.solution.state
    one = bundle._linearize(problem, state, None, 1.0, chunk=100)
    chunked = bundle._linearize(problem, state, None, 1.0, chunk=3)
    assert chunked[0] == pytest.approx(one[0], rel=1e-12)
    assert one[0] == pytest.approx(noisy.problem.solution.cost, rel=1e-12)
    for name in ("U", "g_shared", "W", "Vb", "g_views"):
        np.testing.assert_allclose(getattr(chunked[3], name), getattr(one[3], name), rtol=1e-12, atol=1e-9)


def test_std_scales_with_the_data():
    rng = np.random.default_rng(44)
    obj = chessboard()
    poses = random_poses(rng, 10, obj)
    O, I = observe(rng, obj, poses * 4)  # the same 10 poses 4 times, fresh noise
    few = calibrate_planar(O[:10], I[:10], IMAGE_SIZE, fix="k3")
    many = calibrate_planar(O, I, IMAGE_SIZE, fix="k3")
    # 4x the information: half the standard deviation (up to the sigma estimates,
    # which scatter by ~1/sqrt(2 dof) = 3 % for the 10-view fit)
    assert many.std["fx"] / few.std["fx"] == pytest.approx(0.5, rel=0.1)
    # the covariance for an assumed noise scales quadratically
    doubled = few.covariance_for_noise(2 * few.sigma_px)
    np.testing.assert_allclose(doubled, 4 * few.covariance)
    # the kept problem recomputes it from the stored solution
    again = few.problem.uncertainty(observed_pixel_noise_px=2 * few.sigma_px)
    np.testing.assert_allclose(again.covariance, doubled, rtol=1e-10)
    assert again.n_parameters == few.n_parameters
    # a Huber loss that touches no inlier reports the same uncertainty
    huber = calibrate_planar(O[:10], I[:10], IMAGE_SIZE, fix="k3", robust_loss="huber", robust_scale_px=3.0)
    assert huber.std["fx"] == pytest.approx(few.std["fx"], rel=0.02)


# --------------------------------------------------------------------------- noisy tracked poses


def noisy_pose_scene(rng, n_views=20):
    """9x6 board of 25 mm squares on the tracked frame, 0.4-1.2 m away; noise-free pixels."""
    obj = chessboard(9, 6, 0.025)
    poses = random_poses(rng, n_views, obj)
    T_world_tracked = [np.linalg.inv(T_CAMERA_WORLD) @ T for T in poses]  # target = tracked frame
    clean = observe(rng, obj, poses, noise_px=0.0)
    return clean[0], clean[1], T_world_tracked


def perturb_poses(rng, T_world_tracked, sigma_m, sigma_rad):
    """The tracker's error, as ``camcal synth`` makes it: translation in the world
    frame, rotation vector applied in the tracked frame (``R @ exp(dr)``)."""
    out = []
    for T in T_world_tracked:
        T = T.copy()
        T[:3, :3] = T[:3, :3] @ rodrigues_to_matrix(rng.normal(0.0, sigma_rad, 3))
        T[:3, 3] += rng.normal(0.0, sigma_m, 3)
        out.append(T)
    return out


def known_pose_errors(result):
    """(error, std) of the intrinsics, distortion and T_camera_world (left perturbation)."""
    values = values_of(result)
    T = result.T_camera_world
    values.update(zip(POSE_NAMES[:3], Rotation.from_matrix(T[:3, :3] @ T_CAMERA_WORLD[:3, :3].T).as_rotvec()))
    values.update(zip(POSE_NAMES[3:], T[:3, 3] - T_CAMERA_WORLD[:3, 3]))
    truth = dict(TRUTH, **{n: 0.0 for n in POSE_NAMES})
    return {n: (values[n] - truth[n], result.std[n]) for n in truth}


@pytest.mark.slow  # 32 s on the 2-core machine (full suite, --durations)
def test_known_pose_std_is_honest_under_pose_noise():
    """Tracked poses with 0.5 mm / 0.05 deg of noise per axis (redrawn each trial, like
    the pixel noise): with that noise stated, and with it estimated ("auto"), the
    reported std covers the truth as a Gaussian should, the extrinsic as a whole too
    (squared Mahalanobis distance within chi2_6(0.997) = 20.06 in >= 95 % of the trials;
    an honest covariance gives 99.7 %, so 95 % is 5 binomial std below). Taken as
    exact, the same poses put the truth outside 3 sigma in about half the trials."""
    rng = np.random.default_rng(46)
    object_points, clean, T_world_tracked = noisy_pose_scene(rng)
    sigma_m, sigma_rad = 0.5e-3, math.radians(0.05)
    modes = {
        "fixed": dict(pose_sigma_m=sigma_m, pose_sigma_rad=sigma_rad),
        "auto": dict(pose_sigma_m="auto", pose_sigma_rad="auto"),
        "exact": dict(pose_sigma_m=None, pose_sigma_rad=None),
    }
    z = {mode: {name: [] for name in list(TRUTH) + POSE_NAMES} for mode in modes}
    mahalanobis2 = {mode: [] for mode in modes}
    for _ in range(200):
        image_points = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean]
        poses = perturb_poses(rng, T_world_tracked, sigma_m, sigma_rad)
        for mode, options in modes.items():
            result = calibrate_known_poses(object_points, image_points, poses, IMAGE_SIZE, fix="k3", **options)
            errors = known_pose_errors(result)
            for name, (error, std) in errors.items():
                z[mode][name].append(error / std)
            index = [result.parameter_names.index(n) for n in POSE_NAMES]
            e = np.array([errors[n][0] for n in POSE_NAMES])
            mahalanobis2[mode].append(e @ np.linalg.solve(result.covariance[np.ix_(index, index)], e))
    for mode in ("fixed", "auto"):
        check_coverage(z[mode])
        assert np.mean(np.array(mahalanobis2[mode]) < 20.06) >= 0.95, mode
    assert np.mean(np.array(mahalanobis2["exact"]) < 20.06) < 0.2
    assert np.mean(np.abs(z["exact"]["cx"]) < 3.0) < 0.8


def test_zero_pose_noise_keeps_the_exact_pose_result():
    rng = np.random.default_rng(47)
    object_points, clean, T_world_tracked = noisy_pose_scene(rng)
    names = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"]
    ratios, shifts = [], []
    for k in range(8):
        image_points = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean]
        exact = calibrate_known_poses(
            object_points, image_points, T_world_tracked, IMAGE_SIZE, fix="k3", pose_sigma_m=None, pose_sigma_rad=None
        )
        std = np.array([exact.std[n] for n in exact.parameter_names])
        if k == 0:
            # 0 is "exact": the same code path, the same numbers
            zero = calibrate_known_poses(
                object_points, image_points, T_world_tracked, IMAGE_SIZE, fix="k3", pose_sigma_m=0.0, pose_sigma_rad=0
            )
            np.testing.assert_array_equal(zero.covariance, exact.covariance)
            assert zero.pose_noise == "exact" and zero.pose_sigma_m == 0.0 and zero.pose_corrections is None
            # the pose-noise path with a vanishing sigma is the exact-pose solution: a check
            # of its jacobian and prior, to the floor's effect (1e-7 m, 1e-7 rad: < 1e-4 sigma)
            tiny = calibrate_known_poses(
                object_points,
                image_points,
                T_world_tracked,
                IMAGE_SIZE,
                fix="k3",
                pose_sigma_m=1e-7,
                pose_sigma_rad=1e-7,
            )
            assert tiny.pose_noise == "fixed" and tiny.pose_corrections.shape == (20, 6)
            assert tiny.parameter_names == exact.parameter_names
            values = lambda r: np.r_[r.intrinsics.as_array()[:4], r.distortion.as_array()[:4]]  # noqa: E731
            np.testing.assert_array_less(np.abs(values(tiny) - values(exact)), 1e-4 * std[:8])
            np.testing.assert_allclose([tiny.std[n] for n in exact.parameter_names], std, rtol=1e-4)
            assert tiny.sigma_px == pytest.approx(exact.sigma_px, rel=1e-4)
        auto = calibrate_known_poses(
            object_points,
            image_points,
            T_world_tracked,
            IMAGE_SIZE,
            fix="k3",
            pose_sigma_m="auto",
            pose_sigma_rad="auto",
        )
        ratios.append(np.array([auto.std[n] for n in exact.parameter_names]) / std)
        shifts.append(np.abs(np.array([values_of(auto)[n] - values_of(exact)[n] for n in names])) / std[:8])
    # "auto" on exact poses estimates a small noise (the estimate's own scatter: the REML
    # estimate is 0 in about half the scenes), so it costs a little: a fraction of sigma in
    # the values (Monte-Carlo over 40 scenes: median 0.03 sigma, max 0.6) and some std, as
    # the covariance integrates over the pose noise the images cannot rule out (40 scenes:
    # per-scene median std ratio 1.03-1.11, largest 1.33; with the estimate plugged in
    # 1.00-1.10 and 1.20)
    ratios, shifts = np.array(ratios), np.array(shifts)
    assert np.all(ratios > 0.98) and np.median(ratios) < 1.12 and np.all(ratios < 1.4)
    assert np.median(shifts) < 0.1 and np.all(shifts < 1.0)


def test_variance_components_recover_the_pose_noise():
    """20 scenes of 20 views, 1 mm / 0.1 deg per axis: the estimated sigmas scatter by
    about 10 % (translation) and 15 % (rotation) per scene (Monte-Carlo, 200 scenes);
    their median over 20 scenes lies within 15 % of the truth (> 3 std of a median of
    20) and every estimate within a factor 1.8 (> 3.5 std)."""
    rng = np.random.default_rng(48)
    object_points, clean, T_world_tracked = noisy_pose_scene(rng)
    sigma_m, sigma_rad = 1e-3, math.radians(0.1)
    estimates = []
    for _ in range(20):
        image_points = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean]
        poses = perturb_poses(rng, T_world_tracked, sigma_m, sigma_rad)
        result = calibrate_known_poses(
            object_points, image_points, poses, IMAGE_SIZE, fix="k3", pose_sigma_m="auto", pose_sigma_rad="auto"
        )
        assert result.pose_noise == "auto" and result.variance_components["converged"]
        estimates.append([result.pose_sigma_m / sigma_m, result.pose_sigma_rad / sigma_rad, result.sigma_px / 0.3])
    estimates = np.array(estimates)
    np.testing.assert_allclose(np.median(estimates[:, :2], axis=0), 1.0, atol=0.15)
    assert np.all(estimates[:, :2] > 1 / 1.8) and np.all(estimates[:, :2] < 1.8)
    # the pixel noise has ~2000 redundant coordinates: 0.3 px to within a few %
    np.testing.assert_allclose(estimates[:, 2], 1.0, atol=0.06)


def test_variance_components_match_the_dense_matrices():
    """Redundancies and Helmert's matrix from the Schur blocks equal those of the
    dense normal matrix ``N = J^T J + Lambda`` (traces of ``N^-1 N_k`` and of their products)."""
    rng = np.random.default_rng(49)
    object_points, clean, T_world_tracked = noisy_pose_scene(rng, n_views=6)
    image_points = [uv + rng.normal(0.0, 0.3, uv.shape) for uv in clean]
    poses = perturb_poses(rng, T_world_tracked, 0.3e-3, 5e-4)
    result = calibrate_known_poses(
        object_points, image_points, poses, IMAGE_SIZE, fix="k3", pose_sigma_m=0.3e-3, pose_sigma_rad=5e-4
    )
    problem, solution = result.problem.bundle, result.problem.solution
    ne = solution.normal_equations
    V, P = ne.W.shape[:2]
    N = np.zeros((P + 6 * V, P + 6 * V))
    N[:P, :P] = ne.U
    for i in range(V):
        view = slice(P + 6 * i, P + 6 * i + 6)
        N[:P, view], N[view, :P], N[view, view] = ne.W[i], ne.W[i].T, ne.Vb[i]
    lam = problem.pose_weight
    N_rot, N_trans = np.zeros_like(N), np.zeros_like(N)
    for i in range(V):
        for k in range(3):
            N_rot[P + 6 * i + k, P + 6 * i + k] = lam[0]
            N_trans[P + 6 * i + 3 + k, P + 6 * i + 3 + k] = lam[1]
    C = np.linalg.inv(N)
    M = [C @ (N - N_rot - N_trans), C @ N_rot, C @ N_trans]
    n = [2 * result.n_points, 3 * V, 3 * V]
    vc = variance_components(problem, solution)
    np.testing.assert_allclose(
        [vc.redundancy_px, vc.redundancy_rotation, vc.redundancy_translation],
        [n[k] - np.trace(M[k]) for k in range(3)],
        rtol=1e-9,
    )
    helmert = [
        [(n[k] - 2 * np.trace(M[k]) if k == l else 0.0) + np.trace(M[k] @ M[l]) for l in range(3)] for k in range(3)
    ]
    np.testing.assert_allclose(vc.helmert, helmert, rtol=1e-8, atol=1e-9 * np.abs(helmert).max())
    # the redundancies share out 2N - P_shared, as the uncertainty's degrees of freedom
    total = vc.redundancy_px + vc.redundancy_rotation + vc.redundancy_translation
    assert total == pytest.approx(result.degrees_of_freedom, rel=1e-9)
    # and the result's covariance is sigma_px^2 times the shared block of N^-1
    np.testing.assert_allclose(result.covariance, result.sigma_px**2 * C[:P, :P], rtol=1e-6)
