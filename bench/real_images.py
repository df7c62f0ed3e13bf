"""Real photographs: OpenCV's left/right chessboard samples, ours vs OpenCV vs mrcal vs Bouguet.

Data: ``<shared>/opencv_left_right/{left,right}/*.jpg`` (640x480, 9x6 inner corners,
30 mm squares; ``CAMCAL_SHARED_DATA`` or ``../shared/data`` beside the repository).

Corners come from *our* ``detect()``; ours, ``cv2.calibrateCamera`` and
``mrcal-calibrate-cameras`` all solve from exactly those corners (mrcal reads them
from mrgingham's ``corners.vnl`` cache, width-n 9, board row-major). Two models:
plumb_bob with k3 fixed at 0 (Bouguet's model; mrcal ``LENSMODEL_OPENCV4``) and the
full 5-term plumb_bob (mrcal ``LENSMODEL_OPENCV5``). mrcal runs as its users run it
(outlier rejection and regularisation on), with and without its board-warp term.
Bouguet's toolbox values and the OpenCV reference run (its own corners,
``findChessboardCornersSB``/classic + ``cornerSubPix`` half-window 5) are quoted
from the data set's README / ``opencv_reference.json``.

RMS is per 2-D point for every row (mrcal's per-coordinate figure x sqrt 2).
"""

from __future__ import annotations

import json
import time

import cv2
import numpy as np

from . import ours, peers
from .common import BenchConfig, Result, fmt, median, optional_import, ratio, shared_data_dir

NAME = "real_images"
SET = "opencv_left_right"
SQUARE_M = 0.030
COLS, ROWS = 9, 6
#: Bouguet's Camera Calibration Toolbox, per camera (fx fy cx cy) and after the joint stereo
#: optimisation (kc, 3-4 digits): quoted from <shared>/opencv_left_right/README.md.
BOUGUET = {
    "left": {"fx": 533.004, "fy": 533.153, "cx": 341.586, "cy": 234.259, "k1": -0.288, "k2": 0.097, "k3": 0.0},
    "right": {"fx": 536.983, "fy": 536.569, "cx": 326.472, "cy": 249.333, "k1": -0.289, "k2": 0.107, "k3": 0.0},
}
PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "k3")


def _detect_all(files, det_mod, board):
    """Our detections: per image (name, uv (54, 2) row-major or None, seconds)."""
    out = []
    for path in files:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        t0 = time.perf_counter()
        d = det_mod.detect(gray, board)
        dt = time.perf_counter() - t0
        uv = None
        if d is not None and len(d.ids) == COLS * ROWS:
            uv = np.full((COLS * ROWS, 2), np.nan)
            uv[np.asarray(d.ids)] = d.image_points
        out.append((path.name, uv, dt, gray))
    return out


