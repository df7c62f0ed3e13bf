"""Camera rigs against mrcal's joint solve: a rendered stereo pair and the shared left/right set.

mrcal 2.2 (Debian's ``mrcal python3-mrcal``, run with ``/usr/bin/python3``, not
this venv) calibrates the pair with ``mrcal-calibrate-cameras`` given a glob
per camera: the same detected corners as ours (our detector, written to
mrgingham's corners cache ``filename x y level``; no image is read by mrcal),
frames paired by the number in the file name, ``LENSMODEL_OPENCV4`` (plumb_bob
with k3 = 0, what ours solves with ``fix=k3``). Its ``camera-1.cameramodel``
extrinsics give ``T_cam1_cam0`` (camera 0 is its reference frame).

Two mrcal configurations: *same problem* (``--skip-calobject-warp-solve
--skip-regularization --skip-outlier-rejection``: the maximum-likelihood
problem ours solves, so both should land on the same optimum) and mrcal's
*defaults* (board warp, outlier rejection, light regularisation: what a user
of mrcal gets).

Rendered pair (:func:`camcal_ros.sim.rig.stereo_rig`, ground truth known):
each scene renders 12 board poses both cameras see, ours and mrcal solve the
same detected corners, and the error of each against the truth is compared.
Real pair: ``../shared/data/opencv_left_right`` (14 pairs), ours vs mrcal on
the same corners and Bouguet's published joint result (the set's README:
T = (-99.80, 1.12, 0.05) mm; ours vs ``cv2.stereoCalibrate`` is in
``rig_accuracy``).

Timing: ours is :func:`camcal_ros.core.rig.calibrate_rig_planar` in this
process (per-camera solves, the joint solve and its formal sigma; the
jackknife off, as mrcal has no cross-validation), mrcal is the wall time of
its command-line process (start-up, seeding, solve, its uncertainty, writing
the models). Repetitions interleave ours and mrcal on a loaded machine; the
medians are reported.

Run: ``python -m bench.rig_peers [--quick|--smoke]``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from camcal_ros.core.rig import calibrate_rig_planar
from camcal_ros.core.transforms import invert_transform, make_transform, matrix_to_rodrigues
from camcal_ros.sim import rig as simrig

from .common import BenchConfig, Result, fmt, median, shared_data_dir
from .peers import MRCAL_PYTHON, MRCAL_TOOL, ensure_mrcal, mrcal_version, write_corners_vnl

NAME = "rig_peers"
BOUGUET_T_MM = (-99.80, 1.12, 0.05)
#: mrcal flags of the "same problem" configuration.
SAME_PROBLEM = ("--skip-calobject-warp-solve", "--skip-regularization", "--skip-outlier-rejection")

_READ_RIG = r"""
import json, sys
import numpy as np
import mrcal
out = []
for path in sys.argv[1:]:
    m = mrcal.cameramodel(path)
    lensmodel, intr = m.intrinsics()
    out.append({"lensmodel": lensmodel, "intrinsics": [float(v) for v in intr],
                "rt_cam_ref": [float(v) for v in m.extrinsics_rt_fromref()]})
oi = mrcal.cameramodel(sys.argv[1]).optimization_inputs()
# the board measurements lead mrcal's residual vector (weighted by each corner's weight)
x = mrcal.optimizer_callback(**oi, no_jacobian=True, no_factorization=True)[1]
r = x[: mrcal.num_measurements_boards(**oi)].reshape(-1, 2)
obs = oi["observations_board"].reshape(-1, 3)
inlier = obs[:, 2] > 0
print(json.dumps({"cameras": out,
                  "rms_per_point_px": float(np.sqrt(np.mean(np.sum(r[inlier] ** 2, axis=1)))),
                  "n_outliers": int((~inlier).sum())}))
"""


def _row_major(object_points: np.ndarray, image_points: np.ndarray, cols: int, square_m: float) -> np.ndarray:
    """Image points ordered as mrcal's board grid: row-major, x (along ``cols``) fastest."""
    ij = np.rint(np.asarray(object_points)[:, :2] / square_m).astype(int)
    order = np.argsort(ij[:, 1] * cols + ij[:, 0])
    return np.asarray(image_points, dtype=float)[order]


