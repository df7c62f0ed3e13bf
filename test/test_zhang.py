"""Homographies and Zhang's closed-form initialisation.

Noise-free data must be reproduced to rounding: the DLT of 54 points and
Zhang's linear solve lose a few digits to conditioning (normalised systems have
condition numbers ~1e3-1e4), so 1e-8 relative is the bound used. With 0.3 px
noise the closed form is only a start value; the checks there are the ones the
bundle adjustment relies on (a few percent on the focal length).
"""

from __future__ import annotations

import numpy as np
import pytest
from calibration_scenes import K_TRUE, chessboard, random_poses
from scipy.spatial.transform import Rotation

from camcal_ros.core import (
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidInputError,
    estimate_homography,
    make_transform,
    zhang_initialize,
)
from camcal_ros.core.zhang import (
    MIN_FORESHORTENING,
    estimate_homographies,
    poses_from_homographies,
    view_foreshortening,
    zhang_solve,
)

ZERO = np.zeros(5)
SIZE = (640, 480)


def pinhole(obj, T, K):
    p = obj @ T[:3, :3].T + T[:3, 3]
    uv = p @ K.T
    return uv[:, :2] / uv[:, 2:3]


def true_homography(T, K):
    return K @ T[:3, [0, 1, 3]]


def views(seed, n, K=K_TRUE, noise_px=0.0, max_tilt_deg=40.0):
    rng = np.random.default_rng(seed)
    obj = chessboard()
    poses = random_poses(rng, n, obj, K, ZERO, max_tilt_deg=max_tilt_deg)
    uv = [pinhole(obj, T, K) + rng.normal(0, noise_px, (len(obj), 2)) for T in poses]
    return obj, poses, uv


def test_homography_exact_on_noise_free_points():
    obj, poses, uv = views(0, 3)
    for T, u in zip(poses, uv):
        H = estimate_homography(obj[:, :2], u)
        H_true = true_homography(T, K_TRUE)
        np.testing.assert_allclose(H, H_true / H_true[2, 2], rtol=1e-8, atol=1e-8 * np.abs(H_true).max())


def test_homography_refinement_lowers_the_pixel_error():
    obj, _, uv = views(1, 1, noise_px=0.5)

    def rms(H):
        X = np.column_stack([obj[:, :2], np.ones(len(obj))]) @ H.T
        return np.sqrt(np.mean(np.sum((X[:, :2] / X[:, 2:] - uv[0]) ** 2, axis=1)))

    algebraic = estimate_homography(obj, uv[0], refine=False)
    refined = estimate_homography(obj, uv[0])
    assert rms(refined) <= rms(algebraic) + 1e-12
    # the geometric optimum with 8 unknowns: RMS ~ 0.5 * sqrt(2 (1 - 8/108)) px
    assert 0.5 < rms(refined) < 0.85


def test_batched_homographies_match_single_view_ones_with_padding():
    obj, _, uv = views(2, 3, noise_px=0.3)
    counts = [54, 40, 25]
    V, N = 3, 54
    O = np.zeros((V, N, 2))
    I = np.zeros((V, N, 2))
    mask = np.zeros((V, N), bool)
    for v, n in enumerate(counts):
        O[v, :n], I[v, :n], mask[v, :n] = obj[:n, :2], uv[v][:n], True
        O[v, n:], I[v, n:] = 1e3, -1e3  # garbage padding must not matter
    H = estimate_homographies(O, I, mask, refine_iterations=3)
    for v, n in enumerate(counts):
        np.testing.assert_allclose(H[v], estimate_homography(obj[:n], uv[v][:n]), rtol=1e-6, atol=1e-9)


def test_homography_input_errors():
    obj, _, uv = views(3, 1)
    with pytest.raises(InsufficientDataError, match="at least 4"):
        estimate_homography(obj[:3], uv[0][:3])
    line = np.column_stack([np.linspace(0, 1, 6), np.zeros(6)])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        estimate_homography(line, line * 100)
    with pytest.raises(InvalidInputError, match="image_uv"):
        estimate_homography(obj, uv[0][:10])
    bad = uv[0].copy()
    bad[3, 0] = np.nan
    with pytest.raises(InvalidInputError, match="finite"):
        estimate_homography(obj, bad)
    with pytest.raises(InvalidInputError, match="z == 0"):
        estimate_homography(obj + [0, 0, 0.1], uv[0])