def _plain_opencv_times(grays):
    times, found = [], 0
    for gray in grays:
        t0 = time.perf_counter()
        ok, c = cv2.findChessboardCorners(gray, (COLS, ROWS), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            cv2.cornerSubPix(gray, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
            found += 1
        times.append(time.perf_counter() - t0)
    return times, found


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Real images: OpenCV's left/right samples (ours vs OpenCV vs mrcal vs Bouguet)", config)
    root = shared_data_dir() / SET
    if not root.is_dir():
        res.skip("everything", f"the shared data set is not available ({root} does not exist; set CAMCAL_SHARED_DATA)")
        return res.finish(ran_anything=False)
    det_mod, why = optional_import("camcal_ros.core.detection")
    if det_mod is None:
        res.skip("everything", why)
        return res.finish(ran_anything=False)
    from camcal_ros.core.targets import Chessboard

    have_ours, why_not = ours.available()
    if not have_ours:
        res.skip("camcal_ros calibration", why_not)
    use_mrcal = config.level != "smoke"
    have_mrcal, mrcal_note = peers.ensure_mrcal(config.install_peers) if use_mrcal else (False, "not used at this level")
    if not have_mrcal:
        res.skip("mrcal", mrcal_note)
    reference = json.loads((root / "opencv_reference.json").read_text()) if (root / "opencv_reference.json").exists() else {}
    cameras = config.pick(smoke=("left",), quick=("left", "right"), full=("left", "right"))
    reps = config.pick(smoke=1, quick=3, full=5)
    board = Chessboard(cols=COLS, rows=ROWS, square_size_m=SQUARE_M)

    det_rows, summary = [], {}
    for cam in cameras:
        files = sorted((root / cam).glob(f"{cam}*.jpg"))
        dets = _detect_all(files, det_mod, board)
        plain_t, plain_found = _plain_opencv_times([g for *_, g in dets])
        used = [(n, uv) for n, uv, _, _ in dets if uv is not None]
        det_ms = 1e3 * median([t for _, _, t, _ in dets])
        det_rows.append([cam, len(files), len(used), plain_found, len(used) * COLS * ROWS, fmt(det_ms),
                         fmt(1e3 * median(plain_t)), fmt(ratio(det_ms, 1e3 * median(plain_t)))])
        names = [n for n, _ in used]
        obj = [board.object_points] * len(used)
        img = [uv for _, uv in used]
        size = (640, 480)
        rows = []
        cam_sum = {"views": names}
        for model_label, fix_k3 in (("plumb_bob, k3 = 0", True), ("plumb_bob 5", False)):
            entries = []
            times_cv, cv = [], None
            for _ in range(reps):
                cv = peers.opencv_calibrate(obj, img, size, fix_k3=fix_k3)
                times_cv.append(cv.solve_s)
            t_cv = median(times_cv)
            if have_ours:
                times_o, o = [], None
                for _ in range(reps):
                    o = ours.calibrate_planar(obj, img, size, fix=ours.FIX_K3 if fix_k3 else ours.FIX_NONE)
                    times_o.append(o.solve_s)
                entries.append(("camcal_ros", o.params, o.rms_px, median(times_o)))
                cam_sum[f"ours {model_label}"] = {"params": o.params, "std": o.std, "rms_px": o.rms_px}
            entries.append(("OpenCV calibrateCamera", cv.params, cv.rms_px, t_cv))
            cam_sum[f"opencv {model_label}"] = {"params": cv.params, "rms_px": cv.rms_px}
            if have_mrcal:
                lens = "LENSMODEL_OPENCV4" if fix_k3 else "LENSMODEL_OPENCV5"
                for warp in ((False,) if fix_k3 else (False, True)):
                    try:
                        m = peers.mrcal_calibrate(config.work_dir / f"mrcal_{cam}", names, img, size, COLS, ROWS, SQUARE_M,
                                                  530.0, lensmodel=lens, warp=warp, glob=f"{cam}*.jpg")
                    except Exception as exc:
                        res.note(f"mrcal {lens} warp={warp} on {cam} failed: {exc}")
                        continue
                    label = f"mrcal {lens[10:]}" + (" + board warp" if warp else "")
                    entries.append((label, m.params, m.rms_px, m.solve_s))
                    cam_sum[f"{label}"] = {"params": m.params, "rms_px": m.rms_px, "outliers": m.extra.get("n_outliers"),
                                           "rms_per_coordinate_px": m.extra.get("rms_per_coordinate_px")}
            ref = reference.get(cam, {}).get("calibrations", {}).get("plumb_bob_fix_k3" if fix_k3 else "plumb_bob_5")
            if ref:
                entries.append(("OpenCV README run (own corners)", ref, ref["rms"], None))  # timed on another run
            if fix_k3:
                entries.append(("Bouguet toolbox (README)", BOUGUET[cam], None, None))
            for label, p, rms, t in entries:
                rows.append([model_label, label, fmt(rms, 4)] + [_param(p, k) for k in PARAMS] +
                            [fmt(None if t is None else 1e3 * t), fmt(ratio(t, t_cv)),
                             fmt(ratio(rms, cv.rms_px), 4) if rms is not None else "—"])
        summary[cam] = cam_sum
        res.table(f"{cam} camera, {len(used)} views, corners from our detect()",
                  ["model", "solver", "RMS px (per point)", "fx", "fy", "cx", "cy", "k1", "k2", "k3", "solve ms",
                   "time / OpenCV", "RMS / OpenCV"], rows,
                  note="Same corners for camcal_ros, OpenCV and mrcal. mrcal's time is the whole "
                       "mrcal-calibrate-cameras process (seeding, outlier rejection, uncertainty, file output); "
                       "the README rows used other corners (findChessboardCornersSB / classic, half-window 5) and "
                       "Bouguet's kc is from his joint stereo solve (3–4 digits).")
        if have_ours:
            o = cam_sum["ours plumb_bob, k3 = 0"]
            res.note(f"{cam}: ours reports ±1σ fx {fmt(o['std'].get('fx'))}, fy {fmt(o['std'].get('fy'))}, "
                     f"cx {fmt(o['std'].get('cx'))}, cy {fmt(o['std'].get('cy'))} px, k1 {fmt(o['std'].get('k1'))} "
                     "(plumb_bob, k3 = 0).")
    res.table("Detection on the real images", ["camera", "images", "boards: ours", "boards: plain OpenCV",
                                               "corners used", "ours ms / image", "plain OpenCV ms / image",
                                               "ours / plain"], det_rows,
              note="Plain OpenCV = findChessboardCorners (default flags) + cornerSubPix 11x11, as in detection_speed.")
    res.data["summary"] = summary
    res.data["mrcal"] = mrcal_note
    if have_ours and config.level != "smoke":
        cli_defaults_vs_opencv(res, config.work_dir)
    if have_ours:
        r = [ratio(summary[c]["ours plumb_bob, k3 = 0"]["rms_px"], summary[c]["opencv plumb_bob, k3 = 0"]["rms_px"])
             for c in cameras]
        res.goal("RMS / OpenCV's on the same real corners (k3 = 0)", "≤ 1.0 (same minimum)",
                 ", ".join(f"{c} {v:.4f}" for c, v in zip(cameras, r)), max(r) <= 1.0 + 1e-4)
    return res.finish()


def _param(p: dict, k: str) -> str:
    v = p.get(k)
    if v is None:
        return "—"
    return f"{v:.3f}" if k in ("fx", "fy", "cx", "cy") else f"{v:.4f}"


#: ``camcal calibrate-images`` runs of the README against OpenCV on its own corners:
#: (label, folder under <shared>, glob, cols, rows, square m, model, extra CLI arguments, OpenCV's cornerSubPix
#: half-window as the data set's README ran it).
CLI_CASES = (
    ("left", "opencv_left_right/left", "left*.jpg", 9, 6, 0.030, "plumb_bob", ("--fix", "k3"), 5),
    ("right", "opencv_left_right/right", "right*.jpg", 9, 6, 0.030, "plumb_bob", ("--fix", "k3"), 5),
    ("fisheye", "fisheye_webcam", "*.jpg", 6, 9, 0.025, "equidistant", (), 11),
)


def _opencv_own_corners(files, cols: int, rows: int, square_m: float, model: str, half_window: int) -> dict:
    """OpenCV as the data set's README ran it: classic detector + ``cornerSubPix``, then
    ``calibrateCamera`` (k3 fixed) or ``cv2.fisheye.calibrate`` (RECOMPUTE_EXTRINSIC, FIX_SKEW)."""
    obj_board = np.zeros((rows * cols, 1, 3), np.float64)
    obj_board[:, 0, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    obj, img, size = [], [], None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    for f in files:
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        size = gray.shape[::-1]
        ok, c = cv2.findChessboardCorners(gray, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            img.append(cv2.cornerSubPix(gray, c, (half_window, half_window), (-1, -1), crit).astype(np.float64).reshape(-1, 1, 2))
            obj.append(obj_board.copy())
    if model == "equidistant":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        rms, K, _, _, _ = cv2.fisheye.calibrate(obj, img, size, None, None, flags=flags)
    else:
        obj32 = [o.astype(np.float32) for o in obj]
        img32 = [u.astype(np.float32) for u in img]
        rms, K, _, _, _ = cv2.calibrateCamera(obj32, img32, size, None, None, flags=cv2.CALIB_FIX_K3)
    return {"found": len(img), "rms": float(rms), "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}


def cli_defaults_vs_opencv(res: Result, work_dir) -> None:
    """``camcal calibrate-images`` with its defaults (outlier rejection, the node's gates) against
    OpenCV on its own corners, on every shared real set: a table and a goal on ``res``."""
    import contextlib
    import io
    from pathlib import Path

    from camcal_ros.cli import main as camcal_main

    rows, worst, found_all, reasons = [], 0.0, True, []
    for label, folder, pattern, cols, rows_n, square, model, extra, half_window in CLI_CASES:
        root = shared_data_dir() / folder
        files = sorted(root.glob(pattern))
        if not files:
            res.skip(f"calibrate-images on {label}", f"{root} holds no {pattern}")
            continue
        report_path = Path(work_dir) / f"cli_{label}.json"
        argv = ["calibrate-images", str(root), "--pattern", "chessboard", "--cols", str(cols), "--rows", str(rows_n),
                "--square-size", str(square), "--model", model, *extra, "--output",
                str(Path(work_dir) / f"cli_{label}.yaml"), "--report", str(report_path)]  # fmt: skip
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            code = camcal_main(argv)
        if code != 0:
            res.note(f"calibrate-images on {label} exited {code}")
            found_all = False
            continue
        ours_r = json.loads(report_path.read_text())
        cv = _opencv_own_corners(files, cols, rows_n, square, model, half_window)
        used = len(ours_r["views"]["used"])
        found_all &= used == len(files)
        diffs = {k: ours_r[k] - cv[k] for k in ("fx", "fy", "cx", "cy")}
        worst = max(worst, max(abs(v) for v in diffs.values()))
        if ours_r["rms_px"] < cv["rms"]:
            reasons.append(label)
        rows.append([label, model, f"{used}/{len(files)}", f"{cv['found']}/{len(files)}", len(ours_r.get("outliers", [])),
                     f"{ours_r['rms_px']:.4f}", f"{cv['rms']:.4f}"] + [f"{diffs[k]:+.3f}" for k in ("fx", "fy", "cx", "cy")])  # fmt: skip
    if not rows:
        return
    res.table(
        "camcal calibrate-images with its defaults against OpenCV on the same images",
        ["set", "model", "boards: ours", "boards: OpenCV", "outlier corners", "RMS px (ours)", "RMS px (OpenCV)",
         "fx − OpenCV", "fy − OpenCV", "cx − OpenCV", "cy − OpenCV"], rows,  # fmt: skip
        note="Ours: the README command (the node's session, outlier rejection at 5σ, the node's gates). OpenCV: "
        "classic findChessboardCorners + cornerSubPix (half-window 5 for left/right, 11 for the fisheye, as the data sets' READMEs ran it), calibrateCamera with CALIB_FIX_K3 (left/right) or "
        "cv2.fisheye.calibrate (fisheye), its own corners. A lower RMS is the corners': on our corners "
        "cv2.calibrateCamera reaches our RMS to 1e-4 px (test_cli_calibrate_images), so the difference is corner "
        "placement, not the solver.",
    )
    res.goal("calibrate-images defaults: every board found, |fx fy cx cy − OpenCV| on real sets", "all found, ≤ 0.5 px",
             f"{'all found' if found_all else 'boards missed'}, worst {worst:.3f} px", found_all and worst <= 0.5)  # fmt: skip