def mrcal_stereo(work_dir: Path, obj, img, image_size, cols: int, rows: int, square_m: float, focal_px: float,
                 flags=SAME_PROBLEM) -> dict:
    """``mrcal-calibrate-cameras`` on two cameras' corners (``[camera][view]``, None: not seen).

    Returns
    -------
    dict
        ``T_cam0_cam1`` (4, 4, metres), ``intrinsics`` per camera (fx fy cx cy k1 k2 p1 p2),
        ``rms_px`` (per 2-D point), ``n_outliers``, ``seconds`` (wall time of the CLI),
        ``command``.

    Raises
    ------
    RuntimeError
        mrcal failed; the message holds the end of its stderr.
    """
    work_dir = Path(work_dir)
    if work_dir.exists():
        shutil.rmtree(work_dir)
    (work_dir / "out").mkdir(parents=True)
    names, points = [], []
    for k, side in enumerate(("cama", "camb")):
        for i, (o, u) in enumerate(zip(obj[k], img[k])):
            names.append(f"{side}{i:03d}.png")
            full = o is not None and len(o) == cols * rows
            points.append(_row_major(o, u, cols, square_m) if full else None)
    write_corners_vnl(work_dir / "corners.vnl", names, points)
    cmd = [MRCAL_TOOL, "--corners-cache", "corners.vnl", "--lensmodel", "LENSMODEL_OPENCV4",
           "--focal", f"{focal_px:.1f}", "--object-spacing", repr(float(square_m)),
           "--object-width-n", str(cols), "--object-height-n", str(rows),
           "--imagersize", str(image_size[0]), str(image_size[1]), "--outdir", "out", *flags,
           "cama*.png", "camb*.png"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=work_dir, timeout=900)
    seconds = time.perf_counter() - t0
    models = sorted((work_dir / "out").glob("camera-*.cameramodel"))
    if proc.returncode != 0 or len(models) != 2:
        raise RuntimeError(f"mrcal-calibrate-cameras failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    read = subprocess.run([MRCAL_PYTHON, "-c", _READ_RIG, *map(str, models)], capture_output=True, text=True,
                          timeout=120)
    if read.returncode != 0:
        raise RuntimeError(f"reading the mrcal models failed: {read.stderr.strip()[-400:]}")
    info = json.loads(read.stdout)
    rt = [np.array(c["rt_cam_ref"]) for c in info["cameras"]]
    T_cam_ref = [make_transform(cv2.Rodrigues(r[:3])[0], r[3:]) for r in rt]
    return {
        "T_cam0_cam1": T_cam_ref[0] @ invert_transform(T_cam_ref[1]),
        "intrinsics": [c["intrinsics"] for c in info["cameras"]],
        "rms_px": info["rms_per_point_px"],
        "n_outliers": info["n_outliers"],
        "seconds": seconds,
        "command": " ".join(cmd),
    }


def _ours(obj, img, size, names=("cam0", "cam1")):
    return calibrate_rig_planar(obj, img, size, camera_names=names, fix="k3", cross_validation_groups=0)


