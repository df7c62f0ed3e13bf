"""Per-frame detection cost: our ``detect()`` vs plain OpenCV, board present and absent.

Frames are rendered with :func:`camcal_ros.sim.render.render_target` (exact
inverse mapping through the lens, 3x3 supersampled edges) on a cluttered
background, blur sigma 0.7 px and grey-level noise sigma 2; the frames without a
board are the same clutter with the same blur and noise. The camera keeps the
field of view of camera A (fx = 0.9375 x width) and mild plumb_bob distortion at
every resolution; board poses as in :mod:`bench.scene` (9x6, 25 mm, 0.4–1.2 m).

References, on the very same frames:

* **plain OpenCV**: ``cv2.findChessboardCorners`` (default flags
  ADAPTIVE_THRESH | NORMALIZE_IMAGE) at full resolution, then ``cornerSubPix``
  with an 11x11 window (half-window 5) when found — what a straightforward
  implementation does;
* **OpenCV + FAST_CHECK**: the same plus ``CALIB_CB_FAST_CHECK`` (what ROS's
  camera_calibration passes), for context.

Corner error is measured against the projected truth (ordering-independent: the
better of the given and the reversed order).

A second, untimed set checks recall beyond the easy poses: harder 640x480
renders (board 0.8-2.4 m away, so squares of 5-20 px, tilted up to 60°, blur
0.3-2.5 px, contrast down to 20 %, vignetting) found by ours and by plain OpenCV.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager

import cv2
import numpy as np

from .common import BenchConfig, Result, fmt, median, optional_import, ratio
from .plot import bar_plot
from .scene import apply, board_points, random_board_poses

NAME = "detection_speed"
RESOLUTIONS = ((640, 480), (1280, 720), (1920, 1080))
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
PATTERN = (9, 6)


def _camera(width, height):
    from camcal_ros.core.intrinsics import Distortion, Intrinsics

    f = 0.9375 * width
    return (Intrinsics(fx=f, fy=f, cx=(width - 1) / 2 + 1.3, cy=(height - 1) / 2 - 0.7),
            Distortion("plumb_bob", (-0.12, 0.03, 0.0005, -0.0003, 0.0)))


def make_frames(width, height, n_with, n_without, seed):
    """Rendered frames: list of (gray uint8, true corners (54, 2) or None)."""
    from camcal_ros.core.projection import project
    from camcal_ros.core.targets import Chessboard
    from camcal_ros.sim.render import clutter_background, render_target

    intr, dist = _camera(width, height)
    board = Chessboard(cols=PATTERN[0], rows=PATTERN[1], square_size_m=0.025)
    rng = np.random.default_rng(seed)
    obj = board_points()
    # the margin keeps the quiet zone (one square) in view: detectors need it
    poses = random_board_poses(n_with, intr, dist, rng, image_size=(width, height),
                               margin_px=0.12 * width, max_tilt_deg=40.0)
    frames = []
    for T in poses:
        img = render_target(board, intr, dist, T, (width, height), supersample=3, blur_sigma_px=0.7,
                            noise_sigma=2.0, background="clutter", rng=rng)
        frames.append((img, project(apply(T, obj), intr, dist)))
    for _ in range(n_without):
        scene = clutter_background((width, height), rng)
        img = 255.0 * (0.08 + 0.84 * scene)
        img = cv2.GaussianBlur(img, (0, 0), 0.7) + rng.normal(0.0, 2.0, img.shape)
        frames.append((np.clip(np.round(img), 0, 255).astype(np.uint8), None))
    return frames


def make_hard_frames(n, seed):
    """Harder 640x480 renders: list of (gray uint8, true corners (54, 2))."""
    from camcal_ros.core.projection import project
    from camcal_ros.core.targets import Chessboard
    from camcal_ros.sim.render import render_target

    w, h = 640, 480
    intr, dist = _camera(w, h)
    board = Chessboard(cols=PATTERN[0], rows=PATTERN[1], square_size_m=0.025)
    rng = np.random.default_rng(seed)
    obj = board_points()
    frames = []
    for T in random_board_poses(n, intr, dist, rng, image_size=(w, h), margin_px=0.06 * w,
                                max_tilt_deg=60.0, distance_m=(0.8, 2.4)):
        black = rng.uniform(0.05, 0.4)
        img = render_target(board, intr, dist, T, (w, h), supersample=3, blur_sigma_px=rng.uniform(0.3, 2.5),
                            noise_sigma=rng.uniform(1.0, 4.0), vignetting=rng.uniform(0.0, 0.5),
                            background="clutter", rng=rng, black_level=black,
                            white_level=rng.uniform(black + 0.2, 0.95))
        frames.append((img, project(apply(T, obj), intr, dist)))
    return frames


def _cell(ms, n) -> str:
    """Time with the number of frames behind it: ``"12.3 (10)"``."""
    return "not measured" if not n else f"{fmt(ms)} ({n})"


def _display(path) -> str:
    from .common import REPO_ROOT

    try:
        return str(path.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def _cheaper_note(summary) -> str:
    """A sentence naming the resolutions where ours costs less than plain OpenCV with a board in view."""
    cheaper = [g for g, v in summary.items() if ratio(v["ours"]["board_ms"], v["plain"]["board_ms"]) < 1.0]
    if not cheaper:
        return ""
    return (f" At {', '.join(g.replace('x', '×') for g in cheaper)} ours is the cheaper of the two with a board in "
            "view (plain OpenCV's adaptive thresholds and quad search run over the whole frame; ours binarises the "
            "search image once).")


def opencv_plain(gray, fast_check=False):
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    if fast_check:
        flags |= cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(gray, PATTERN, flags=flags)
    if not found:
        return None
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(float)


def _corner_error(found, truth):
    """RMS px of found vs true corners, in the better of the two orderings."""
    if found is None or truth is None or len(found) != len(truth):
        return float("nan")
    e1 = np.sqrt(np.mean(np.sum((found - truth) ** 2, axis=1)))
    e2 = np.sqrt(np.mean(np.sum((found[::-1] - truth) ** 2, axis=1)))
    return float(min(e1, e2))


def _time_interleaved(calls, reps):
    """Median wall time per method over ``reps`` rounds, the methods taking turns
    within a round (so that a load spike hits all of them alike) in an order that
    rotates from round to round, and each result.

    A method whose call takes > 0.5 s runs once only (plain OpenCV on frames
    without a board). Returns ``{name: (seconds, result)}``.
    """
    times = {m: [] for m in calls}
    out = {}
    names = list(calls)
    for k in range(reps):
        # the order rotates: a call after a heavy one finds its caches cold, and
        # each method should follow each other one as often
        for m in names[k % len(names):] + names[: k % len(names)]:
            fn = calls[m]
            if times[m] and times[m][-1] > 0.5:
                continue
            t0 = time.perf_counter()
            out[m] = fn()
            times[m].append(time.perf_counter() - t0)
    return {m: (median(times[m]), out[m]) for m in calls}


#: the stages of detect() on a found chessboard: (label, function name in
#: camcal_ros.core.detection's namespace, looked up there at call time)
STAGES = (
    ("find: quick attempt or lattice + decode", "_find_chessboard"),
    ("orient the corners", "_orient_chessboard"),
    ("refine: cornerSubPix passes, quality figures, windows (incl. final cornerSubPix)", "_refine_corners"),
    ("repair corners off the lattice", "_repair_misfits"),
    ("quality figures around the refined corners", "_quality_on"),
    ("saddle refinement", "_saddle_refine"),
    ("consistency check (incl. re-refinement)", "check_corners"),
    ("Detection record, homography RMS", "_make_detection"),
)


@contextmanager
def _stage_clock(det_mod, spent):
    """Wrap the :data:`STAGES` functions of ``det_mod`` so that each call adds its
    exclusive wall time (nested stages subtracted) to ``spent[label]``; restored on exit."""
    saved = {name: getattr(det_mod, name) for _, name in STAGES}
    stack = []

    def wrap(label, fn):
        def timed(*args, **kwargs):
            stack.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t0
                inner = stack.pop()
                spent[label] = spent.get(label, 0.0) + elapsed - inner
                if stack:
                    stack[-1] += elapsed
        return timed

    try:
        for label, name in STAGES:
            setattr(det_mod, name, wrap(label, saved[name]))
        yield
    finally:
        for name, fn in saved.items():
            setattr(det_mod, name, fn)


def stage_breakdown(det_mod, board, frames, reps):
    """Where ``detect()`` spends its time on ``frames`` (list of (gray, truth)),
    beside plain OpenCV's two calls on the same frames, taking turns per round.

    Returns ``{"stages": {label: mean over frames of the per-frame median, s},
    "total": same for the whole call, "plain_find": findChessboardCorners,
    "plain_subpix": its cornerSubPix (half-window 5), "by_refinement":
    {estimator: {"frames", "total", "stages"}}}``.
    """
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    per_frame = []
    for gray, _ in frames:
        rounds = {"stages": [], "total": [], "find": [], "subpix": []}
        refinement = None
        for k in range(reps):
            def ours():
                spent = {}
                with _stage_clock(det_mod, spent):
                    t0 = time.perf_counter()
                    det = det_mod.detect(gray, board)
                    rounds["total"].append(time.perf_counter() - t0)
                rounds["stages"].append(spent)
                return det.refinement if det is not None else "not found"

            def plain():
                t0 = time.perf_counter()
                found, corners = cv2.findChessboardCorners(gray, PATTERN, flags=flags)
                rounds["find"].append(time.perf_counter() - t0)
                if found:
                    t0 = time.perf_counter()
                    cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA)
                    rounds["subpix"].append(time.perf_counter() - t0)

            if k % 2:  # the order alternates, as in _time_interleaved
                plain()
                refinement = ours()
            else:
                refinement = ours()
                plain()
        stages = {label: median([r.get(label, 0.0) for r in rounds["stages"]]) for label, _ in STAGES}
        per_frame.append({"refinement": refinement, "stages": stages, "total": median(rounds["total"]),
                          "find": median(rounds["find"]),
                          "subpix": median(rounds["subpix"]) if rounds["subpix"] else float("nan")})

    def mean_of(rows):
        return {"frames": len(rows),
                "total": float(np.mean([r["total"] for r in rows])),
                "stages": {label: float(np.mean([r["stages"][label] for r in rows])) for label, _ in STAGES},
                "plain_find": float(np.mean([r["find"] for r in rows])),
                "plain_subpix": float(np.nanmean([r["subpix"] for r in rows]))}

    out = mean_of(per_frame)
    out["by_refinement"] = {k: mean_of([r for r in per_frame if r["refinement"] == k])
                            for k in sorted({r["refinement"] for r in per_frame})}
    return out


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Detection cost per frame (ours vs plain cv2.findChessboardCorners)", config)
    sim, why = optional_import("camcal_ros.sim.render")
    det_mod, why_det = optional_import("camcal_ros.core.detection")
    if sim is None:
        res.skip("everything", why)
        return res.finish(ran_anything=False)
    if det_mod is None:
        res.skip("camcal_ros detect()", why_det)
    from camcal_ros.core.targets import Chessboard

    board = Chessboard(cols=PATTERN[0], rows=PATTERN[1], square_size_m=0.025)
    resolutions = config.pick(smoke=RESOLUTIONS[:1], quick=RESOLUTIONS, full=RESOLUTIONS)
    n_each = config.pick(smoke=1, quick=2, full=10)
    # frames with a board cost milliseconds: more rounds steady their medians on a
    # shared machine; board-less frames cost plain OpenCV seconds, so fewer there
    reps = {"board": config.pick(smoke=1, quick=3, full=9), "empty": config.pick(smoke=1, quick=2, full=3)}
    # plain OpenCV spends seconds on a frame without a board (18 s at 1080p here): once a cell
    # has used this much time, its remaining frames are not measured (the count is reported)
    cell_budget_s = config.pick(smoke=2.0, quick=2.0, full=45.0)
    methods = {"ours": "ours detect()", "plain": "plain OpenCV", "fast": "OpenCV + FAST_CHECK"}
    res.note(f"{n_each} frames with and {n_each} without a board per resolution; each frame timed {reps['board']}× (board) or {reps['empty']}× (no board) per method, "
             "the methods taking turns within each round so that load on a shared machine hits them alike, "
             "in an order rotating from round to round (a call after a heavy one finds its caches cold) "
             "(median; once if a call takes > 0.5 s), then the median over frames. Times are wall-clock per call, "
             f"single process, OpenCV with {cv2.getNumThreads()} threads.")

    summary = {}
    rows = []
    paths = {}  # how ours found the boards (quick attempt, lattice crop, ...)
    refinements = {}  # which sub-pixel estimator ours chose per board
    breakdown = None
    for (w, h) in resolutions:
        t0 = time.perf_counter()
        frames = make_frames(w, h, n_each, n_each, seed=config.seed + w)
        render_s = time.perf_counter() - t0
        per = {m: {"board": [], "empty": [], "found": 0, "false": 0, "err": []} for m in methods}
        for gray, truth in frames:
            key = "board" if truth is not None else "empty"
            calls = {"plain": lambda: opencv_plain(gray)}
            if config.level == "full" or w == 640:  # context only: --quick measures it at VGA alone
                calls["fast"] = lambda: opencv_plain(gray, fast_check=True)
            if det_mod is not None:
                calls["ours"] = lambda: det_mod.detect(gray, board)
            calls = {m: c for m, c in calls.items() if sum(per[m][key]) <= cell_budget_s}
            for m, (t, out) in _time_interleaved(calls, reps[key]).items():
                if m == "ours" and out is not None:
                    path = out.method.split("(")[-1].split(")")[0] if "(" in out.method else out.method
                    paths[path] = paths.get(path, 0) + 1
                    refinements[out.refinement] = refinements.get(out.refinement, 0) + 1
                    uv = np.full((board.object_points.shape[0], 2), np.nan)
                    uv[np.asarray(out.ids)] = out.image_points
                    out = uv
                per[m][key].append(t)
                if out is not None:
                    if truth is not None:
                        per[m]["found"] += 1
                        per[m]["err"].append(_corner_error(out, truth))
                    else:
                        per[m]["false"] += 1
                elif truth is not None and m == "ours":
                    # keep the frames we miss, for whoever improves the detector
                    miss_dir = config.work_dir / "detection_misses"
                    miss_dir.mkdir(parents=True, exist_ok=True)
                    cv2.imwrite(str(miss_dir / f"{w}x{h}_{len(per[m]['board'])}.png"), gray)
        if det_mod is not None and w == 640:
            breakdown = stage_breakdown(det_mod, board, [f for f in frames if f[1] is not None],
                                        config.pick(smoke=1, quick=3, full=9))
        s = {m: {"board_ms": 1e3 * median(v["board"]), "empty_ms": 1e3 * median(v["empty"]),
                 "n_board": len(v["board"]), "n_empty": len(v["empty"]),
                 "found": v["found"], "false_positives": v["false"],
                 "corner_rms_px": median(v["err"]) if v["err"] else None} for m, v in per.items()}
        s["render_s"] = render_s
        summary[f"{w}x{h}"] = s
        for key, label in (("board_ms", "board present"), ("empty_ms", "no board")):
            n_key = "n_board" if key == "board_ms" else "n_empty"
            rows.append([f"{w}×{h}", label] + [_cell(s[m][key], s[m][n_key]) for m in methods] +
                        [fmt(ratio(s["ours"][key], s["plain"][key])), fmt(ratio(s["ours"][key], s["fast"][key]))])
    res.table("Median ms per frame (frames measured)", ["resolution", "frames", "ours", "plain OpenCV", "OpenCV + FAST_CHECK",
                                      "ours / plain", "ours / FAST_CHECK"], rows)
    qrows = []
    for res_name, s in summary.items():
        qrows.append([res_name] + [f"{s[m]['found']}/{n_each}" for m in methods] +
                     [fmt(s[m]["corner_rms_px"]) for m in methods] + [f"{s[m]['false_positives']}" for m in methods])
    res.table("Detections, corner accuracy and false positives",
              ["resolution", "found: ours", "plain", "FAST_CHECK", "corner RMS px: ours", "plain", "FAST_CHECK",
               "false positives: ours", "plain", "FAST_CHECK"], qrows,
              note="Corner RMS: median over found boards of the per-board RMS distance (px) to the projected truth.")
    res.data["summary"] = summary
    if paths:
        res.note("How ours found the boards (all resolutions): " +
                 ", ".join(f"{n} × {p}" for p, n in sorted(paths.items(), key=lambda kv: -kv[1])) +
                 "; refined by " + ", ".join(f"{k} ({n})" for k, n in sorted(refinements.items())) + ".")
    res.note("What ours does per board: one findChessboardCorners attempt on the Otsu-binarised search image "
             "(a board in plain view is found here), else saddle points linked into a lattice and decoded in "
             "the lattice's crop, and OpenCV's stronger detectors only where a whole-board lattice failed to "
             "decode; frames without such a lattice are rejected after the saddle search. The corners are then "
             "refined by cornerSubPix (adaptive windows, light pre-smoothing) on boards whose edge width is "
             "below 0.12 × the corner spacing (sharp boards), and on blurred boards or small squares, where "
             "cornerSubPix's window is squeezed between the neighbouring squares and drifts, as saddle points of "
             "the smoothed image (one or two batched Newton steps for all corners); `Detection.refinement` says "
             "which. Every view then passes the consistency check (each corner against the quadratic its 5×5 "
             "lattice neighbourhood predicts, a cached linear map per board).")
    if breakdown is not None:
        res.data["stage_breakdown_640x480"] = breakdown
        groups = [("all", breakdown)] + [(k, v) for k, v in breakdown["by_refinement"].items()]
        brows = []
        for label, _ in STAGES:
            brows.append([label] + [fmt(1e3 * g["stages"][label]) for _, g in groups])
        for label, key in (("other (input checks, search image, glue)", None), ("total, ours", "total")):
            brows.append([label] + [fmt(1e3 * (g["total"] - sum(g["stages"].values()) if key is None else g["total"]))
                                    for _, g in groups])
        brows.append(["plain: findChessboardCorners"] + [fmt(1e3 * g["plain_find"]) for _, g in groups])
        brows.append(["plain: cornerSubPix (half-window 5)"] + [fmt(1e3 * g["plain_subpix"]) for _, g in groups])
        brows.append(["ours / plain (ratio of the means)"] +
                     [fmt(ratio(g["total"], g["plain_find"] + g["plain_subpix"])) for _, g in groups])
        res.table("Where ours spends its time, 640×480 with a board (ms per frame)",
                  ["stage"] + [f"{k} ({g['frames']} frames)" for k, g in groups], brows,
                  note="Mean over the board frames of each frame's median over rounds; ours and plain OpenCV's two "
                       "calls take turns within each round, in alternating order. Stage times are exclusive wall time (a stage called inside "
                       "another counts for itself only), measured with a wrapper per stage call (about a microsecond "
                       "each). Columns by the sub-pixel estimator ours chose.")
        st = breakdown["stages"]
        find = st["find: quick attempt or lattice + decode"]
        rest = breakdown["total"] - find
        res.note(f"Cost at 640×480 with a board (stage table): ours {fmt(1e3 * breakdown['total'])} ms against plain "
                 f"OpenCV's {fmt(1e3 * (breakdown['plain_find'] + breakdown['plain_subpix']))} ms. Finding the board "
                 f"costs {fmt(1e3 * find)} ms (plain findChessboardCorners {fmt(1e3 * breakdown['plain_find'])} ms, "
                 f"which binarises adaptively); everything after it (orientation, refinement, quality figures, "
                 f"consistency check, the record) {fmt(1e3 * rest)} ms, against {fmt(1e3 * breakdown['plain_subpix'])} ms "
                 "for plain's one cornerSubPix: that is what the lower corner RMS, the checked corners and the quality "
                 "figures cost." + _cheaper_note(summary))
        r640 = ratio(summary["640x480"]["ours"]["board_ms"], summary["640x480"]["plain"]["board_ms"])
        top = sorted(((v, k) for k, v in st.items() if not k.startswith("find")), reverse=True)[:3]
        res.note(f"Goal ours / plain ≤ 1.2 at 640×480 with a board: {fmt(r640)} in the main table "
                 f"({'met' if r640 <= 1.2 else 'not met'}), {fmt(ratio(breakdown['total'], breakdown['plain_find'] + breakdown['plain_subpix']))} "
                 "in the stage table (means over the frames, a separate run over the same frames). The largest "
                 "costs after the find: " + ", ".join(f"{k} {fmt(1e3 * v)} ms" for v, k in top) + ".")

    if det_mod is not None:
        n_hard = config.pick(smoke=2, quick=6, full=20)
        hard = make_hard_frames(n_hard, seed=config.seed + 7)
        found = {"ours": [], "plain": []}
        for gray, truth in hard:
            out = det_mod.detect(gray, board)
            ours = None
            if out is not None:
                ours = np.full((board.object_points.shape[0], 2), np.nan)
                ours[np.asarray(out.ids)] = out.image_points
            found["ours"].append(ours)
            found["plain"].append(opencv_plain(gray))
        both = [k for k in range(n_hard) if found["ours"][k] is not None and found["plain"][k] is not None]
        hard_rows = [["640×480, harder renders", f"{sum(v is not None for v in found['ours'])}/{n_hard}",
                      f"{sum(v is not None for v in found['plain'])}/{n_hard}",
                      f"{sum(found['ours'][k] is None and found['plain'][k] is not None for k in range(n_hard))}",
                      fmt(median([_corner_error(found["ours"][k], hard[k][1]) for k in both]) if both else None),
                      fmt(median([_corner_error(found["plain"][k], hard[k][1]) for k in both]) if both else None)]]
        res.table("Recall on harder renders (untimed)",
                  ["frames", "found: ours", "plain OpenCV", "plain finds, ours misses",
                   "corner RMS px (both found): ours", "plain"], hard_rows,
                  note="Board 0.8-2.4 m away (squares of 5-20 px), tilt up to 60°, blur 0.3-2.5 px, "
                       "contrast 20-90 %, noise 1-4 grey levels, vignetting up to 50 %, on clutter.")
        res.data["hard_renders"] = {"n": n_hard, "found_ours": sum(v is not None for v in found["ours"]),
                                    "found_plain": sum(v is not None for v in found["plain"]),
                                    "plain_only": sum(found["ours"][k] is None and found["plain"][k] is not None
                                                      for k in range(n_hard))}
    if any(s["ours"]["found"] < n_each for s in summary.values() if isinstance(s, dict) and "ours" in s):
        res.note(f"Frames with a board that ours missed are saved in `{_display(config.work_dir / 'detection_misses')}` "
                 "(not committed).")

    groups = list(summary)
    for key, label, file in (("board_ms", "board present", "detection_board.png"),
                             ("empty_ms", "no board", "detection_empty.png")):
        series = [(methods[m], [summary[g][m][key] for g in groups]) for m in methods]
        bar_plot(config.figures_dir / file, groups, series, f"Detection time per frame, {label}", "median ms",
                 logy=True)
        res.figure(file, f"Median detection time per frame, {label} (log scale).")

    if "1280x720" in summary:
        t = summary["1280x720"]["ours"]["empty_ms"]
        res.goal("ours, no board, 1280×720", "≤ 10 ms", f"{fmt(t)} ms (plain OpenCV {fmt(summary['1280x720']['plain']['empty_ms'])} ms)",
                 (t <= 10.0) if det_mod is not None and math.isfinite(t) else None)
    per_res = {g: ratio(s["ours"]["board_ms"], s["plain"]["board_ms"]) for g, s in summary.items()}
    worst = [r for r in per_res.values() if math.isfinite(r)]
    res.goal("ours / plain OpenCV, board present, every resolution", "≤ 1.2",
             ", ".join(f"{g}: {fmt(r)}" for g, r in per_res.items()) if worst else "not measured",
             (max(worst) <= 1.2) if worst else None)
    missed = {g: summary[g]["ours"]["found"] for g in summary}
    res.goal("ours finds every rendered board", f"{n_each}/{n_each} per resolution",
             ", ".join(f"{g}: {v}/{n_each}" for g, v in missed.items()),
             all(v == n_each for v in missed.values()) if det_mod is not None else None)
    return res.finish()
