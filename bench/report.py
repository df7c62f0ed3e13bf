"""Render the stored benchmark results as BENCHMARKS.md.

``python -m bench.report [RESULTS_DIR] [OUTPUT.md]`` re-renders without
re-running anything (defaults: bench/results -> BENCHMARKS.md).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from . import BENCHMARKS
from .common import REPO_ROOT, fmt

MET = {True: "✅ met", False: "❌ missed", None: "— not measured"}


def load_results(results_dir: Path) -> tuple[list[dict], dict]:
    results_dir = Path(results_dir)
    records = []
    for name in BENCHMARKS:
        path = results_dir / f"{name}.json"
        if path.exists():
            records.append(json.loads(path.read_text(encoding="utf-8")))
    info_path = results_dir / "_sysinfo.json"
    info = json.loads(info_path.read_text(encoding="utf-8")) if info_path.exists() else {}
    return records, info


def _cell(v) -> str:
    s = v if isinstance(v, str) else fmt(v)
    return s.replace("|", "\\|").replace("\n", " ")


def _load(rec: dict) -> str:
    load = rec.get("load_average")
    return "?" if not load else f"{load[0]:.2f} → {load[1]:.2f}"


def _table(columns, rows) -> list[str]:
    out = ["| " + " | ".join(_cell(c) for c in columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return out


def _machine(info: dict) -> list[str]:
    if not info:
        return ["(no system information recorded)"]
    blas = info.get("blas", {})
    pools = blas.get("pools", [])
    pool_txt = "; ".join(f"{p.get('internal_api')} {Path(str(p.get('library') or p.get('filepath') or '')).name}: "
                         f"{p.get('num_threads')} thread(s)" for p in pools) or "none found"
    env = ", ".join(f"{k}={v}" for k, v in blas.get("env", {}).items() if v is not None) or "none set"
    run = info.get("run", {})
    return [
        f"- CPU: {info.get('cpu_model')}, {info.get('cpu_count')} logical CPUs ({info.get('cpu_affinity')} usable), "
        f"{info.get('memory_gb')} GB RAM; {info.get('platform')}",
        f"- Python {info.get('python')}, numpy {info.get('numpy')}, scipy {info.get('scipy')}, "
        f"OpenCV {info.get('opencv')} ({info.get('opencv_threads')} threads), rclpy {info.get('rclpy') or '—'}, "
        f"camcal_ros {info.get('camcal_ros')} at commit {info.get('git_commit') or '—'}",
        f"- Peers: {info.get('mrcal') or 'mrcal not installed'}",
        f"- BLAS threads in force ({blas.get('source', '?')}): {pool_txt}. Environment: {env}",
        f"- Last invocation: `{run.get('argv', '?')}` ({run.get('level', '?')} level, {run.get('wall_s', '?')} s)",
    ]


def render(records: list[dict], info: dict, figures_rel: str) -> str:
    lines = [
        "# camcal_ros benchmarks",
        "",
        "Every figure here is a **ratio against a reference measured in the same run, on the same data**: "
        "OpenCV (`cv2.calibrateCamera`, `cv2.findChessboardCorners`) and mrcal on identical corners, or the "
        "Cramér–Rao lower bound computed from the Jacobian at the ground truth. Absolute times only mean "
        "something next to their reference on the same machine.",
        "",
        "Reproduce everything with `make bench` (= `python -m bench.run_all`, about the time given per section); "
        "`python -m bench.run_all --quick` is the CI-sized run, `--only NAME` re-runs one section. "
        "Timings use `OPENBLAS_NUM_THREADS=1` (set by `bench/run_all.py` before numpy loads). "
        "RMS reprojection errors are **per 2-D point** (OpenCV's convention) throughout; mrcal's own "
        "per-coordinate figure is converted (× √2). Plots are drawn with OpenCV (`bench/plot.py`); "
        "no benchmark-only dependency is needed except mrcal from Debian, which the bench installs if it can.",
        "",
        "## Goals",
        "",
    ]
    goal_rows = []
    for rec in records:
        for g in rec.get("goals", []):
            goal_rows.append([rec["name"], g["goal"], g["target"], _cell(g["measured"]), MET[g["met"]]])
    lines += _table(["benchmark", "goal", "target", "measured", "status"], goal_rows) if goal_rows else ["(no goals recorded)"]
    lines += ["", "## Machine and software", ""] + _machine(info) + [""]
    for rec in records:
        lines += [f"## {rec['title']}", "",
                  f"Status: **{rec['status']}** · level `{rec['level']}` · {rec['elapsed_s']} s · "
                  f"measured {rec.get('measured_at', '?')} at {rec.get('git_commit') or '?'} · "
                  f"1-min load average {_load(rec)} · "
                  f"reproduce: `{rec['command']}`", ""]
        for note in rec.get("notes", []):
            lines += [f"- {note}"]
        if rec.get("notes"):
            lines.append("")
        for tab in rec.get("tables", []):
            lines += [f"**{tab['title']}**", ""] + _table(tab["columns"], tab["rows"]) + [""]
            if tab.get("note"):
                lines += [f"_{tab['note']}_", ""]
            lines += [f"<sub>Reproduce: `{tab['command']}`</sub>", ""]
        for fig in rec.get("figures", []):
            lines += [f"![{fig['caption']}]({figures_rel}/{fig['file']})", "",
                      f"_{fig['caption']}_ <sub>Reproduce: `{fig['command']}`</sub>", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_report(results_dir: Path, output: Path, figures_dir: Path) -> Path:
    records, info = load_results(results_dir)
    output = Path(output)
    rel = os.path.relpath(Path(figures_dir).resolve(), output.resolve().parent)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(render(records, info, Path(rel).as_posix()), encoding="utf-8")
    return output


if __name__ == "__main__":
    results = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO_ROOT / "bench" / "results"
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else REPO_ROOT / "BENCHMARKS.md"
    print(write_report(results, out, results.parent / "figures"))
