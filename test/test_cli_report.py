"""``camcal report``: the pictures drawn from a real report.json (``camcal synth`` -> ``camcal calibrate``).

Checks that each picture shows all of its data (one SVG mark per residual,
per view, per corner, per grid point), that the distortion arrows are where the
model puts the points (against OpenCV's projection, 1e-6 px), that the HTML is
one self-contained file, and that the PNG decodes at the requested width.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

from camcal_ros.cli import main
from camcal_ros.report.data import ReportData, load_report
from camcal_ros.report.plots import PALETTE, distortion_field, hex_to_rgb

SVG_NS = "{http://www.w3.org/2000/svg}"


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def report_path(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("report")
    bag = directory / "synth.mcap"
    code, _, err = run_cli("synth", "--output", bag, "--views", "25", "--seed", "9", "--supersample", "2")
    assert code == 0, err
    path = directory / "report.json"
    code, _, err = run_cli("calibrate", bag, "--output", directory / "camera.yaml", "--report", path)
    assert code == 0, err
    return path


@pytest.fixture(scope="module")
def report(report_path) -> dict:
    return json.loads(report_path.read_text())


def _svgs(html: str) -> dict:
    """id -> parsed <svg> element (each must be well-formed XML on its own)."""
    return {
        m.group(1): ET.fromstring(m.group(0))
        for m in re.finditer(r'<svg xmlns="http://www.w3.org/2000/svg" class="plot" id="([^"]+)".*?</svg>', html, re.S)
    }


def _count(svg, tag: str, cls: str) -> int:
    return sum(1 for e in svg.iter(SVG_NS + tag) if e.get("class") == cls)


def test_html_shows_every_residual_view_corner_and_parameter(report_path, report, tmp_path):
    out = tmp_path / "report.html"
    code, stdout, stderr = run_cli("report", report_path, "--output", out)
    assert code == 0, stderr
    html = out.read_text(encoding="utf-8")
    svgs = _svgs(html)
    assert set(svgs) == {"residuals", "per-view-rms", "coverage", "distortion", "projection-uncertainty"}
    n_points, n_views = len(report["residuals"]), len(report["views_used"])
    assert _count(svgs["residuals"], "circle", "residual") == n_points
    assert _count(svgs["residuals"], "circle", "rms-circle") == 1
    assert _count(svgs["per-view-rms"], "rect", "bar") == n_views
    assert _count(svgs["coverage"], "circle", "corner") == n_points
    assert _count(svgs["coverage"], "rect", "cell") + _count(svgs["coverage"], "rect", "empty-cell") == 24
    assert _count(svgs["distortion"], "line", "arrow") == 16 * 12
    # mrcal's picture: one cell per grid point of the report's projection uncertainty
    grid = np.array(report["projection_uncertainty"]["std_px"], dtype=float)
    assert grid.shape == (12, 16) and np.all(np.isfinite(grid)) and np.all(grid > 0)
    assert _count(svgs["projection-uncertainty"], "rect", "uncertainty") == grid.size
    # bar heights are proportional to the per-view RMS
    bars = [e for e in svgs["per-view-rms"].iter(SVG_NS + "rect") if e.get("class") == "bar"]
    heights = np.array([float(b.get("height")) for b in bars])
    rms = np.array(report["per_view_rms_px"])
    np.testing.assert_allclose(heights / heights.max(), rms / rms.max(), atol=0.02)
    # parameter table: one row per intrinsic and coefficient, with the truth columns
    table = re.search(r'<table class="parameters">(.*?)</table>', html, re.S).group(1)
    assert table.count("<tr>") == 1 + 5 + len(report["distortion"]["names"])
    assert "truth" in table and "error / σ" in table
    # self-contained: nothing fetched, nothing run
    assert (
        "<script" not in html and "src=" not in html and "http://" not in html.replace("http://www.w3.org/2000/svg", "")
    )


def test_distortion_arrows_end_where_opencv_projects_the_ray(report):
    data = ReportData.from_dict(report)
    uv, displacement = distortion_field(data, 16, 12)
    assert uv.shape == (16 * 12, 2) and np.all(np.isfinite(displacement))
    K = data.intrinsics.K
    pinhole = uv - displacement
    rays = np.linalg.solve(K, np.c_[pinhole, np.ones(len(pinhole))].T).T  # (M, 3), z = 1
    projected, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.asarray(data.distortion.coefficients))
    np.testing.assert_allclose(projected.reshape(-1, 2), uv, atol=1e-6)
    # a barrel lens (k1 < 0) pulls the image corners towards the centre
    corner = np.argmax(np.hypot(uv[:, 0] - K[0, 2], uv[:, 1] - K[1, 2]))
    assert np.dot(displacement[corner], uv[corner] - K[:2, 2]) < 0


def test_png_decodes_at_the_requested_width_with_the_plots_drawn(report_path, tmp_path):
    out = tmp_path / "report.png"
    code, _, stderr = run_cli("report", report_path, "--output", out, "--width", "1000")
    assert code == 0, stderr
    image = cv2.imdecode(np.frombuffer(out.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.ndim == 3 and image.shape[1] == 1000
    from camcal_ros.report.png import render_png

    assert image.shape == render_png(load_report(report_path), 1000).shape
    # the first view's colour is on the page (its residual dots, bar and corners)
    r, g, b = hex_to_rgb(PALETTE[0])
    close = np.all(np.abs(image.astype(int) - [b, g, r]) <= 8, axis=2)
    assert close.sum() > 200
    # and the page is not mostly blank
    assert (image.min(axis=2) < 200).mean() > 0.05


def test_a_report_without_image_points_still_renders(report, tmp_path):
    bare = {k: v for k, v in report.items() if k not in ("image_points", "views")}  # what /camcal/save writes
    path = tmp_path / "bare.json"
    path.write_text(json.dumps(bare))
    code, _, stderr = run_cli("report", path, "--output", tmp_path / "bare.html")
    assert code == 0, stderr
    assert "no image points" in stderr
    svgs = _svgs((tmp_path / "bare.html").read_text())
    assert _count(svgs["coverage"], "circle", "corner") == 0
    assert _count(svgs["residuals"], "circle", "residual") == len(report["residuals"])


def test_not_a_report_and_unknown_format_are_errors(report_path, tmp_path):
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"rms_px": 0.1}))
    code, _, stderr = run_cli("report", other, "--output", tmp_path / "x.html")
    assert code == 1 and "missing" in stderr and "residuals" in stderr
    code, _, stderr = run_cli("report", report_path, "--output", tmp_path / "x.pdf")
    assert code == 1 and ".html or .png" in stderr
    assert not (tmp_path / "x.html").exists() and not (tmp_path / "x.pdf").exists()


def test_a_report_of_an_unknown_version_is_refused_by_name(report, tmp_path):
    assert report["report_version"] == 1 and report["source"]["kind"] == "recording"
    newer = tmp_path / "newer.json"
    newer.write_text(json.dumps(dict(report, report_version=2)))
    code, _, stderr = run_cli("report", newer, "--output", tmp_path / "x.html")
    assert code == 1 and "report_version 2 is not one this camcal_ros reads (0, 1): update camcal_ros" in stderr
    assert not (tmp_path / "x.html").exists()
    # a report written before versioning (the plain result dict) still renders
    legacy = tmp_path / "legacy.json"
    legacy.write_text(json.dumps({k: v for k, v in report.items() if k != "report_version"}))
    assert run_cli("report", legacy, "--output", tmp_path / "y.html")[0] == 0