def _errors(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Baseline-vector error (mm, norm) and rotation error (deg) of ``T_cam0_cam1``."""
    dt = 1e3 * float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
    dr = float(np.degrees(np.linalg.norm(matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T))))
    return dt, dr


def _detect_pair(images, target):
    from camcal_ros.core import detect

    obj: list[list] = [[], []]
    img: list[list] = [[], []]
    for k in range(2):
        for image in images[k]:
            d = detect(image, target)
            obj[k].append(None if d is None else d.object_points)
            img[k].append(None if d is None else d.image_points)
    return obj, img


def _rendered(res: Result, config: BenchConfig) -> dict:
    scenes = config.pick(1, 3, 8)
    scene = simrig.stereo_rig()
    cols, rows = scene.target.cols, scene.target.rows
    square = scene.target.square_size_m
    per = {"ours": [], "mrcal": []}
    gaps, times = [], {"ours": [], "mrcal": []}
    for s in range(scenes):
        rng = np.random.default_rng(config.seed + s)
        views = simrig.planar_observations(scene, 12, rng, noise_px=0.0)
        obj, img = _detect_pair(simrig.render_views(scene, views.T_cam0_target, rng), scene.target)
        T_true = scene.T_cam0_camk(1)
        t0 = time.perf_counter()
        ours = _ours(obj, img, (640, 480))
        times["ours"].append(time.perf_counter() - t0)
        mr = mrcal_stereo(config.work_dir / "rig_peers_render", obj, img, (640, 480), cols, rows, square, 560.0)
        times["mrcal"].append(mr["seconds"])
        per["ours"].append(_errors(ours.T_cam0_camk[1], T_true))
        per["mrcal"].append(_errors(mr["T_cam0_cam1"], T_true))
        gaps.append(_errors(ours.T_cam0_camk[1], mr["T_cam0_cam1"]))
    rows_out = []
    for tool in ("ours", "mrcal"):
        e = np.array(per[tool])
        rows_out.append([tool, fmt(float(np.sqrt(np.mean(e[:, 0] ** 2))), 4),
                         fmt(float(np.sqrt(np.mean(e[:, 1] ** 2))), 4), fmt(1e3 * median(times[tool]))])
    gap = np.array(gaps)
    res.table(
        f"Rendered stereo pair ({scenes} scenes × 12 views, detector corners): error of T_cam0_cam1 against the truth",
        ["solver", "RMS baseline-vector error mm", "RMS rotation error deg", "median time ms"],
        rows_out,
        note=f"mrcal in the same-problem configuration ({' '.join(SAME_PROBLEM)}); largest difference ours − mrcal "
        f"{fmt(float(gap[:, 0].max()), 4)} mm, {fmt(float(gap[:, 1].max()), 4)} deg. Ours' time is in-process; "
        "mrcal's is its command-line process.",
    )
    res.goal(
        "rendered stereo: ours and mrcal (same problem) reach the same relative pose",
        "difference ≤ 0.01 mm and ≤ 0.001 deg",
        f"{fmt(float(gap[:, 0].max()), 4)} mm, {fmt(float(gap[:, 1].max()), 5)} deg",
        bool(gap[:, 0].max() <= 0.01 and gap[:, 1].max() <= 0.001),
    )
    return {"errors": per, "differences": gaps, "times_s": times}


def _real(res: Result, config: BenchConfig) -> dict:
    from camcal_ros.core import target_from_config

    root = shared_data_dir() / "opencv_left_right"
    if not root.is_dir():
        res.skip("real pair", f"{root} does not exist")
        return {}
    target = target_from_config({"pattern": "chessboard", "cols": 9, "rows": 6, "square_size": 0.03})
    images = [[cv2.imread(str(root / side / f"{side}{i:02d}.jpg")) for i in range(1, 15)] for side in ("left", "right")]
    obj, img = _detect_pair(images, target)
    reps = config.pick(1, 2, 3)
    t_ours, t_same, t_default = [], [], []
    for _ in range(reps):  # interleaved: the machine's load hits all three alike
        t0 = time.perf_counter()
        ours = _ours(obj, img, (640, 480), ("left", "right"))
        t_ours.append(time.perf_counter() - t0)
        same = mrcal_stereo(config.work_dir / "rig_peers_real", obj, img, (640, 480), 9, 6, 0.03, 530.0)
        t_same.append(same["seconds"])
        default = mrcal_stereo(config.work_dir / "rig_peers_real", obj, img, (640, 480), 9, 6, 0.03, 530.0, flags=())
        t_default.append(default["seconds"])
    full = calibrate_rig_planar(obj, img, (640, 480), camera_names=("left", "right"), fix="k3")
    std = full.relative_std[1]

    def opencv_T(T_cam0_cam1):  # OpenCV's and Bouguet's T: p_right = R p_left + T, mm
        return 1e3 * invert_transform(T_cam0_cam1)[:3, 3]

    def row(label, T, intr0, intr1, rms, seconds):
        t = opencv_T(T)
        angle = float(np.degrees(np.linalg.norm(matrix_to_rodrigues(T[:3, :3]))))
        return [label, *(fmt(v, 4) for v in t), fmt(float(np.linalg.norm(t)), 5), fmt(angle, 4),
                fmt(intr0[0], 5), fmt(intr1[0], 5), fmt(rms, 4), seconds]

    L, R = full.cameras
    rows_out = [
        row("ours (joint, k3 = 0)", ours.T_cam0_camk[1], [L.intrinsics.fx], [R.intrinsics.fx], ours.rms_px,
            fmt(1e3 * median(t_ours))),
        row("mrcal, same problem", same["T_cam0_cam1"], same["intrinsics"][0], same["intrinsics"][1], same["rms_px"],
            fmt(1e3 * median(t_same))),
        row("mrcal, defaults (warp, outliers, regularisation)", default["T_cam0_cam1"], default["intrinsics"][0],
            default["intrinsics"][1], default["rms_px"], fmt(1e3 * median(t_default))),
        ["Bouguet (README)", *(fmt(v, 4) for v in BOUGUET_T_MM), fmt(float(np.linalg.norm(BOUGUET_T_MM)), 5),
         "—", "—", "—", "—", "—"],
    ]
    res.table(
        "Real left/right pair (14 views, the same corners for every solver): T in OpenCV's convention",
        ["solver", "Tx mm", "Ty mm", "Tz mm", "baseline mm", "rotation deg", "fx left", "fx right", "RMS px",
         "median time ms"],
        rows_out,
        note=f"ours' 1σ of the baseline {fmt(std.baseline_mm)} mm (formal; the jackknife's is in rig_accuracy). "
        f"mrcal's default run flagged {default['n_outliers']} corners as outliers. Times: {reps} "
        "interleaved repetitions, medians.",
    )
    # Bouguet's T against ours, in ours' formal sigma of T_right_left (OpenCV's convention)
    sigma_cv = np.array(full.transform("right", "left").std.translation_mm)
    d_bouguet = opencv_T(ours.T_cam0_camk[1]) - np.array(BOUGUET_T_MM)
    d_default = opencv_T(default["T_cam0_cam1"]) - np.array(BOUGUET_T_MM)
    closer = abs(d_default[2]) < abs(d_bouguet[2])
    tz_note = (
        f"mrcal's default run (board warp estimated) is {'closer to' if closer else 'no closer to'} Bouguet's Tz "
        f"({fmt(float(d_default[2]), 3)} mm off)."
    )
    res.note(
        "Against Bouguet's published stereo result (his Matlab toolbox, from the set's README, 3-4 digits): ours − "
        f"Bouguet = ({', '.join(fmt(v, 3) for v in d_bouguet)}) mm, i.e. "
        f"({', '.join(fmt(v, 2) for v in d_bouguet / sigma_cv)}) of ours' formal 1σ per component "
        f"(σ = ({', '.join(fmt(v, 3) for v in sigma_cv)}) mm); the baseline length differs by "
        f"{fmt(float(np.linalg.norm(opencv_T(ours.T_cam0_camk[1])) - np.linalg.norm(BOUGUET_T_MM)), 3)} mm. "
        + tz_note
    )
    dt, dr = _errors(ours.T_cam0_camk[1], same["T_cam0_cam1"])
    dfx = max(abs(L.intrinsics.fx - same["intrinsics"][0][0]), abs(R.intrinsics.fx - same["intrinsics"][1][0]))
    res.goal(
        "real pair: ours vs mrcal (same problem, same corners)",
        "baseline vector within 0.05 mm, rotation 0.005 deg, fx 0.05 px",
        f"{fmt(dt, 4)} mm, {fmt(dr, 5)} deg, fx {fmt(dfx, 4)} px",
        bool(dt <= 0.05 and dr <= 0.005 and dfx <= 0.05),
    )
    return {
        "T_ours_mm": opencv_T(ours.T_cam0_camk[1]),
        "T_mrcal_same_mm": opencv_T(same["T_cam0_cam1"]),
        "T_mrcal_default_mm": opencv_T(default["T_cam0_cam1"]),
        "ours_minus_bouguet_mm": d_bouguet,
        "ours_minus_bouguet_sigma": d_bouguet / sigma_cv,
        "intrinsics_mrcal_same": same["intrinsics"],
        "intrinsics_mrcal_default": default["intrinsics"],
        "rms_ours": ours.rms_px,
        "rms_mrcal_same": same["rms_px"],
        "rms_mrcal_default": default["rms_px"],
        "times_s": {"ours": t_ours, "mrcal_same": t_same, "mrcal_default": t_default},
        "mrcal_command": same["command"],
    }


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Camera rigs vs mrcal's joint solve", config)
    for paragraph in __doc__.split("\n\n")[1:5]:
        res.note(paragraph.replace("\n", " "))
    ok, how = ensure_mrcal(config.install_peers)
    if not ok:
        res.skip("mrcal comparison", how)
        return res.finish(ran_anything=False)
    res.note(f"mrcal: {how} (package version {mrcal_version()}), run as `{MRCAL_PYTHON}` + `{MRCAL_TOOL}`.")
    try:
        res.data["rendered"] = _rendered(res, config)
        res.data["real"] = _real(res, config)
    except RuntimeError as exc:  # mrcal itself failed: say so, fake nothing
        res.skip("mrcal comparison", str(exc))
    return res.finish()


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.rig_peers [--smoke | --quick]`` (see :func:`bench.run_all.run_standalone`)."""
    from .run_all import run_standalone

    return run_standalone(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