@pytest.mark.parametrize("skew", [0.0, 2.5])
def test_zhang_recovers_K_exactly_from_noise_free_views(skew):
    K = K_TRUE.copy()
    K[0, 1] = skew
    obj, poses, uv = views(4, 5, K=K)
    H = np.array([estimate_homography(obj, u) for u in uv])
    intr = zhang_initialize(H, SIZE, fix_skew=skew == 0.0)
    np.testing.assert_allclose(intr.K, K, rtol=1e-8, atol=1e-6)
    assert zhang_solve(H, SIZE, fix_skew=skew == 0.0).method == ("zero_skew" if skew == 0 else "full")


def test_two_views_suffice_with_zero_skew():
    obj, poses, uv = views(5, 2)
    H = np.array([estimate_homography(obj, u) for u in uv])
    solution = zhang_solve(H, SIZE)
    assert solution.method == "zero_skew"
    np.testing.assert_allclose(solution.intrinsics.K, K_TRUE, rtol=1e-7, atol=1e-5)


def test_single_view_falls_back_to_the_image_centre():
    # one view determines only fx, fy once cx, cy sit at the centre (OpenCV's start)
    K = K_TRUE.copy()
    K[:2, 2] = [(SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2]
    obj, poses, uv = views(6, 1, K=K)
    H = estimate_homography(obj, uv[0])
    solution = zhang_solve(H[None], SIZE)
    assert solution.method == "fixed_principal_point"
    np.testing.assert_allclose(solution.intrinsics.K, K, rtol=1e-7)


def test_noisy_views_give_a_usable_start():
    obj, poses, uv = views(7, 10, noise_px=0.3)
    H = estimate_homographies(np.array([obj[:, :2]] * 10), np.array(uv))
    intr = zhang_initialize(H, SIZE)
    # the bundle adjustment converges from within ~10 %; Zhang is well inside
    assert abs(intr.fx / 800 - 1) < 0.03 and abs(intr.fy / 795 - 1) < 0.03
    assert abs(intr.cx - 330) < 15 and abs(intr.cy - 245) < 15


def test_fronto_parallel_views_are_degenerate():
    obj = chessboard()
    uv = []
    for roll in (0.0, 0.4, -0.7):  # rotations about the optical axis only
        T = make_transform(Rotation.from_rotvec([0, 0, roll]).as_matrix(), [-0.1, -0.07, 0.6])
        uv.append(pinhole(obj, T, K_TRUE))
    H = np.array([estimate_homography(obj, u) for u in uv])
    with pytest.raises(DegenerateGeometryError, match="Tilt the board"):
        zhang_initialize(H, SIZE)
    eps = view_foreshortening(H, np.array([obj[:, :2]] * 3), np.ones((3, 54), bool))
    assert np.all(eps < 1e-9)


def test_foreshortening_measures_tilt_independently_of_K():
    obj = chessboard()
    eps = {}
    for tilt_deg in (5.0, 20.0):
        T = make_transform(Rotation.from_rotvec([np.deg2rad(tilt_deg), 0, 0]).as_matrix(), [-0.1, -0.07, 0.6])
        for K in (K_TRUE, np.diag([400.0, 400.0, 1.0])):
            H = true_homography(T, K)
            eps[tilt_deg, K[0, 0]] = view_foreshortening(H[None], obj[None, :, :2], np.ones((1, 54), bool))[0]
    assert eps[5.0, 800.0] == pytest.approx(eps[5.0, 400.0], rel=1e-9)
    # (max - min) / mean of the board points' depths
    depth = 0.6 + obj[:, 1] * np.sin(np.deg2rad(20.0))
    assert eps[20.0, 800.0] == pytest.approx(np.ptp(depth) / depth.mean(), rel=1e-9)
    # 5 degrees about the board's short side at 0.6 m already counts as tilted
    assert eps[5.0, 800.0] > MIN_FORESHORTENING


def test_poses_from_homographies_are_exact_without_noise():
    obj, poses, uv = views(8, 4)
    H = np.array([estimate_homography(obj, u) for u in uv])
    R, t = poses_from_homographies(H, K_TRUE)
    for v, T in enumerate(poses):
        np.testing.assert_allclose(R[v], T[:3, :3], atol=1e-8)
        np.testing.assert_allclose(t[v], T[:3, 3], atol=1e-8)
        assert np.linalg.det(R[v]) == pytest.approx(1.0)


def test_zhang_input_errors():
    with pytest.raises(InvalidInputError, match="shape"):
        zhang_initialize(np.eye(4)[None], SIZE)
    with pytest.raises(InsufficientDataError):
        zhang_initialize(np.zeros((0, 3, 3)), SIZE)
    with pytest.raises(InvalidInputError, match="finite"):
        zhang_initialize(np.full((2, 3, 3), np.nan), SIZE)
