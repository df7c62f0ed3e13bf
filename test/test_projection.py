"""The camera model against OpenCV, finite differences and the seed's formulas.

Tolerances: cv2 evaluates the same formulas in double precision, so pixels
agree to rounding (~1e-13 px at 1e3 px); 1e-9 px leaves room for a different
operation order. Central differences with step h have truncation error
O(h^2) and rounding error O(eps / h) relative; with h = 1e-6 (relative) both
are ~1e-10, so jacobians are checked to 1e-6 relative to each block's scale.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from camcal_ros.core import (
    Distortion,
    Intrinsics,
    InvalidInputError,
    distort_normalized,
    project,
    project_affine,
    project_orthographic,
    project_points,
    project_weak_perspective,
    undistort_points,
)

# Realistic lenses: a webcam (plumb_bob), a wide-angle OpenCV rational fit and a
# fisheye. Within the sampled field of view each model's distortion jacobian has
# det > 0.1, i.e. the points lie in the model's valid (unfolded) region.
MODELS = {
    "none": (),
    "plumb_bob": (-0.28, 0.09, 0.0012, -0.0008, -0.012),
    "rational_polynomial": (1.8, -0.6, 0.0012, -0.0008, 0.04, 2.1, 0.1, -0.05),
    "equidistant": (-0.02, 0.004, -0.003, 0.0005),
}
INTRINSICS = Intrinsics(fx=812.5, fy=798.25, cx=643.1, cy=361.7)
SKEWED = Intrinsics(fx=812.5, fy=798.25, cx=643.1, cy=361.7, skew=3.75)


def random_points(rng, n, model="plumb_bob"):
    """Camera-frame points (n, 3) in front of the camera, inside the model's
    valid field of view (|x|, |y| <= 0.7 normalised; up to ~75 deg off axis for
    the fisheye)."""
    half = 3.5 if model == "equidistant" else 0.7
    xy = rng.uniform(-half, half, (n, 2))
    z = rng.uniform(0.4, 6.0, n)
    return np.column_stack([xy * z[:, None], z])


def cv2_project(points, intrinsics, distortion):
    """cv2.projectPoints / cv2.fisheye.projectPoints with rvec = tvec = 0."""
    zero = np.zeros(3)
    if distortion.model == "equidistant":
        alpha = intrinsics.skew / intrinsics.fx  # cv2: u = fx (xd + alpha yd) + cx
        K = np.array([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy], [0, 0, 1.0]])
        uv, jac = cv2.fisheye.projectPoints(
            points[:, None, :], zero, zero, K, distortion.as_array(), alpha=alpha
        )
    else:
        D = distortion.as_array() if distortion.coefficients else np.zeros(5)
        uv, jac = cv2.projectPoints(points, zero, zero, intrinsics.K, D)
    return uv.reshape(-1, 2), jac.reshape(points.shape[0], 2, -1)


# ---------------------------------------------------------------------------
# projection


@pytest.mark.parametrize("model", ["none", "plumb_bob", "rational_polynomial"])
def test_project_matches_cv2_projectPoints(model):
    rng = np.random.default_rng(1)
    points = random_points(rng, 500)
    distortion = Distortion(model, MODELS[model])
    expected, _ = cv2_project(points, INTRINSICS, distortion)
    np.testing.assert_allclose(project(points, INTRINSICS, distortion), expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("skew", [0.0, 3.75])
def test_equidistant_matches_cv2_fisheye_including_alpha(skew):
    rng = np.random.default_rng(2)
    points = random_points(rng, 500, "equidistant")
    intrinsics = Intrinsics(INTRINSICS.fx, INTRINSICS.fy, INTRINSICS.cx, INTRINSICS.cy, skew)
    distortion = Distortion("equidistant", MODELS["equidistant"])
    expected, _ = cv2_project(points, intrinsics, distortion)
    np.testing.assert_allclose(project(points, intrinsics, distortion), expected, rtol=0, atol=1e-9)


def test_cv2_projectPoints_skew_handling():
    # cv2.projectPoints reads only fx, fy, cx, cy from K and ignores K[0, 1], so
    # it cannot check our skew term; test_skew_matches_independent_formula does.
    # Should a future OpenCV honour K[0, 1], it must then agree with us.
    rng = np.random.default_rng(3)
    points = random_points(rng, 50)
    D = np.array(MODELS["plumb_bob"])
    with_skew, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), SKEWED.K, D)
    without, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), INTRINSICS.K, D)
    if not np.allclose(with_skew, without, rtol=0, atol=1e-9):
        ours = project(points, SKEWED, Distortion("plumb_bob", D))
        np.testing.assert_allclose(with_skew.reshape(-1, 2), ours, rtol=0, atol=1e-9)


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial"])
def test_skew_matches_independent_formula(model):
    # cv2 with K = I gives the distorted normalised point; K with skew is then
    # applied as a plain homogeneous matrix product.
    rng = np.random.default_rng(4)
    points = random_points(rng, 500)
    distortion = Distortion(model, MODELS[model])
    xd, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), np.eye(3), distortion.as_array())
    homogeneous = np.column_stack([xd.reshape(-1, 2), np.ones(len(points))]) @ SKEWED.K.T
    np.testing.assert_allclose(project(points, SKEWED, distortion), homogeneous[:, :2], rtol=0, atol=1e-9)


@pytest.mark.parametrize("model", list(MODELS))
def test_distort_normalized_agrees_with_project(model):
    rng = np.random.default_rng(5)
    points = random_points(rng, 200, model)
    distortion = Distortion(model, MODELS[model])
    xd = distort_normalized(points[:, :2] / points[:, 2:], distortion)
    uv = np.column_stack([xd, np.ones(len(xd))]) @ SKEWED.K.T
    np.testing.assert_allclose(project(points, SKEWED, distortion), uv[:, :2], rtol=0, atol=1e-9)


def test_distort_normalized_equidistant_matches_cv2_fisheye_distortPoints():
    rng = np.random.default_rng(6)
    xy = rng.uniform(-3.0, 3.0, (200, 2))
    D = np.array(MODELS["equidistant"])
    expected = cv2.fisheye.distortPoints(xy[:, None, :], np.eye(3), D).reshape(-1, 2)
    np.testing.assert_allclose(distort_normalized(xy, Distortion("equidistant", D)), expected, rtol=0, atol=1e-12)


def test_points_behind_camera_give_nan_rows_only():
    rng = np.random.default_rng(7)
    points = random_points(rng, 20)
    points[[3, 11], 2] = [-1.0, 0.0]
    distortion = Distortion("plumb_bob", MODELS["plumb_bob"])
    uv, jac = project_points(points, SKEWED, distortion, return_jacobians=True)
    bad = np.zeros(20, dtype=bool)
    bad[[3, 11]] = True
    for block in (uv, jac.d_intrinsics, jac.d_distortion, jac.d_points):
        rows = block.reshape(20, -1)
        assert np.isnan(rows[bad]).all()
        assert np.isfinite(rows[~bad]).all()


def test_project_and_project_points_agree():
    rng = np.random.default_rng(8)
    points = random_points(rng, 100)
    distortion = Distortion("rational_polynomial", MODELS["rational_polynomial"])
    uv, _ = project_points(points, SKEWED, distortion, return_jacobians=True)
    np.testing.assert_array_equal(uv, project(points, SKEWED, distortion))


@pytest.mark.parametrize(
    "bad, match",
    [(np.zeros((5, 2)), "points_camera"), (np.zeros(3), "points_camera"), (np.full((2, 3), np.nan), "NaN")],
)
def test_project_rejects_bad_points(bad, match):
    with pytest.raises(InvalidInputError, match=match):
        project(bad, INTRINSICS, Distortion())


def test_project_rejects_non_distortion():
    with pytest.raises(InvalidInputError, match="distortion"):
        project(np.ones((2, 3)), INTRINSICS, [0.1, 0.0, 0.0, 0.0, 0.0])


# ---------------------------------------------------------------------------
# jacobians


def central_difference(f, x0, h):
    """d f / d x0[k] for each k, stacked on the last axis."""
    columns = []
    for k in range(x0.size):
        step = np.zeros_like(x0)
        step[k] = h[k]
        columns.append((f(x0 + step) - f(x0 - step)) / (2 * h[k]))
    return np.stack(columns, axis=-1)


def relative_step(values):
    return 1e-6 * np.maximum(1.0, np.abs(values))


def assert_jacobian_close(actual, expected):
    scale = max(np.abs(expected).max(), 1e-300)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("model", list(MODELS))
@pytest.mark.parametrize("intrinsics", [INTRINSICS, SKEWED], ids=["no_skew", "skew"])
def test_jacobians_match_central_differences(model, intrinsics):
    rng = np.random.default_rng(9)
    points = random_points(rng, 300, model)
    coefficients = np.array(MODELS[model])
    distortion = Distortion(model, coefficients)
    _, jac = project_points(points, intrinsics, distortion, return_jacobians=True)
    assert jac.d_intrinsics.shape == (300, 2, 5)
    assert jac.d_distortion.shape == (300, 2, coefficients.size)
    assert jac.d_points.shape == (300, 2, 3)

    k0 = intrinsics.as_array()
    fd = central_difference(
        lambda k: project(points, Intrinsics.from_array(k), distortion), k0, relative_step(k0)
    )
    assert_jacobian_close(jac.d_intrinsics, fd)

    if coefficients.size:
        # absolute step: coefficients near zero (p1, p2) need one too
        fd = central_difference(
            lambda c: project(points, intrinsics, Distortion(model, c)), coefficients, np.full(coefficients.size, 1e-7)
        )
        assert_jacobian_close(jac.d_distortion, fd)

    # each pixel depends only on its own point: perturb one coordinate of all points at once
    fd = np.stack(
        [
            (
                project(points + h * np.eye(3)[k], intrinsics, distortion)
                - project(points - h * np.eye(3)[k], intrinsics, distortion)
            )
            / (2 * h)
            for k, h in enumerate([1e-7, 1e-7, 1e-7])
        ],
        axis=-1,
    )
    assert_jacobian_close(jac.d_points, fd)


@pytest.mark.parametrize("model", ["none", "plumb_bob", "rational_polynomial"])
def test_jacobians_match_cv2_projectPoints(model):
    # With rvec = tvec = 0, cv2's d/dtvec is d/d(point); its columns are
    # [rvec(3), tvec(3), fx, fy, cx, cy, D(K)].
    rng = np.random.default_rng(10)
    points = random_points(rng, 300)
    distortion = Distortion(model, MODELS[model])
    _, jac = project_points(points, INTRINSICS, distortion, return_jacobians=True)
    _, cv_jac = cv2_project(points, INTRINSICS, distortion)
    K = len(distortion.coefficients)
    assert_jacobian_close(jac.d_points, cv_jac[:, :, 3:6])
    assert_jacobian_close(jac.d_intrinsics[:, :, :4], cv_jac[:, :, 6:10])
    if K:
        assert_jacobian_close(jac.d_distortion, cv_jac[:, :, 10 : 10 + K])


def test_jacobians_match_cv2_fisheye_projectPoints():
    # cv2.fisheye's columns: [fx, fy, cx, cy, k1..k4, rvec(3), tvec(3), alpha],
    # with u = fx (xd + alpha yd) + cx; our skew = alpha fx, so by the chain rule
    # d/dfx|cv2 = d/dfx + alpha d/dskew and d/dalpha = fx d/dskew.
    rng = np.random.default_rng(11)
    points = random_points(rng, 300, "equidistant")
    distortion = Distortion("equidistant", MODELS["equidistant"])
    _, jac = project_points(points, SKEWED, distortion, return_jacobians=True)
    _, cv_jac = cv2_project(points, SKEWED, distortion)
    alpha = SKEWED.skew / SKEWED.fx
    d_skew = jac.d_intrinsics[:, :, 4]
    assert_jacobian_close(jac.d_intrinsics[:, :, 0] + alpha * d_skew, cv_jac[:, :, 0])
    assert_jacobian_close(jac.d_intrinsics[:, :, 1:4], cv_jac[:, :, 1:4])
    assert_jacobian_close(jac.d_distortion, cv_jac[:, :, 4:8])
    assert_jacobian_close(jac.d_points, cv_jac[:, :, 11:14])
    assert_jacobian_close(SKEWED.fx * d_skew, cv_jac[:, :, 14])


def test_equidistant_jacobian_smooth_at_optical_axis():
    # r = 0 is a removable singularity of theta_d / r; there the distortion is
    # the identity to first order, so d(u, v)/d(X, Y) = [[fx, skew], [0, fy]] / Z.
    distortion = Distortion("equidistant", MODELS["equidistant"])
    points = np.array([[0.0, 0.0, 2.0], [1e-9, -1e-9, 2.0]])
    _, jac = project_points(points, SKEWED, distortion, return_jacobians=True)
    expected = np.array([[SKEWED.fx, SKEWED.skew], [0.0, SKEWED.fy]]) / 2.0
    np.testing.assert_allclose(jac.d_points[:, :, :2], np.broadcast_to(expected, (2, 2, 2)), rtol=1e-12)
    assert np.isfinite(jac.d_distortion).all()


# ---------------------------------------------------------------------------
# undistortion


@pytest.mark.parametrize("model", list(MODELS))
def test_undistort_round_trip(model):
    rng = np.random.default_rng(12)
    points = random_points(rng, 2000, model)
    distortion = Distortion(model, MODELS[model])
    uv = project(points, SKEWED, distortion)
    xy, converged = undistort_points(uv, SKEWED, distortion, return_converged=True)
    assert converged.all()
    np.testing.assert_allclose(xy, points[:, :2] / points[:, 2:], rtol=0, atol=1e-10)


def cv2_undistort(uv, intrinsics, distortion):
    """cv2's undistortion iterated to convergence (criteria where the API takes them)."""
    src = uv.reshape(-1, 1, 2)
    if distortion.model == "equidistant":
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-15)
        try:
            out = cv2.fisheye.undistortPoints(src, intrinsics.K, distortion.as_array(), criteria=criteria)
        except TypeError:  # OpenCV < 4.7: fixed 10 Newton steps
            out = cv2.fisheye.undistortPoints(src, intrinsics.K, distortion.as_array())
    else:
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)  # px
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
            out = cv2.undistortPointsIter(src, intrinsics.K, distortion.as_array(), None, None, criteria)
        else:
            out = cv2.undistortPoints(src, intrinsics.K, distortion.as_array(), criteria=criteria)
    return out.reshape(-1, 2)


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_undistort_matches_cv2(model):
    # skew = 0: cv2.undistortPoints, like projectPoints, ignores K[0, 1]
    rng = np.random.default_rng(13)
    points = random_points(rng, 500, model)
    distortion = Distortion(model, MODELS[model])
    uv = project(points, INTRINSICS, distortion)
    np.testing.assert_allclose(
        undistort_points(uv, INTRINSICS, distortion), cv2_undistort(uv, INTRINSICS, distortion), rtol=0, atol=1e-9
    )


