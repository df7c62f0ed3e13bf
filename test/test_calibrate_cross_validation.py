"""Cross-validated std (grouped leave-views-out jackknife) and undetermined parameters.

Scenes from calibration_scenes: a 9x6 board (30 mm) at 0.4-1.2 m, the webcam
camera, 0.3 px Gaussian noise. Under pixel noise alone the jackknife std
estimates the same spread as the formal std: with 20 groups its relative
sampling error is about 1/sqrt(2 * 19) = 16 %, so [0.5, 2] is a > 4-sigma band.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from test_calibrate_known_poses import EXACT, T_TRACKED_TARGET, tracked_scene

from camcal_ros.core import bundle, calibrate_known_poses, calibrate_planar
from camcal_ros.core.calibrate import _undetermined_parameters

INTRINSICS = ("fx", "fy", "cx", "cy")


@pytest.fixture(scope="module")
def planar_scene():
    rng = np.random.default_rng(60)
    obj = chessboard()
    poses = random_poses(rng, 25, obj)
    return rng, obj, poses


def ratios(result, names=INTRINSICS):
    return np.array([result.std_cross_validation[n] / result.std[n] for n in names])


def test_under_pixel_noise_the_jackknife_agrees_with_the_formal_std(planar_scene):
    rng, obj, poses = planar_scene
    obj_pts, img_pts = observe(rng, obj, poses, noise_px=0.3)
    result = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE)
    assert result.cross_validation["groups"] == 20 and result.cross_validation["failed"] == 0
    assert set(result.std_cross_validation) == set(result.parameter_names)
    r = ratios(result, ("fx", "fy", "cx", "cy", "k1", "k2"))
    assert np.all((r > 0.5) & (r < 2.0)), r
    # the gate judges the larger of the two
    for name in INTRINSICS:
        assert result.std_for_gates[name] == max(result.std[name], result.std_cross_validation[name])
    doc = json.loads(json.dumps(result.to_dict()))
    assert doc["std_cross_validation"]["fx"] == pytest.approx(result.std_cross_validation["fx"])
    assert doc["cross_validation"]["method"] == "grouped leave-views-out jackknife"


def test_the_jackknife_sees_a_bent_board_the_formal_std_does_not(planar_scene):
    """A board bowed by 1 mm that the model takes as flat: the estimate moves from
    view to view far beyond the pixel noise. The formal std cannot know; the
    cross-validated one is over 2x larger, and the gate takes it."""
    rng, obj, poses = planar_scene
    centre, extent = obj[:, :2].mean(axis=0), np.ptp(obj[:, :2], axis=0) / 2
    u = (obj[:, :2] - centre) / extent
    bent = obj.copy()
    bent[:, 2] = 1e-3 * ((1 - u[:, 0] ** 2) + (1 - u[:, 1] ** 2))
    obj_pts, img_pts = observe(rng, obj, poses, noise_px=0.3, obj_true=bent)
    result = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE)
    assert np.all(ratios(result, ("cx", "cy")) > 2.0), ratios(result)
    assert result.std_for_gates["cx"] == result.std_cross_validation["cx"] > 2 * result.std["cx"]


def test_too_few_views_for_a_jackknife_say_so():
    rng = np.random.default_rng(61)
    obj = chessboard()
    obj_pts, img_pts = observe(rng, obj, random_poses(rng, 4, obj), noise_px=0.3)
    result = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE)
    assert result.std_cross_validation == {}
    assert "needs at least 5" in result.cross_validation["reason"]
    assert result.std_for_gates == result.std
    off = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE, cross_validate=False)
    assert off.std_cross_validation == {} and "cross_validate=False" in off.cross_validation["reason"]


@pytest.mark.parametrize("noise", ["exact", "auto"])
def test_known_poses_carry_a_cross_validated_std(noise):
    obj_pts, img_pts, X, _ = tracked_scene(np.random.default_rng(62), 20)
    options = EXACT if noise == "exact" else {}
    result = calibrate_known_poses(
        obj_pts, img_pts, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, **options
    )
    names = INTRINSICS + tuple(f"T_camera_world.{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz"))
    r = ratios(result, names)
    assert np.all((r > 0.4) & (r < 2.5)), dict(zip(names, r))


def test_undetermined_parameters_are_named_and_never_zero():
    """A column the residuals do not depend on (and a pair that only acts together)
    is in the null space of the information: named, so its std is inf, not the 0
    a pseudo-inverse gives."""
    rng = np.random.default_rng(63)
    J = rng.normal(size=(40, 4))
    J[:, 1] = 0.0  # no effect
    J[:, 3] = 2.0 * J[:, 2]  # only 2 p2 + p3... acts
    ne = bundle.NormalEquations(J.T @ J, np.zeros(4))
    assert _undetermined_parameters(ne, ("a", "b", "c", "d")) == ("b", "c", "d")
    full = rng.normal(size=(40, 4))
    assert _undetermined_parameters(bundle.NormalEquations(full.T @ full, np.zeros(4)), "abcd") == ()


def test_a_parameter_the_data_cannot_determine_has_infinite_std():
    """A board two corners wide: mrcal's warp basis (1 - x^2) is 0 at both columns
    (x = -1, +1), so warp_x has no effect on any residual. A pseudo-inverse would
    report its std as 0 ("perfectly known"); it is inf, named, and the message says so."""
    rng = np.random.default_rng(64)
    obj = chessboard(cols=2, rows=6)
    obj_pts, img_pts = observe(rng, obj, random_poses(rng, 12, obj), noise_px=0.3)
    result = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE, fix="k3", estimate_board_warp=True)
    assert result.std_undetermined == ("warp_x",)
    assert math.isinf(result.std["warp_x"]) and math.isinf(result.std_cross_validation["warp_x"])
    assert "warp_x not determined by the data" in result.message
    assert all(0 < result.std[n] < math.inf for n in INTRINSICS)
    assert json.loads(json.dumps(result.to_dict()))["std_undetermined"] == ["warp_x"]


def test_the_focal_length_gate_judges_the_larger_sigma():
    """core's quality gate (CalibrationSession.check_gates) on sigma(f): with the limit
    between the formal and the cross-validated relative sigma of fx (a board bowed by
    2 mm: cross-validated about 2x formal), the gate fails; judged by the formal sigma
    alone (no cross-validation) it passes."""
    from camcal_ros.core.config import SessionConfig
    from camcal_ros.core.session import CalibrationSession

    rng = np.random.default_rng(65)
    obj = chessboard()
    poses = random_poses(rng, 25, obj)
    centre, extent = obj[:, :2].mean(axis=0), np.ptp(obj[:, :2], axis=0) / 2
    u = (obj[:, :2] - centre) / extent
    bent = obj.copy()
    bent[:, 2] = 2e-3 * ((1 - u[:, 0] ** 2) + (1 - u[:, 1] ** 2))
    obj_pts, img_pts = observe(rng, obj, poses, noise_px=0.3, obj_true=bent)
    result = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE)
    formal = result.std["fx"] / result.intrinsics.fx
    cv = result.std_cross_validation["fx"] / result.intrinsics.fx
    assert cv > 1.5 * formal, (cv, formal)
    limit = float(np.sqrt(formal * cv))
    session = CalibrationSession(SessionConfig.from_params({"mode": "planar", "gates.max_rel_std_f": limit}))
    assert any(f.startswith("fx uncertainty") for f in session.check_gates(result))
    formal_only = calibrate_planar(obj_pts, img_pts, IMAGE_SIZE, cross_validate=False)
    assert not any(f.startswith("fx uncertainty") for f in session.check_gates(formal_only))
