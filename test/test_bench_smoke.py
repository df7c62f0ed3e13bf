"""Smoke run of every benchmark: the records and the report are well formed.

Each benchmark runs at the ``smoke`` level (a few seconds) into a temporary
directory. What is checked is the *shape* of what ``make bench`` would commit:
a JSON-serialisable record with a known status, tables whose rows match their
columns and carry the command that reproduces them, goals with a met flag,
figures that exist as decodable PNGs, and a BENCHMARKS.md that shows them.
Timings are never asserted: they depend on the machine.
"""

from __future__ import annotations

import json
import math

import cv2
import pytest

from bench import BENCHMARKS, report
from bench.common import BenchConfig, save_json
from bench.run_all import main as run_all_main
from bench.run_all import run_one

STATUSES = {"ok", "partial", "skipped"}
KEYS = {"name", "title", "status", "level", "command", "elapsed_s", "notes", "goals", "tables", "figures", "data"}


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory):
    """One smoke run of every benchmark, shared by the checks below."""
    out = tmp_path_factory.mktemp("bench")
    config = BenchConfig(level="smoke", out_dir=out, install_peers=False)
    records = {name: run_one(name, config, log=lambda *_: None) for name in BENCHMARKS}
    return config, records


@pytest.mark.parametrize("name", BENCHMARKS)
def test_record_is_well_formed(smoke_runs, name):
    config, records = smoke_runs
    rec = records[name]
    assert rec["status"] in STATUSES, rec["notes"] + [rec["data"].get("traceback", "")]
    assert KEYS <= set(rec), KEYS - set(rec)
    assert rec["name"] == name and rec["level"] == "smoke"
    assert rec["command"] == f"python -m bench.run_all --smoke --only {name}"
    json.dumps(rec, allow_nan=False)  # strict JSON: NaN/inf must have become null
    if rec["status"] == "skipped":
        assert any("skipped" in n for n in rec["notes"]), "a skipped benchmark must say why"
        return
    assert rec["tables"], "a benchmark that ran must report at least one table"
    for tab in rec["tables"]:
        assert tab["title"] and tab["columns"] and tab["command"] == rec["command"]
        assert tab["rows"], f"table {tab['title']!r} is empty"
        for row in tab["rows"]:
            assert len(row) == len(tab["columns"]), (tab["title"], row)
    for goal in rec["goals"]:
        assert set(goal) == {"goal", "target", "measured", "met"}
        assert goal["met"] in (True, False, None)
    for fig in rec["figures"]:
        image = cv2.imread(str(config.figures_dir / fig["file"]))
        assert image is not None and image.shape[0] > 100 and image.shape[1] > 100, fig["file"]
        assert fig["caption"]


def test_ratios_are_ratios(smoke_runs):
    """Where the accuracy benchmark ran, its RMS/CRLB ratios are positive finite numbers or missing."""
    _, records = smoke_runs
    rec = records["accuracy"]
    if rec["status"] == "skipped":
        pytest.skip("accuracy benchmark skipped: " + "; ".join(rec["notes"]))
    summary = rec["data"]["summary"]
    seen = 0
    for by_sigma in summary.values():
        for key, entry in by_sigma.items():
            if key == "pose_noise":
                continue
            for estimator in ("ours", "opencv"):
                for stats in entry["planar"][estimator].values():
                    r = stats.get("rms_over_crlb")
                    if r is not None:
                        assert math.isfinite(r) and r > 0
                        seen += 1
            assert all(v > 0 for v in entry["crlb"].values())
    assert seen > 0, "OpenCV always runs, so some ratio must exist"


def test_report_renders_every_record(smoke_runs, tmp_path):
    config, records = smoke_runs
    results = tmp_path / "results"
    for name, rec in records.items():
        save_json(results / f"{name}.json", rec)
    path = report.write_report(results, tmp_path / "BENCHMARKS.md", config.figures_dir)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# camcal_ros benchmarks")
    for rec in records.values():
        assert f"## {rec['title']}" in text
        for tab in rec["tables"]:
            assert tab["title"] in text
        for fig in rec["figures"]:
            assert fig["file"] in text
    assert "reproduce" in text.lower()


def test_run_all_cli_writes_results_and_report(tmp_path):
    code = run_all_main(["--smoke", "--only", "solver_speed", "--out", str(tmp_path), "--no-install"])
    assert code == 0
    rec = json.loads((tmp_path / "results" / "solver_speed.json").read_text())
    assert rec["status"] in STATUSES
    info = json.loads((tmp_path / "results" / "_sysinfo.json").read_text())
    assert info["blas"]["env"]["OPENBLAS_NUM_THREADS"] is not None  # recorded, whatever it is
    assert "solver_speed" in (tmp_path / "BENCHMARKS.md").read_text(encoding="utf-8")
