"""Fleet throughput: ``camcal check`` over many recordings, serial vs a local Dask cluster of 1 and 2 workers.

The reference is the serial run in this process (what the command does
without Dask), on the same recordings in the same run. Recordings: tiny
``camcal synth`` files (320x240, 3 key poses, 6 images, ~0.1 MB) copied N
times, checked against a calibration of the same camera; each check reads,
detects, feeds the session and runs the drift check (the per-recording work
of a nightly fleet run, minus the download). Dask timings include starting
the cluster and its worker processes, which a real fleet run pays once.

Memory per recording: the peak of Python/numpy allocations of one check
(tracemalloc, in this process), and the peak RSS of a worker process after
its share of the recordings (imports included).

Run: ``python -m bench.fleet_throughput [--smoke | --quick]`` (stores the record, prints the
section); ``python -m bench.run_all --only fleet_throughput`` also re-renders BENCHMARKS.md.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import functools  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from camcal_ros import fleet  # noqa: E402
from camcal_ros.cli import main as camcal  # noqa: E402
from camcal_ros.commands.check import CheckSpec  # noqa: E402

from .common import BenchConfig, Result  # noqa: E402

NAME = "fleet_throughput"
TITLE = "Fleet: camcal check over many recordings, serial vs Dask workers"
SMALL = ["--resolution", "320x240", "--supersample", "1", "--motion-frames", "0"]


def _quiet(fn, *args):
    """Run a camcal subcommand with its stdout/stderr chatter discarded."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return fn(*args)


def _prepare(work: Path, n: int, views: int) -> tuple[list[str], CheckSpec, int]:
    """``n`` copies of one recording of ``views`` key poses, and the check spec
    (a calibration of the same camera); also the recording's image count."""
    work.mkdir(parents=True, exist_ok=True)
    cal, rec = work / "cal.mcap", work / f"one-{views}.mcap"
    if not (work / "camera.yaml").is_file():
        assert _quiet(camcal, ["synth", "--output", str(cal), "--views", "20", "--seed", "1", *SMALL]) == 0
        code = _quiet(
            camcal,
            ["calibrate", str(cal), "--output", str(work / "camera.yaml"), "--report", str(work / "report.json")],
        )
        assert code == 0
    assert _quiet(camcal, ["synth", "--output", str(rec), "--views", str(views), "--seed", "2", *SMALL]) == 0
    fleet_dir = work / f"fleet-{views}"
    shutil.rmtree(fleet_dir, ignore_errors=True)
    fleet_dir.mkdir()
    paths = []
    for k in range(n):
        shutil.copyfile(rec, fleet_dir / f"robot-{k:03d}.mcap")
        paths.append(str(fleet_dir / f"robot-{k:03d}.mcap"))
    from camcal_ros.bag.reader import BagReader

    images = sum(t.message_count or 0 for name, t in BagReader(rec).topics().items() if "image_raw" in name)
    return paths, CheckSpec(str(work / "camera.yaml"), str(work / "report.json"), min_views=3), images


def _serial(paths: list[str], spec: CheckSpec) -> tuple[float, float, list]:
    available = fleet.dask_available
    fleet.dask_available = lambda: False  # the no-Dask path, measured
    try:
        t0 = time.perf_counter()
        rows = fleet.run_tasks(fleet.check_task, [(p, spec) for p in paths])
        return 0.0, time.perf_counter() - t0, rows
    finally:
        fleet.dask_available = available


def _dask(paths: list[str], spec: CheckSpec, workers: int) -> tuple[float, float, list]:
    import logging

    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(
        n_workers=workers, threads_per_worker=1, dashboard_address=None, silence_logs=logging.ERROR
    ) as cluster:
        with Client(cluster) as client:
            # one check on every worker first: imports and lazy caches, as the serial run had them
            client.run(fleet.check_task, paths[0], spec)
        started = time.perf_counter() - t0
        t0 = time.perf_counter()
        rows = fleet.run_tasks(fleet.check_task, [(p, spec) for p in paths], scheduler=cluster.scheduler_address)
        return started, time.perf_counter() - t0, rows


