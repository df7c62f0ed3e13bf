"""Run the benchmarks and write the report.

Usage::

    python -m bench.run_all            # full run: bench/results/*.json, bench/figures/, BENCHMARKS.md
    python -m bench.run_all --quick    # CI-sized run into out/bench-quick/ (BENCHMARKS.md there)
    python -m bench.run_all --only accuracy [--only solver_speed ...]

``--only`` re-runs some benchmarks and re-renders the report from every stored
result of that output directory, so the committed BENCHMARKS.md stays complete.

BLAS threads: OpenBLAS with 2 threads on these 2 cores made scipy's solves ~3x
slower and erratic (shared/ENVIRONMENT.md), so timings are taken with
``OPENBLAS_NUM_THREADS=1`` (and OMP/MKL likewise). They are set here, before
numpy is first imported, unless already set; the values in force are recorded.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

from . import BENCHMARKS  # noqa: E402
from .common import REPO_ROOT, BenchConfig, save_json  # noqa: E402


def default_out_dir(level: str) -> Path:
    return REPO_ROOT / "bench" if level == "full" else REPO_ROOT / "out" / f"bench-{level}"


def report_path(level: str, out_dir: Path) -> Path:
    """Full runs into the default place write the repository's BENCHMARKS.md."""
    if level == "full" and out_dir.resolve() == (REPO_ROOT / "bench").resolve():
        return REPO_ROOT / "BENCHMARKS.md"
    return out_dir / "BENCHMARKS.md"


def run_one(name: str, config: BenchConfig, log=print) -> dict:
    """Run benchmark ``name``; an exception becomes a ``failed`` record (the others still run)."""
    t0 = time.perf_counter()
    load_before = os.getloadavg()[0]
    try:
        module = importlib.import_module(f"bench.{name}")
        record = module.run(config)
    except Exception as exc:
        record = {"name": name, "title": name, "status": "failed", "level": config.level,
                  "command": config.command(name), "elapsed_s": round(time.perf_counter() - t0, 2),
                  "notes": [f"**failed:** {type(exc).__name__}: {exc}"], "goals": [], "tables": [], "figures": [],
                  "data": {"traceback": traceback.format_exc()}}
    from .sysinfo import git_commit

    record["measured_at"] = time.strftime("%Y-%m-%d %H:%M %Z")
    # other work on the machine skews timings; the 1-minute load average says how much there was
    record["load_average"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    record["git_commit"] = git_commit()
    log(f"[bench] {name}: {record['status']} in {record['elapsed_s']:.1f} s")
    return record


def run_standalone(name: str, argv=None) -> int:
    """``python -m bench.NAME [--smoke | --quick]``: run one benchmark at that level (default full),
    store its record where :func:`main` would and print its goal rows and BENCHMARKS.md section.

    BENCHMARKS.md itself is only ever rendered from the stored records, by :func:`main`
    (``python -m bench.run_all --only NAME``), so no benchmark writes a section of its own.
    """
    from .report import MET, _cell, render

    argv = sys.argv[1:] if argv is None else argv
    level = "smoke" if "--smoke" in argv else "quick" if "--quick" in argv else "full"
    out = default_out_dir(level)
    record = run_one(name, BenchConfig(level=level, out_dir=out, install_peers=False))
    save_json(out / "results" / f"{name}.json", record)
    for g in record["goals"]:
        print(f"| {name} | {g['goal']} | {g['target']} | {_cell(g['measured'])} | {MET[g['met']]} |")
    text = render([record], {}, "bench/figures")
    print(text[text.index("## " + record["title"]) :])
    return 1 if record["status"] == "failed" else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.run_all", description=__doc__.split("\n\n")[0])
    level = parser.add_mutually_exclusive_group()
    level.add_argument("--quick", action="store_const", dest="level", const="quick",
                       help="CI-sized run (a few minutes)")
    level.add_argument("--smoke", action="store_const", dest="level", const="smoke",
                       help="seconds-sized run, what the smoke test uses")
    parser.add_argument("--only", action="append", choices=BENCHMARKS, metavar="NAME",
                        help=f"run only this benchmark (repeatable): {', '.join(BENCHMARKS)}")
    parser.add_argument("--out", type=Path, help="output directory (default: bench/ for full runs, out/bench-LEVEL/ otherwise)")
    parser.add_argument("--seed", type=int, default=BenchConfig.seed, help="base random seed")
    parser.add_argument("--no-install", action="store_true", help="never install mrcal from Debian")
    args = parser.parse_args(argv)
    level_name = args.level or "full"
    out_dir = (args.out or default_out_dir(level_name)).resolve()
    config = BenchConfig(level=level_name, out_dir=out_dir, seed=args.seed,
                         install_peers=not args.no_install and level_name != "smoke")
    names = args.only or list(BENCHMARKS)

    from . import report, sysinfo

    results_dir = out_dir / "results"
    t0 = time.perf_counter()
    for name in names:
        record = run_one(name, config)
        save_json(results_dir / f"{name}.json", record)
    mrcal_note = None
    from . import peers

    if peers.mrcal_available():
        mrcal_note = f"mrcal {peers.mrcal_version()} (Debian), run by /usr/bin/python3"
    info = sysinfo.collect(mrcal_note)
    info["run"] = {"level": level_name, "benchmarks": names, "seed": args.seed,
                   "wall_s": round(time.perf_counter() - t0, 1),
                   "argv": " ".join(["python -m bench.run_all"] + list(argv if argv is not None else sys.argv[1:]))}
    save_json(results_dir / "_sysinfo.json", info)
    path = report.write_report(results_dir, report_path(level_name, out_dir), config.figures_dir)
    print(f"[bench] wrote {path} ({time.perf_counter() - t0:.0f} s)")
    failed = [n for n in names if json.loads((results_dir / f"{n}.json").read_text())["status"] == "failed"]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
