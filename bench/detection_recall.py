"""Detection recall and corner bias under hard conditions: ours vs each OpenCV detector and their union.

Views are the seeded renders of :mod:`camcal_ros.sim.hard_views` (640x480,
mild barrel distortion, clutter behind the board): blur, small squares, JPEG
quality 30-70, interlaced fields, analogue video noise, strong tilt,
vignetting, and the held-out 640x480 camera's kind of view (13x12 corners,
squares of 19-24 px, blur, noise, JPEG), flat and steeply tilted. Each
condition also has as many board-less frames (the same camera effects on
clutter) for false positives.

References, on the very same frames:

* **SB**: ``cv2.findChessboardCornersSB`` with ``NORMALIZE_IMAGE | EXHAUSTIVE |
  ACCURACY`` (its own sub-pixel corners);
* **classic**: ``cv2.findChessboardCorners`` with ``ADAPTIVE_THRESH |
  NORMALIZE_IMAGE``, then ``cornerSubPix`` at half-windows 5 and 11;
* each of them on the full frame and on the board's crop (the sheet's true
  outline plus one square), and the **union** of all four.

Corner accuracy is measured against the projected truth in id order (for the
references: the better of the given and the reversed order). Per condition:
``|e|`` median and maximum (px), the median of each signed component and the
mean error vector (px), and the outward scale (the least-squares factor ``k`` in
``e = k (truth - centre)``, in per cent). Cost: ours vs classic + cornerSubPix
(half-window 5) on the frames both find, as the median of per-frame ratios.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from .common import BenchConfig, Result, fmt, median, optional_import

NAME = "detection_recall"
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)


def _crop(image, truth, square_px):
    """The board's crop: the corners' bounding box plus two squares (the outer
    squares and the quiet zone), ``(crop, (u0, v0))``."""
    margin = 2.0 * square_px
    h, w = image.shape
    u0, v0 = (max(0, int(np.floor(c - margin))) for c in truth.min(axis=0))
    u1, v1 = np.minimum([w, h], np.ceil(truth.max(axis=0) + margin).astype(int) + 1)
    return np.ascontiguousarray(image[v0:v1, u0:u1]), np.array([u0, v0], dtype=np.float64)


def _opencv(image, pattern, truth, square_px):
    """Every reference on one frame: ``{name: (corners (N, 2) or None, seconds)}``."""
    out = {}
    crop, offset = _crop(image, truth, square_px)
    for where, img, off in (("full", image, np.zeros(2)), ("crop", crop, offset)):
        t0 = time.perf_counter()
        found, corners = cv2.findChessboardCornersSB(img, pattern, flags=SB_FLAGS)
        out[f"sb_{where}"] = (corners.reshape(-1, 2) + off if found else None, time.perf_counter() - t0)
        t0 = time.perf_counter()
        found, corners = cv2.findChessboardCorners(img, pattern, flags=CLASSIC_FLAGS)
        t_find = time.perf_counter() - t0
        for hw in (5, 11):
            if not found:
                out[f"classic{hw}_{where}"] = (None, t_find)
                continue
            t0 = time.perf_counter()
            refined = cv2.cornerSubPix(img, corners.copy(), (hw, hw), (-1, -1), SUBPIX_CRITERIA)
            out[f"classic{hw}_{where}"] = (refined.reshape(-1, 2) + off, t_find + time.perf_counter() - t0)
    return out


def _errors(uv, truth):
    """Signed errors (N, 2) px in the better of the given and reversed orders."""
    a, b = uv - truth, uv[::-1] - truth
    return a if np.sum(a * a) <= np.sum(b * b) else b


def _stats(errors, truths):
    """Accuracy figures over a condition: errors and truths are lists of (N, 2) arrays."""
    if not errors:
        return None
    e = np.vstack(errors)
    norm = np.sqrt((e * e).sum(axis=1))
    # outward scale: e = k (truth - centre of its view), least squares over all views
    r = np.vstack([t - t.mean(axis=0) for t in truths])
    k = float(np.sum(e * r) / np.sum(r * r))
    return {
        "median_px": float(np.median(norm)),
        "max_px": float(norm.max()),
        "median_signed_px": [float(np.median(e[:, 0])), float(np.median(e[:, 1]))],
        "mean_px": [float(e[:, 0].mean()), float(e[:, 1].mean())],
        "outward_scale_percent": 100.0 * k,
        "n_corners": int(len(e)),
    }


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Detection recall and corner bias under hard conditions (ours vs OpenCV's detectors)", config)
    hard, why = optional_import("camcal_ros.sim.hard_views")
    det_mod, why_det = optional_import("camcal_ros.core.detection")
    if hard is None or det_mod is None:
        res.skip("everything", why or why_det)
        return res.finish(ran_anything=False)
    names = list(hard.CONDITIONS)
    names = config.pick(smoke=names[:2] + ["tilt_blur_13x12"], quick=names, full=names)
    n_views = config.pick(smoke=1, quick=4, full=12)
    res.note(
        f"{n_views} views and {n_views} board-less frames per condition, seeds 0..{n_views - 1} of "
        "`camcal_ros.sim.hard_views`; OpenCV " + cv2.__version__ + f" with {cv2.getNumThreads()} threads."
    )
    refs = ["sb_full", "sb_crop", "classic5_full", "classic5_crop"]
    recall_rows, bias_rows, data = [], [], {}
    refinements, paths = {}, {}
    for name in names:
        found = dict.fromkeys(["ours", "union"] + refs, 0)
        false_pos = {"ours": 0, "sb_full": 0, "classic5_full": 0}
        missed_union = 0
        errors = {k: [] for k in ("ours", "sb_full", "classic5_full", "classic11_full")}
        truths = {k: [] for k in errors}
        ratios, dropped, rerefined = [], 0, 0
        estimators = {}  # refinement ours chose in this condition
        for seed in range(n_views):
            view = hard.hard_view(name, seed)
            pattern = view.board.pattern_size
            square_px = float(
                np.median(np.linalg.norm(np.diff(view.truth_uv.reshape(-1, pattern[0], 2), axis=1), axis=2))
            )
            t0 = time.perf_counter()
            det = det_mod.detect(view.image, view.board)
            t_ours = time.perf_counter() - t0
            ref = _opencv(view.image, pattern, view.truth_uv, square_px)
            union = any(ref[k][0] is not None for k in refs)
            found["union"] += union
            for k in refs:
                found[k] += ref[k][0] is not None
            if det is not None:
                found["ours"] += 1
                errors["ours"].append(det.image_points - view.truth_uv[det.ids])
                truths["ours"].append(view.truth_uv[det.ids])
                dropped += len(det.dropped_ids)
                rerefined += len(det.rerefined_ids)
                refinements[det.refinement] = refinements.get(det.refinement, 0) + 1
                estimators[det.refinement] = estimators.get(det.refinement, 0) + 1
                path = det.method.split("(")[-1].split(")")[0]
                paths[path] = paths.get(path, 0) + 1
                if ref["classic5_full"][0] is not None:
                    ratios.append(t_ours / ref["classic5_full"][1])
            elif union:
                missed_union += 1
            for k in ("sb_full", "classic5_full", "classic11_full"):
                if ref[k][0] is not None:
                    errors[k].append(_errors(ref[k][0], view.truth_uv))
                    truths[k].append(view.truth_uv)
            empty = hard.empty_view(seed, name)
            false_pos["ours"] += det_mod.detect(empty, view.board) is not None
            false_pos["sb_full"] += bool(cv2.findChessboardCornersSB(empty, pattern, flags=SB_FLAGS)[0])
            false_pos["classic5_full"] += bool(cv2.findChessboardCorners(empty, pattern, flags=CLASSIC_FLAGS)[0])
        stats = {k: _stats(errors[k], truths[k]) for k in errors}
        data[name] = {
            "n_views": n_views,
            "found": found,
            "union_found_ours_missed": missed_union,
            "false_positives": false_pos,
            "accuracy": stats,
            "cost_ratio_ours_over_classic5": median(ratios) if ratios else None,
            "corners_dropped": dropped,
            "corners_rerefined": rerefined,
            "refinement": estimators,
        }
        recall_rows.append(
            [name]
            + [f"{found[k]}/{n_views}" for k in ["ours"] + refs + ["union"]]
            + [missed_union, f"{false_pos['ours']}/{false_pos['sb_full']}/{false_pos['classic5_full']}"]
            + [fmt(median(ratios)) if ratios else "–", f"{dropped}/{rerefined}"]
            + [", ".join(f"{k} {n}" for k, n in sorted(estimators.items())) or "–"]
        )
        for k, label in (
            ("ours", "ours"),
            ("sb_full", "SB"),
            ("classic5_full", "classic + hw 5"),
            ("classic11_full", "classic + hw 11"),
        ):
            s = stats[k]
            if s is None:
                bias_rows.append([name, label, "–", "–", "–", "–", "–"])
                continue
            bias_rows.append(
                [
                    name,
                    label,
                    fmt(s["median_px"]),
                    fmt(s["max_px"]),
                    f"({s['median_signed_px'][0]:+.3f}, {s['median_signed_px'][1]:+.3f})",
                    f"({s['mean_px'][0]:+.3f}, {s['mean_px'][1]:+.3f})",
                    f"{s['outward_scale_percent']:+.3f}",
                ]
            )
    res.table(
        "Boards found per condition",
        [
            "condition",
            "ours",
            "SB full",
            "SB crop",
            "classic full",
            "classic crop",
            "union of OpenCV",
            "union finds, ours misses",
            "false positives ours/SB/classic",
            "cost ours / classic+cornerSubPix",
            "corners dropped/re-refined",
            "refined by",
        ],
        recall_rows,
        note="Cost: median over frames both find of ours' time over classic findChessboardCorners + cornerSubPix "
        "(half-window 5) on the full frame, timed in the same run.",
    )
    res.table(
        "Corner accuracy and bias against the rendered truth (full-frame detections)",
        [
            "condition",
            "estimator",
            "median |e| px",
            "max |e| px",
            "median signed (u, v) px",
            "mean (u, v) px",
            "outward scale %",
        ],
        bias_rows,
    )
    res.note(
        "Per condition, ours refines by cornerSubPix (adaptive windows) where the board's edge width is below "
        "0.12 × the corner spacing, and as saddle points of the smoothed image where it is not (blur, small squares: "
        "cornerSubPix's window is squeezed between the neighbouring squares there and drifts); the 'refined by' "
        "column counts the views. The cost column times ours and classic + cornerSubPix once each per frame, "
        "between OpenCV's SB runs (cold caches), unlike the repeated interleaved timing of "
        "bench/detection_speed.py; views the quick binary attempt misses (blur, small squares, steep tilt) are "
        "found in the saddle lattice's crop, where OpenCV's own cascade runs, and cost more."
    )
    res.note(
        "The synthetic recordings' low fx (−1.2σ mean over 5 `camcal synth` recordings, issue 12) came from the "
        "renderer's anti-aliasing at low supersampling, not from a bias of the detector: at supersample 3 (blur "
        "0.6–0.9 px) the corners show outward scales of +0.000 to +0.004 % and mean shifts under 0.003 px, but at "
        "`--supersample 2` their few-hundredths-of-a-pixel quantisation errors repeat from view to view (one 25-view "
        "recording calibrated fx −1.7σ); at supersample 3 the errors stay within 1.5σ, at 6 within 0.6σ. The tests "
        "render at supersample 3."
    )
    res.note(
        "Refinement ours used: "
        + ", ".join(f"{n} × {k}" for k, n in sorted(refinements.items()))
        + "; paths: "
        + ", ".join(f"{n} × {p}" for p, n in sorted(paths.items(), key=lambda kv: -kv[1]))
        + "."
    )
    res.data["conditions"] = data
    total_missed = sum(d["union_found_ours_missed"] for d in data.values())
    res.goal(
        "ours finds every board one of OpenCV's detectors finds",
        "0 missed",
        f"{total_missed} missed",
        total_missed == 0,
    )
    fp = sum(d["false_positives"]["ours"] for d in data.values())
    res.goal("false positives on board-less frames", "0", str(fp), fp == 0)
    worst = max((d["accuracy"]["ours"]["max_px"] for d in data.values() if d["accuracy"]["ours"]), default=float("nan"))
    res.goal("no corner of ours more than 0.5 px off the truth", "≤ 0.5 px", f"{fmt(worst)} px", worst <= 0.5)
    bias = max(
        (
            max(abs(v) for v in d["accuracy"]["ours"]["median_signed_px"])
            for d in data.values()
            if d["accuracy"]["ours"]
        ),
        default=float("nan"),
    )
    res.goal("median signed error of ours, every condition", "≤ 0.02 px", f"{fmt(bias)} px", bias <= 0.02)
    return res.finish()
