"""The reported uncertainty is honest: it predicts the actual scatter of the estimates.

Monte-Carlo design: the poses are fixed, only the pixel noise (sigma = 0.3 px)
is redrawn, so every trial is a draw from the distribution the linearised
covariance describes. For a parameter whose error is Gaussian with the reported
standard deviation, |error| < 1 sigma holds with p = 0.683 and < 3 sigma with
p = 0.997. With 200 trials the within-1-sigma fraction has a binomial standard
deviation of 0.033, so [0.58, 0.78] is a +-3-sigma band; the within-3-sigma
fraction falls below 0.95 with probability < 1e-9 for an honest std.
"""

from __future__ import annotations

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from scipy.spatial.transform import Rotation

from camcal_ros.core import bundle, calibrate_known_poses, calibrate_planar, make_transform
from camcal_ros.core.transforms import rodrigues_to_matrix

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
        chain = bundle.ChainBundle(
            obj, np.zeros((V, N, 2)), mask, param, rodrigues_to_matrix(rng.normal(0, 0.3, (V, 3))),
            rng.normal(0, 0.1, (V, 3)), True, basis,
        )
        problems = [
            (planar, bundle.PlanarState(camera, warp, R, t), 6),
            (chain, bundle.ChainState(camera, warp, R[0], np.array([0, 0, 0.7]), R[1], rng.normal(0, 0.05, 3)), 0),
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