def run(config: BenchConfig) -> dict:
    res = Result(NAME, TITLE, config)
    work = config.work_dir / "fleet_throughput"
    sizes = [("tiny", 3, config.pick(4, 16, 48)), ("larger", 20, config.pick(2, 6, 16))]
    reps = config.pick(1, 2, 3)
    res.note(
        "Recordings: copies of one `camcal synth` recording (320x240, one sample per pixel) of 3 key poses "
        "(tiny: the test fleet's) or 20 (larger: a short calibration-like sequence); every check is the full "
        f"command's work per recording. This machine: {os.cpu_count()} cores, shared with other work (load "
        "average in the header): a speed-up below the worker count is the other work's share as much as Dask's."
    )
    table, data = [], {}
    peak_mb = math.nan
    for size, views, n in sizes:
        paths, spec, images = _prepare(work, n, views)
        tracemalloc.start()
        fleet.check_task(paths[0], spec)  # warm: imports and caches are not per-recording
        tracemalloc.reset_peak()
        before = tracemalloc.get_traced_memory()[0]
        row = fleet.check_task(paths[0], spec)
        peak_mb = (tracemalloc.get_traced_memory()[1] - before) / 2**20
        tracemalloc.stop()
        assert row["verdict"] == "consistent", row
        runs: list[tuple[str, Any, Callable[[], tuple[float, float, list]]]] = [
            ("serial (no Dask)", "-", functools.partial(_serial, paths, spec))
        ]
        if fleet.dask_available():
            runs += [
                (f"Dask, {w} worker{'s' if w > 1 else ''}", w, functools.partial(_dask, paths, spec, w)) for w in (1, 2)
            ]
        else:
            res.skip(f"Dask runs ({size})", "Dask is not installed (pip install camcal_ros[fleet])")
        # The machine is shared: every configuration runs `reps` times, interleaved, and the
        # fastest is kept (all are in the data), so a burst of other work hits all alike.
        walls: dict[str, list[float]] = {label: [] for label, _, _ in runs}
        best: dict[str, tuple[float, float, list]] = {}
        for _ in range(reps):
            for label, _, fn in runs:
                started, wall, rows = fn()
                assert all(r["verdict"] == "consistent" for r in rows), [r["message"] for r in rows]
                walls[label].append(wall)
                if label not in best or wall < best[label][1]:
                    best[label] = (started, wall, rows)
        serial = best[runs[0][0]][1]
        for label, workers, _ in runs:
            started, wall, rows = best[label]
            table.append(
                [
                    f"{size}: {n} x {images} images, {peak_mb:.1f} MB",
                    label,
                    workers,
                    f"{started:.1f}" if started else "-",
                    f"{wall:.1f}",
                    f"{n / wall:.2f}",
                    f"{serial / wall:.2f}",
                    f"{max(r['peak_rss_mb'] for r in rows):.0f}",
                ]
            )
        data[size] = {"recordings": n, "images": images, "walls_s": walls, "check_peak_alloc_mb": peak_mb}
    res.table(
        "Throughput of camcal check over recordings (same recordings, same run)",
        [
            "recordings (MB: one check's allocations)",
            "run",
            "workers",
            "cluster start + warm-up s",
            "wall s",
            "recordings / s",
            "speed-up vs serial",
            "peak RSS of a process MB",
        ],
        table,
        note=f"Fastest of {reps} interleaved runs each. Wall time from submitting the first recording to the "
        "last row, on a running cluster (its start, paid once per fleet run, in its own column). Memory per "
        "recording: the peak of Python + numpy allocations of one check (tracemalloc); a worker process's RSS "
        "is mostly its imports (numpy, scipy, OpenCV, Dask).",
    )
    res.data.update(data)
    return res.finish()


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.fleet_throughput [--smoke | --quick]`` (see :func:`bench.run_all.run_standalone`)."""
    from .run_all import run_standalone

    return run_standalone(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
