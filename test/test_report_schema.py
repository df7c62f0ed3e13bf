"""The one versioned report schema: producer, version check, JSON encoding, one-line
summary, and the truth comparison the CLI acceptance tests rely on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from scipy.spatial.transform import Rotation
from test_calibrate_known_poses import EXACT, T_CAMERA_WORLD, T_TRACKED_TARGET, tracked_scene

from camcal_ros.core import FileFormatError, calibrate_known_poses, calibrate_planar, invert_transform, make_transform
from camcal_ros.report.data import ReportData
from camcal_ros.report.schema import REPORT_VERSION, build_report, check_version, dumps, summary_line
from camcal_ros.report.truth import compare_with_truth

TRUTH = {
    "fx": 800.0,
    "fy": 795.0,
    "cx": 330.0,
    "cy": 245.0,
    "skew": 0.0,
    "distortion_model": "plumb_bob",
    "D": [-0.25, 0.09, 0.001, -0.0005, 0.0],
    "width": 640,
    "height": 480,
}


class View:
    def __init__(self, image_points, stamp_ns):
        self.image_points = image_points
        self.ids = np.arange(len(image_points))
        self.stamp_ns = stamp_ns
        self.T_world_tracked = None


@pytest.fixture(scope="module")
def planar():
    rng = np.random.default_rng(80)
    obj = chessboard()
    obj_pts, img_pts = observe(rng, obj, random_poses(rng, 12, obj), noise_px=0.3)
    img_pts[3] = img_pts[3].copy()
    img_pts[3][7] += [6.0, -5.0]  # a gross corner: an outlier, so residual rows skip it
    return obj_pts, img_pts, calibrate_planar(obj_pts, img_pts, IMAGE_SIZE, outlier_k_sigma=4.0)


def test_the_report_is_versioned_and_round_trips_through_json(planar):
    _, img_pts, result = planar
    views = [View(i, 1000 * k) for k, i in enumerate(img_pts)]
    names = [f"Image{k}.png" for k in range(len(img_pts))]
    doc = json.loads(dumps(build_report(result, views=views, view_names=names, source={"kind": "images"})))
    assert doc["report_version"] == REPORT_VERSION and doc["producer"].startswith("camcal_ros")
    assert doc["fx"] == pytest.approx(result.intrinsics.fx) and doc["source"] == {"kind": "images"}
    assert (3, 7) in {(v, p) for v, p, _ in result.outliers}
    # every residual row has its observed pixel, from the view and point it names
    points = np.array(doc["image_points"])
    for row in (0, len(points) // 2, len(points) - 1):
        v, p = doc["residual_view"][row], doc["residual_point"][row]
        np.testing.assert_array_equal(points[row], img_pts[v][p])
    observation = doc["views"]["observations"][5]
    assert observation["name"] == "Image5.png" and observation["used"] and observation["stamp_ns"] == 5000
    assert observation["rms_px"] == pytest.approx(result.per_view_rms_px[list(result.views_used).index(5)])
    data = ReportData.from_dict(doc)
    assert data.image_points.shape == (len(result.residuals), 2)


def test_an_unknown_version_is_refused_by_name(planar):
    doc = build_report(planar[2])
    assert check_version(doc) == REPORT_VERSION
    assert check_version({k: v for k, v in doc.items() if k != "report_version"}) == 0  # before versioning
    with pytest.raises(FileFormatError, match="report_version 99 .*update camcal_ros"):
        ReportData.from_dict(dict(doc, report_version=99), "r.json")
    with pytest.raises(FileFormatError, match="report_version '1' .*not written by camcal_ros"):
        check_version(dict(doc, report_version="1"))


def test_the_encoder_writes_null_for_non_finite_and_lists_for_numpy():
    text = dumps({"a": np.float32(1.5), "b": np.arange(3), "c": math.inf, "d": (1, np.int64(2)), "e": {np.nan}})
    assert json.loads(text) == {"a": 1.5, "b": [0, 1, 2], "c": None, "d": [1, 2], "e": [None]}
    assert "NaN" not in text and "Infinity" not in text


def test_summary_line_of_a_result_and_of_its_report(planar):
    result = planar[2]
    line = summary_line(result)
    assert line.startswith(f"RMS {result.rms_px:.3f} px, fx {result.intrinsics.fx:.2f} ± {result.std['fx']:.2g}")
    assert f"(cv {result.std_cross_validation['fx']:.2g})" in line and line.endswith("12 views used, converged")
    assert summary_line(json.loads(dumps(build_report(result)))) == line


def test_compare_with_truth_in_sigma_units_and_the_extrinsic(planar):
    """Errors are estimate - truth, in units of the reported std; the extrinsic error
    is the left perturbation (rotation vector of R_est R_true^T, t_est - t_true)
    and the Mahalanobis distance of its 6-vector."""
    result = planar[2]
    comparison = compare_with_truth(result, TRUTH)
    rows = {r["name"]: r for r in comparison["parameters"]}
    assert rows["fx"]["error"] == pytest.approx(result.intrinsics.fx - 800.0)
    assert rows["fx"]["error_sigma"] == pytest.approx(rows["fx"]["error"] / result.std["fx"])
    assert rows["skew"]["std"] is None and rows["skew"]["error_sigma"] is None  # held fixed
    assert set(rows) == {"fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"}
    assert "extrinsic not compared" in comparison["notes"][0]
    other = compare_with_truth(result, dict(TRUTH, distortion_model="equidistant", width=1280))
    assert "k1" not in {r["name"] for r in other["parameters"]}
    assert any("distortion not compared" in n for n in other["notes"]) and any("1280" in n for n in other["notes"])

    obj_pts, img_pts, X, _ = tracked_scene(np.random.default_rng(81), 15)
    known = calibrate_known_poses(obj_pts, img_pts, X, IMAGE_SIZE, fix="k3", T_tracked_target=T_TRACKED_TARGET, **EXACT)
    wrong = make_transform(Rotation.from_rotvec([0.0, 0.0, 1e-3]).as_matrix(), [2e-3, 0.0, 0.0]) @ T_CAMERA_WORLD
    truth = dict(TRUTH, T_world_camera=invert_transform(wrong).tolist())
    ext = compare_with_truth(known, truth)["extrinsic"]
    w_est = Rotation.from_matrix(known.T_camera_world[:3, :3] @ wrong[:3, :3].T).as_rotvec()
    assert ext["rotation_error_deg"] == pytest.approx(math.degrees(np.linalg.norm(w_est)), rel=1e-9)
    assert ext["translation_error_mm"] == pytest.approx(
        1e3 * np.linalg.norm(known.T_camera_world[:3, 3] - wrong[:3, 3])
    )
    tz = ext["components"]["T_camera_world.tx"]
    assert tz["error_sigma"] == pytest.approx(tz["error"] / known.std["T_camera_world.tx"])
    # a 2 mm / 0.06 deg error is far outside a 15-view exact-pose fit's uncertainty
    assert ext["mahalanobis"] > 5
    assert (
        compare_with_truth(known, dict(TRUTH, T_world_camera=invert_transform(T_CAMERA_WORLD).tolist()))["extrinsic"][
            "mahalanobis"
        ]
        < 5
    )
