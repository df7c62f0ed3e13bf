"""Honest sigma on real images: formal vs cross-validated std against the leave-one-out scatter.

``python -m bench.honest_sigma`` prints the BENCHMARKS.md section (markdown);
``run(config)`` follows the ``bench.common`` interface (``bench.run_all --only
honest_sigma``): ``smoke`` runs the left set with 3 leave-one-out refits (shape
only), ``quick`` both left/right sets, ``full`` every case.

Data: the shared real sets (``<shared>/opencv_left_right/{left,right}``, 9x6, 30 mm;
``<shared>/fisheye_webcam``, 6x9, 25 mm assumed). Corners from our ``detect()``;
``calibrate_planar`` with outlier rejection off (what the references did).

For each parameter:

- formal std: ``sigma^2 (J^T J)^-1`` (pixel noise only);
- cross-validated std: ``CalibrationResult.std_cross_validation`` (grouped
  leave-views-out jackknife, warm-started; with <= 20 views each group is one view);
- leave-one-out scatter ``s``: the std of the estimates when each view in turn
  is left out and the calibration is rerun *from scratch* (independent of the
  jackknife's warm starts), and the jackknife std it implies, ``sqrt(V - 1) s``
  (the delete-one jackknife variance is ``(V - 1) s^2``, ``s^2`` the
  population variance of the V estimates: removing one of V views moves the
  estimate by about ``1 / (V - 1)`` of what an independent data set would);
- the independent toolbox's value (the data set's README: Bouguet's toolbox for
  left/right, k3 = 0; for the fisheye OpenCV's ``cv2.fisheye.calibrate`` for
  the equidistant model and mrcal 2.2 OPENCV8 + board warp for rational + warp)
  and the difference in units of each std.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from .common import shared_data_dir

NAMES = ("fx", "fy", "cx", "cy")

#: (label, folder, glob, cols, rows, square_m, model, fix, warp, reference name, reference values)
CASES = (
    (
        "left",
        "opencv_left_right/left",
        "left*.jpg",
        9,
        6,
        0.030,
        "plumb_bob",
        "k3",
        False,
        "Bouguet toolbox",
        {"fx": 533.004, "fy": 533.153, "cx": 341.586, "cy": 234.259},
    ),
    (
        "right",
        "opencv_left_right/right",
        "right*.jpg",
        9,
        6,
        0.030,
        "plumb_bob",
        "k3",
        False,
        "Bouguet toolbox",
        {"fx": 536.983, "fy": 536.569, "cx": 326.472, "cy": 249.333},
    ),
    (
        "fisheye",
        "fisheye_webcam",
        "*.jpg",
        6,
        9,
        0.025,
        "equidistant",
        (),
        False,
        "cv2.fisheye.calibrate",
        {"fx": 311.26, "fy": 311.06, "cx": 326.67, "cy": 310.18},
    ),
    (
        "fisheye",
        "fisheye_webcam",
        "*.jpg",
        6,
        9,
        0.025,
        "rational_polynomial",
        (),
        True,
        "mrcal OPENCV8 + warp",
        {"fx": 313.66, "fy": 313.27, "cx": 327.20, "cy": 309.95},
    ),
)


def _detections(folder: Path, pattern: str, cols: int, rows: int, square_m: float):
    from camcal_ros.core import detect
    from camcal_ros.core.targets import Chessboard

    board = Chessboard(cols=cols, rows=rows, square_size_m=square_m)
    files = sorted(folder.glob(pattern))
    obj, img = [], []
    size = None
    for path in files:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            continue  # unreadable: not a view
        size = size or (int(gray.shape[1]), int(gray.shape[0]))
        d = detect(gray, board)
        if d is not None:
            obj.append(d.object_points)
            img.append(d.image_points)
    if size is None:
        raise FileNotFoundError(f"no readable {pattern} images in {folder}")
    return files, obj, img, size


NAME = "honest_sigma"


def measure(cases=CASES, max_leave_out: int | None = None) -> list[dict]:
    """One row per case and parameter; ``max_leave_out`` caps the leave-one-out refits (None: every view)."""
    from camcal_ros.core import calibrate_planar

    root = shared_data_dir()
    rows = []
    for label, folder, pattern, cols, nrows, square, model, fix, warp, ref_name, ref in cases:
        files, obj, img, size = _detections(root / folder, pattern, cols, nrows, square)
        options = {"model": model, "fix": fix, "estimate_board_warp": warp}
        t0 = time.perf_counter()
        full = calibrate_planar(obj, img, size, **options)
        t_full = time.perf_counter() - t0
        t0 = time.perf_counter()
        calibrate_planar(obj, img, size, cross_validate=False, **options)
        t_plain = time.perf_counter() - t0
        estimates = []
        for k in range(len(obj) if max_leave_out is None else min(max_leave_out, len(obj))):
            keep = [i for i in range(len(obj)) if i != k]
            r = calibrate_planar([obj[i] for i in keep], [img[i] for i in keep], size, cross_validate=False, **options)
            estimates.append([getattr(r.intrinsics, n) for n in NAMES])
        loo = np.array(estimates)
        spread = loo.std(axis=0)  # population std of the V leave-one-out estimates
        for j, name in enumerate(NAMES):
            value = getattr(full.intrinsics, name)
            formal, cv = full.std[name], full.std_cross_validation[name]
            implied = math.sqrt(len(obj) - 1) * spread[j]
            diff = value - ref[name]
            rows.append(
                {
                    "set": label,
                    "model": model + (" + warp" if warp else ""),
                    "views": f"{len(obj)}/{len(files)}",
                    "name": name,
                    "value": value,
                    "formal": formal,
                    "cv": cv,
                    "loo": spread[j],
                    "implied": implied,
                    "reference": ref_name,
                    "ref": ref[name],
                    "diff": diff,
                    "rms": full.rms_px,
                    "cost": t_full / t_plain,
                }
            )
    return rows


def markdown(rows: list[dict]) -> str:
    out = [
        "| set | model | views found | param | ours | formal σ | cross-validated σ | LOO scatter s | √(V−1)·s "
        "| CV σ / formal σ | reference | ref value | ours − ref | (ours − ref) / CV σ | (ours − ref) / formal σ |",
        "|" + "---|" * 15,
    ]
    for r in rows:
        out.append(
            f"| {r['set']} | {r['model']} | {r['views']} | {r['name']} | {r['value']:.3f} | {r['formal']:.3f} | "
            f"{r['cv']:.3f} | {r['loo']:.3f} | {r['implied']:.3f} | {r['cv'] / r['formal']:.2f} | {r['reference']} | "
            f"{r['ref']:.3f} | {r['diff']:+.3f} | {r['diff'] / r['cv']:+.2f} | {r['diff'] / r['formal']:+.2f} |"
        )
    worst = max(abs(r["diff"] / r["cv"]) for r in rows)
    costs = sorted({(r["set"], r["model"]): r["cost"] for r in rows}.items())
    out.append("")
    out.append(
        f"Largest |ours − reference| / cross-validated σ: **{worst:.2f}** (goal ≤ 3). Cost of the whole result "
        "(jackknife, model check, projection grid) over a solve without them: "
        + ", ".join(f"{s} {m} {c:.1f}×" for (s, m), c in costs)
        + "."
    )
    return "\n".join(out)


COLUMNS = [
    "set", "model", "views found", "param", "ours", "formal σ", "cross-validated σ", "LOO scatter s", "√(V−1)·s",
    "CV σ / formal σ", "reference", "ref value", "ours − ref", "(ours − ref) / CV σ", "(ours − ref) / formal σ",
]  # fmt: skip


def run(config) -> dict:
    """The ``bench.run_all`` entry: the table of :func:`markdown` as a result record."""
    from .common import Result

    res = Result(NAME, "Honest sigma on real images: formal and cross-validated std vs leave-one-out scatter", config)
    res.note(__doc__.split("\n\n")[0].replace("\n", " "))
    cases = CASES[: config.pick(1, 2, len(CASES))]
    root = shared_data_dir()
    missing = sorted({str(root / c[1]) for c in cases if not (root / c[1]).is_dir()})
    if missing:
        res.skip("real images", f"the shared data set is not here ({', '.join(missing)})")
        return res.finish(ran_anything=False)
    max_leave_out = config.pick(3, None, None)
    rows = measure(cases, max_leave_out)
    res.data["rows"] = rows
    res.table(
        "Formal vs cross-validated σ against the leave-one-out scatter and an independent tool",
        COLUMNS,
        [
            [
                r["set"],
                r["model"],
                r["views"],
                r["name"],
                f"{r['value']:.3f}",
                f"{r['formal']:.3f}",
                f"{r['cv']:.3f}",
                f"{r['loo']:.3f}",
                f"{r['implied']:.3f}",
                f"{r['cv'] / r['formal']:.2f}",
                r["reference"],
                f"{r['ref']:.3f}",
                f"{r['diff']:+.3f}",
                f"{r['diff'] / r['cv']:+.2f}",
                f"{r['diff'] / r['formal']:+.2f}",
            ]
            for r in rows
        ],  # fmt: skip
        note=""
        if max_leave_out is None
        else f"smoke level: the scatter from {max_leave_out} leave-one-out refits only",
    )
    worst = max(abs(r["diff"] / r["cv"]) for r in rows)
    worst_formal = max(abs(r["diff"] / r["formal"]) for r in rows)
    ratios = [r["cv"] / r["formal"] for r in rows]
    agree = max(abs(r["cv"] - r["implied"]) / r["implied"] for r in rows)
    costs = sorted({(r["set"], r["model"]): r["cost"] for r in rows}.items())
    res.note(
        "Every result carries two standard deviations: the formal one (σ²(JᵀJ)⁻¹, pixel noise only) and "
        "`std_cross_validation`, a grouped leave-views-out jackknife (each of up to 20 groups left out in turn and the "
        "bundle adjustment re-solved from the converged solution; here every group is one view). The leave-one-out "
        "scatter s is measured independently: each view left out in turn and the calibration rerun from scratch; "
        "√(V−1)·s is the jackknife σ that scatter implies. References: the data sets' READMEs (Bouguet's toolbox for "
        "left/right with k3 = 0; cv2.fisheye.calibrate for the equidistant model; mrcal 2.2 OPENCV8 with its "
        "board-warp term for rational + warp). Corners from our detect(), outlier rejection off as in the references."
    )
    res.note(
        f"Reading: on every real set the cross-validated σ is {min(ratios):.1f}–{max(ratios):.1f}× the formal one (the "
        "data vary between views beyond pixel noise: the fisheye's paper board is not flat, and the model check says "
        "so). The warm-started jackknife equals the from-scratch leave-one-out figure to within "
        f"{100 * agree:.0f} %. The references lie within {worst:.2f} cross-validated σ ({worst_formal:.2f} formal σ: "
        "the toolboxes solve the same images with the same estimator, so they agree more closely than either's "
        "uncertainty). The quality gate on σ(f) judges the larger of the two (`CalibrationResult.std_for_gates`)."
    )
    res.note(
        "Cost of the whole result (jackknife, model check, projection grid) over a solve without them: "
        + ", ".join(f"{s} {m} {c:.1f}×" for (s, m), c in costs)
        + "; `cross_validate=False` skips them."
    )
    res.goal("largest |ours − reference| / cross-validated σ", "≤ 3", f"{worst:.2f}", worst <= 3)
    return res.finish()


def main(argv=None) -> int:
    rows = measure()
    sys.stdout.write(markdown(rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