def test_undistort_converges_under_strong_distortion():
    # Strong barrel distortion out to the image corners, where OpenCV's default
    # 5 fixed-point iterations leave errors of ~3 px (measured, OpenCV 5.1).
    distortion = Distortion("plumb_bob", (-0.42, 0.18, 0.0, 0.0, -0.03))
    g = np.linspace(-1.0, 1.0, 41)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    points = np.column_stack([xy, np.ones(len(xy))])
    uv = project(points, INTRINSICS, distortion)
    xy_back, converged = undistort_points(uv, INTRINSICS, distortion, return_converged=True)
    assert converged.all()
    np.testing.assert_allclose(xy_back, xy, rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    "model, coefficients, reachable",
    [
        # r (1 - 0.5 r^2) peaks at r = sqrt(2/3), distorted radius 0.544
        ("plumb_bob", (-0.5, 0.0, 0.0, 0.0, 0.0), 0.544),
        # theta (1 - 0.3 theta^2) peaks at theta = 1.054, theta_d = 0.703
        ("equidistant", (-0.3, 0.0, 0.0, 0.0), 0.703),
    ],
)
def test_undistort_reports_points_without_solution(model, coefficients, reachable):
    distortion = Distortion(model, coefficients)
    radius = np.array([0.1, 0.3, 0.5, 0.6, 0.8, 1.5])  # distorted normalised radius
    angle = np.linspace(0.1, 2.0, radius.size)
    xd = radius[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    uv = np.column_stack([xd, np.ones(len(xd))]) @ INTRINSICS.K.T
    xy, converged = undistort_points(uv[:, :2], INTRINSICS, distortion, return_converged=True)
    expected = radius < reachable
    np.testing.assert_array_equal(converged, expected)
    assert np.isnan(xy[~expected]).all()
    # the converged ones are genuine: they re-distort onto the measurement
    np.testing.assert_allclose(distort_normalized(xy[expected], distortion), xd[expected], rtol=0, atol=1e-12)


def test_undistort_iteration_cap_reports_non_convergence():
    distortion = Distortion("plumb_bob", MODELS["plumb_bob"])
    rng = np.random.default_rng(14)
    uv = project(random_points(rng, 100), INTRINSICS, distortion)
    xy, converged = undistort_points(uv, INTRINSICS, distortion, max_iterations=1, return_converged=True)
    assert not converged.all()
    assert np.isnan(xy[~converged]).all()


def test_undistort_rejects_bad_options():
    with pytest.raises(ValueError, match="max_iterations"):
        undistort_points(np.zeros((1, 2)), INTRINSICS, Distortion(), max_iterations=0)
    with pytest.raises(ValueError, match="tolerance"):
        undistort_points(np.zeros((1, 2)), INTRINSICS, Distortion(), tolerance=-1.0)
    with pytest.raises(InvalidInputError, match="uv"):
        undistort_points(np.zeros((3, 3)), INTRINSICS, Distortion())


# ---------------------------------------------------------------------------
# the seed's affine cameras (1.1.2)


def seed_scene(rng, z0, depth_spread, n=400):
    """Points in the seed's pinhole frame: the scene lies on the negative z axis
    around the reference plane z = -z0, within +-depth_spread/2 of it."""
    xy = rng.uniform(-0.3, 0.3, (n, 2)) * z0
    z = -z0 + rng.uniform(-0.5, 0.5, n) * depth_spread
    return np.column_stack([xy, z])


@pytest.mark.parametrize("relative_depth", [0.2, 0.02, 0.002])
def test_weak_perspective_approaches_perspective_for_shallow_scenes(relative_depth):
    # perspective x' = f x / z (seed eq. 1.2); weak perspective x' = -f x / z0
    # (1.3); their ratio is -z / z0, so the relative error is |z + z0| / z0,
    # at most half the relative depth spread.
    rng = np.random.default_rng(15)
    f, z0 = 0.012, 3.0
    points = seed_scene(rng, z0, relative_depth * z0)
    perspective = f * points[:, :2] / points[:, 2:]
    weak = project_weak_perspective(points, f, z0)
    relative_error = np.linalg.norm(weak - perspective, axis=1) / np.linalg.norm(perspective, axis=1)
    np.testing.assert_allclose(relative_error, np.abs(points[:, 2] + z0) / z0, rtol=1e-9, atol=1e-15)
    assert relative_error.max() <= relative_depth / 2


def test_weak_perspective_is_exact_on_the_reference_plane_and_scales_by_m():
    rng = np.random.default_rng(16)
    f, z0 = 0.012, 3.0
    points = seed_scene(rng, z0, 0.0)
    np.testing.assert_allclose(project_weak_perspective(points, f, z0), f * points[:, :2] / points[:, 2:], rtol=1e-12)
    # |P'Q'| = m |PQ| for segments parallel to the image plane (seed 1.1.2)
    image = project_weak_perspective(points, f, z0)
    np.testing.assert_allclose(
        np.linalg.norm(image[1:] - image[:-1], axis=1),
        f / z0 * np.linalg.norm(points[1:, :2] - points[:-1, :2], axis=1),
        rtol=1e-12,
    )


def test_orthographic_is_weak_perspective_with_m_minus_one():
    rng = np.random.default_rng(17)
    points = rng.normal(size=(50, 3))
    np.testing.assert_array_equal(project_orthographic(points), points[:, :2])
    np.testing.assert_allclose(project_weak_perspective(points, f=-2.5, z0=2.5), points[:, :2], rtol=1e-15)


def test_affine_camera_generalises_weak_perspective_and_keeps_midpoints():
    rng = np.random.default_rng(18)
    f, z0 = 0.012, 3.0
    m = f / z0
    points = seed_scene(rng, z0, 0.5)
    A = np.array([[-m, 0, 0, 0], [0, -m, 0, 0]])
    np.testing.assert_allclose(project_affine(points, A), project_weak_perspective(points, f, z0), rtol=1e-15)
    # an affine camera maps the midpoint of a segment to the midpoint of its
    # image (perspective does not)
    A = rng.normal(size=(2, 4))
    p, q = points[:200], points[200:]
    np.testing.assert_allclose(
        project_affine((p + q) / 2, A), (project_affine(p, A) + project_affine(q, A)) / 2, rtol=0, atol=1e-12
    )
    with pytest.raises(InvalidInputError, match="A must have shape"):
        project_affine(points, np.eye(3))
