"""Calibration time vs number of views: ours vs ``cv2.calibrateCamera`` on identical corners.

Corner sets: 10 ... 1000 views of the 9x6 board through camera A
(:data:`bench.scene.CAMERAS`), sigma = 0.3 px noise, one fixed noise draw per size;
ours and OpenCV get the same arrays in the same process, plumb_bob with k3 fixed.
Our time includes the initialisation (Zhang + homography poses; DLT for known poses)
and the uncertainty computation, OpenCV's its own initialisation. Each cell runs in
a forked child with a memory and time limit (:func:`bench.common.run_isolated`), so a
solver that explodes at one size costs that cell only; the clock is read inside
the child around the call alone.

Known poses: there is no OpenCV known-pose calibration, so ``calibrate_known_poses``
is shown against ``cv2.calibrateCamera`` on the same corners — the tool a user would
otherwise run.
"""

from __future__ import annotations

import math

import numpy as np

from . import ours, peers
from .common import BenchConfig, Result, fmt, median, ratio, run_isolated, timed_reps
from .plot import line_plot
from .scene import CAMERAS, make_scene

NAME = "solver_speed"
SIGMA_PX = 0.3


def _fit_exponent(views, times, min_views=50) -> float:
    """Slope of log(time) vs log(views) over sizes >= ``min_views`` (NaN with < 2 points)."""
    pts = [(v, t) for v, t in zip(views, times) if v >= min_views and t is not None and math.isfinite(t) and t > 0]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Solver speed vs number of views (ours vs cv2.calibrateCamera)", config)
    sizes = config.pick(smoke=(10, 20), quick=(10, 20, 50, 100, 200, 400, 1000), full=(10, 20, 50, 100, 200, 400, 1000))
    max_reps = config.pick(smoke=1, quick=3, full=5)
    # fewer repetitions where one solve is slow: a cell stops repeating once it would exceed this
    cell_budget_s = config.pick(smoke=5.0, quick=4.0, full=60.0)
    timeout_s = config.pick(smoke=30.0, quick=20.0, full=180.0)
    have_ours, why_not = ours.available()
    if not have_ours:
        res.skip("camcal_ros (ours)", why_not)
    intr = CAMERAS["A (fx=fy=600)"]

    methods = {"opencv": "cv2.calibrateCamera", "ours_planar": "ours calibrate_planar",
               "ours_known": "ours calibrate_known_poses"}
    times = {m: {} for m in methods}
    cpu_times = {m: {} for m in methods}
    reps_used = {m: {} for m in methods}
    failures = {m: {} for m in methods}
    agreement = {}
    gave_up = set()
    for V in sizes:
        scene = make_scene(intr, V, seed=config.seed + 1000 + V)
        rng = np.random.default_rng([config.seed, V])
        obj = [scene.object_points] * V
        uv = list(scene.noisy(SIGMA_PX, rng))
        poses = scene.T_world_tracked
        calls = {"opencv": lambda: peers.opencv_calibrate(obj, uv, scene.image_size, fix_k3=True),
                 "ours_planar": lambda: ours.calibrate_planar(obj, uv, scene.image_size),
                 # exact poses (the scene's are): the figure BENCHMARKS.md has measured
                 "ours_known": lambda: ours.calibrate_known_poses(obj, uv, poses, scene.image_size,
                                                                  pose_sigma_m=None, pose_sigma_rad=None)}
        solved = {}  # method -> parameters, to check both solved to the same minimum
        for m, call in calls.items():
            if m != "opencv" and not have_ours:
                continue
            if m in gave_up:
                failures[m][V] = "not attempted: a smaller size already failed or timed out"
                continue
            status, value = run_isolated(lambda call=call: _time_and_params(call, max_reps, cell_budget_s), timeout_s)
            if status != "ok":
                failures[m][V] = f"{status}: {value}"
                gave_up.add(m)
                continue
            t, cpu, params = value
            times[m][V] = median(t)
            cpu_times[m][V] = median(cpu)
            reps_used[m][V] = len(t)
            solved[m] = params
        if "opencv" in solved and "ours_planar" in solved:
            agreement[V] = max(abs(solved["opencv"][k] - solved["ours_planar"][k]) for k in ("fx", "fy", "cx", "cy"))

    rows = []
    for V in sizes:
        t_cv = times["opencv"].get(V)
        row = [V, V * 54]
        for m in methods:
            t = times[m].get(V)
            row.append(f"{1e3 * t:.1f} ({reps_used[m][V]})" if t is not None else _why(failures[m].get(V)))
        row += [fmt(ratio(times["ours_planar"].get(V), t_cv)), fmt(ratio(times["ours_known"].get(V), t_cv)),
                fmt(ratio(cpu_times["ours_planar"].get(V), cpu_times["opencv"].get(V))),
                fmt(agreement.get(V), 2)]
        rows.append(row)
    exps = {m: _fit_exponent(list(times[m]), list(times[m].values())) for m in methods}
    res.table("Solve time, median ms (repetitions)",
              ["views", "points", "OpenCV", "ours planar", "ours known-pose", "ours planar / OpenCV",
               "ours known-pose / OpenCV", "ours planar / OpenCV, CPU time", "max |Δ fx fy cx cy| ours vs OpenCV (px)"],
              rows,
              note=f"σ = {SIGMA_PX} px, camera A, plumb_bob with k3 fixed. Fitted exponent of time ∝ views^b over ≥ 50 "
                   f"views: OpenCV b = {fmt(exps['opencv'], 2)}, ours planar b = {fmt(exps['ours_planar'], 2)}, "
                   f"ours known-pose b = {fmt(exps['ours_known'], 2)}. The last column shows both solved the same "
                   "problem to the same minimum. Ratios are of wall time; the CPU-time ratio (process time, this "
                   "process only) is less sensitive to other load on the machine.")
    for m, fails in failures.items():
        for V, why in fails.items():
            if not why.startswith("not attempted"):
                res.note(f"{methods[m]} at {V} views: {why}")
    res.data.update(times_s=times, cpu_s=cpu_times, reps=reps_used, failures=failures, exponents=exps, agreement_px=agreement,
                    sizes=list(sizes))

    series = [(methods[m], list(times[m]), list(times[m].values())) for m in methods if times[m]]
    file = "solver_speed.png"
    line_plot(config.figures_dir / file, series, "Calibration time vs views (9x6 board)", "views", "median time [s]",
              logx=True, logy=True)
    res.figure(file, "Solve time against number of views, log-log; same corners for every solver.")
    ratio_series = [(f"{methods[m]} / OpenCV", [V for V in sizes if V in times[m] and V in times["opencv"]],
                     [ratio(times[m][V], times["opencv"][V]) for V in sizes if V in times[m] and V in times["opencv"]])
                    for m in ("ours_planar", "ours_known") if times[m]]
    if ratio_series:
        file = "solver_speed_ratio.png"
        line_plot(config.figures_dir / file, ratio_series, "Time relative to cv2.calibrateCamera", "views",
                  "time / OpenCV time", logx=True, logy=True, hlines=[("1.0 (goal at >= 50 views)", 1.0), ("1.5 (goal at 20)", 1.5)])
        res.figure(file, "Our solve time divided by OpenCV's on the same corners.")

    for m, label in (("ours_planar", "calibrate_planar"), ("ours_known", "calibrate_known_poses")):
        big = [ratio(times[m].get(V), times["opencv"].get(V)) for V in sizes if V >= 50]
        measured_big = [r for r in big if math.isfinite(r)]
        missing = [V for V in sizes if V >= 50 and V not in times[m]]
        if measured_big or missing:
            text = f"worst {fmt(max(measured_big))}" if measured_big else "no size measured"
            if missing and have_ours:
                text += f"; not measured at {missing} (failed/timed out)"
            met = (bool(measured_big) and max(measured_big) <= 1.0 and not missing) if have_ours else None
            res.goal(f"{label} time / OpenCV at ≥ 50 views", "≤ 1.0", text, met)
        r20 = ratio(times[m].get(20), times["opencv"].get(20))
        if 20 in sizes:
            res.goal(f"{label} time / OpenCV at 20 views", "≤ 1.5", fmt(r20) if math.isfinite(r20) else "not measured",
                     (r20 <= 1.5) if math.isfinite(r20) else None)
    return res.finish()


def _time_and_params(call, max_reps, budget_s):
    holder = {}

    def once():
        holder["r"] = call()

    cpu = []
    t = timed_reps(once, max_reps, budget_s, cpu=cpu)
    return t, cpu, holder["r"].params


def _why(text) -> str:
    if not text:
        return "—"
    if text.startswith("not attempted"):
        return "not run"
    return text.split(":")[0]
