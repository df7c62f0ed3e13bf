"""Hand-eye accuracy: our known-pose solver beside OpenCV's hand-eye methods, on the same renders.

Setup (both mounts of a simulated UR10e, :mod:`camcal_ros.sim.arm`)
--------------------------------------------------------------------
``static`` (eye-to-hand): a camera fixed in the world, a 9x6 chessboard of 25 mm
squares on the flange with an unknown offset ``T_tracked_target`` (30 mm, 10 deg).
The transform judged is the camera's pose in the world, ``T_world_camera``.
``tracked`` (eye-in-hand): the camera on the flange (:func:`~camcal_ros.sim.scene.default_T_tracked_camera`),
the board fixed on a table. The transform judged is ``T_tracked_camera`` (the
URDF joint of a wrist camera).

Per dataset (one seed): key poses covering the image, tilts up to 45 deg, that
the arm's inverse kinematics reaches (:func:`~camcal_ros.sim.trajectory.plan_reachable_views`);
each rendered exactly through a plumb_bob lens at 640x480 (1.5 grey levels of
noise, clutter around the board) and detected once by our detector: every
method gets the same corners. Then, per arm-noise level, the published flange
poses ``T_world_tracked`` are perturbed (right-multiplied by a random motion in
the flange frame, per-axis sigma ``(mm, deg)`` in 0/0, 0.5/0.05, 1/0.1, 2/0.2:
:func:`bench.scene.perturb_poses`) with a draw of its own, the same draw for
every method.

- OpenCV: ``cv2.calibrateCamera`` on the corners (plumb_bob, k3 fixed) gives the
  intrinsics; ``cv2.solvePnP`` (iterative) per view gives ``T_camera_target``;
  ``cv2.calibrateHandEye`` (TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS) and
  ``cv2.calibrateRobotWorldHandEye`` (SHAH, LI) take those and the noisy
  flange poses (eye-to-hand: the inverted flange poses, OpenCV's documented
  use for a fixed camera).
- Ours: :func:`camcal_ros.core.calibrate.calibrate_known_poses` on the corners and
  the noisy poses: intrinsics, distortion, the camera transform and the target
  offset in one bundle adjustment, pose noise estimated (``pose_noise`` auto,
  the default), no per-view PnP.

Error: the distance between the estimated and the true camera position in the
judged transform (mm) and the angle of the rotation between them (deg);
median and 90th percentile over the seeds. Accuracy only: no timing.

Usage: ``python -m bench.run_all --only hand_eye`` writes
``bench/results/hand_eye.json``; ``python -m bench.hand_eye [--smoke | --quick]``
runs it alone; ``run(config)`` follows the ``bench.common`` interface.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import math  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from .common import BenchConfig, Result  # noqa: E402

NAME = "hand_eye"
IMAGE_SIZE = (640, 480)
#: per-axis 1-sigma of the flange pose error: (mm, deg)
NOISE_LEVELS = ((0.0, 0.0), (0.5, 0.05), (1.0, 0.1), (2.0, 0.2))
HAND_EYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
ROBOT_WORLD_METHODS = ("SHAH", "LI")
OURS = "ours (known-pose BA)"
ALL_OPENCV = (*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS)
MOUNTS = ("static", "tracked")
IMAGE_NOISE = 1.5  # grey levels


@dataclass(frozen=True)
class Dataset:
    """One seed's renders of one mount, detected.

    Attributes
    ----------
    mount : str
    object_points, image_points : lists of (N, 3) m and (N, 2) px per view
    T_world_tracked : list of (4, 4)
        True flange poses, one per view.
    T_judged : (4, 4)
        The truth of the judged transform (``T_world_camera`` or ``T_tracked_camera``).
    fx : float
        True focal length, px.
    """

    mount: str
    object_points: list
    image_points: list
    T_world_tracked: list
    T_judged: np.ndarray
    fx: float


def make_dataset(mount: str, n_views: int, seed: int) -> Dataset:
    """Plan reachable views for ``mount``, render and detect them."""
    from camcal_ros.core import Chessboard, detect
    from camcal_ros.core.transforms import make_transform, rodrigues_to_matrix
    from camcal_ros.sim.arm import placement
    from camcal_ros.sim.render import render_target
    from camcal_ros.sim.scene import Scene, default_intrinsics, distortion_for
    from camcal_ros.sim.trajectory import plan_reachable_views

    rng = np.random.default_rng(seed)
    board = Chessboard(9, 6, 0.025)
    offset = make_transform(rodrigues_to_matrix([0.0, math.radians(10.0), 0.0]), [0.03, 0.0, 0.0])
    scene = Scene(
        target=board,
        intrinsics=default_intrinsics(IMAGE_SIZE),
        distortion=distortion_for("plumb_bob"),
        image_size=IMAGE_SIZE,
        camera_mount=mount,
        T_tracked_target=offset if mount == "static" else np.eye(4),
    )
    arm = placement(mount)
    keys, joints = plan_reachable_views(scene, arm, n_views, rng, out_of_view_every=0)
    object_points, image_points, poses = [], [], []
    for key, q in zip(keys, joints):
        if not key.in_view:
            continue
        T_world_tracked = arm.forward(q)
        T_camera_target = scene.T_camera_target(T_world_tracked)
        image = render_target(
            board, scene.intrinsics, scene.distortion, T_camera_target, IMAGE_SIZE, noise_sigma=IMAGE_NOISE, rng=rng
        )
        found = detect(image, board)
        if found is None or found.num_points < board.cols * board.rows:
            continue
        object_points.append(np.array(found.object_points))
        image_points.append(np.array(found.image_points))
        poses.append(T_world_tracked)
    judged = scene.T_tracked_camera if mount == "tracked" else scene.T_world_camera
    return Dataset(mount, object_points, image_points, poses, np.array(judged), scene.intrinsics.fx)


def _split(T_list) -> tuple[list, list]:
    return [np.ascontiguousarray(T[:3, :3]) for T in T_list], [np.ascontiguousarray(T[:3, 3:4]) for T in T_list]


def _transform(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).ravel()
    return T


def opencv_estimates(data: Dataset, T_world_tracked_noisy: list) -> tuple[dict, float, float]:
    """``({method: judged transform (4, 4)}, fx, RMS px of calibrateCamera)`` from OpenCV's tools."""
    import cv2

    obj = [o.astype(np.float32) for o in data.object_points]
    img = [i.astype(np.float32) for i in data.image_points]
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, IMAGE_SIZE, None, None, flags=cv2.CALIB_FIX_K3)
    T_camera_target = []
    for o, i, r0, t0 in zip(obj, img, rvecs, tvecs):
        ok, r, t = cv2.solvePnP(o, i, K, dist, r0, t0, useExtrinsicGuess=False, flags=cv2.SOLVEPNP_ITERATIVE)
        T_camera_target.append(_transform(cv2.Rodrigues(r)[0], t))
    R_ct, t_ct = _split(T_camera_target)
    eye_in_hand = data.mount == "tracked"
    inverse = [np.linalg.inv(T) for T in T_world_tracked_noisy]
    out = {}
    # calibrateHandEye: gripper->base poses for a wrist camera gives cam->gripper
    # (T_tracked_camera); base->gripper poses for a fixed camera gives cam->base (T_world_camera)
    R_g, t_g = _split(T_world_tracked_noisy if eye_in_hand else inverse)
    for name in HAND_EYE_METHODS:
        R, t = cv2.calibrateHandEye(R_g, t_g, R_ct, t_ct, method=getattr(cv2, f"CALIB_HAND_EYE_{name}"))
        out[name] = _transform(R, t)
    # calibrateRobotWorldHandEye solves cTw_i = cTg gTb_i bTw: eye-in-hand gTb_i = T_tracked_world_i
    # gives cTg = T_camera_tracked; eye-to-hand gTb_i = T_world_tracked_i gives cTg = T_camera_world
    R_b, t_b = _split(inverse if eye_in_hand else T_world_tracked_noisy)
    for name in ROBOT_WORLD_METHODS:
        _Rbw, _tbw, R, t = cv2.calibrateRobotWorldHandEye(
            R_ct, t_ct, R_b, t_b, method=getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{name}")
        )
        out[name] = np.linalg.inv(_transform(R, t))  # T_tracked_camera or T_world_camera
    return out, float(K[0, 0]), float(rms)


def our_estimate(data: Dataset, T_world_tracked_noisy: list) -> tuple[np.ndarray, float]:
    """(judged transform (4, 4), fx) from :func:`calibrate_known_poses`."""
    from camcal_ros.core import calibrate_known_poses

    eye_in_hand = data.mount == "tracked"
    result = calibrate_known_poses(
        data.object_points,
        data.image_points,
        T_world_tracked_noisy,
        IMAGE_SIZE,
        model="plumb_bob",
        fix=("k3",),
        camera_on_tracked=eye_in_hand,
        estimate_target_offset=True,
        cross_validate=False,  # the jackknife changes no estimate, only the second sigma
    )
    T = result.T_camera_tracked if eye_in_hand else result.T_camera_world
    return np.linalg.inv(T), float(result.intrinsics.fx)


def transform_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(position error mm, rotation error deg) of an estimated transform against the truth."""
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])) * 1e3
    cos = (np.trace(T_est[:3, :3].T @ T_true[:3, :3]) - 1.0) / 2.0
    return dt, math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))


def evaluate(data: Dataset, level: tuple[float, float], rng: np.random.Generator) -> dict:
    """``{method: (mm, deg, fx error px)}`` for one dataset at one noise level."""
    from .scene import perturb_poses

    noisy = perturb_poses(data.T_world_tracked, level[0] * 1e-3, level[1], rng)
    rows = {}
    estimates, fx_opencv, rms = opencv_estimates(data, noisy)
    rows["_planar_rms_px"] = rms
    for name, T in estimates.items():
        rows[name] = (*transform_error(T, data.T_judged), fx_opencv - data.fx)
    try:
        T, fx = our_estimate(data, noisy)
        rows[OURS] = (*transform_error(T, data.T_judged), fx - data.fx)
    except Exception as exc:  # a failed solve is a result: reported, never a crashed bench
        rows[OURS] = (math.nan, math.nan, math.nan)
        rows["_ours_error"] = f"{type(exc).__name__}: {exc}"[:200]
    return rows


def _percentiles(values) -> tuple[float, float]:
    values = np.asarray([v for v in values if np.isfinite(v)])
    if len(values) == 0:
        return math.nan, math.nan
    return float(np.median(values)), float(np.percentile(values, 90))


def run(config: BenchConfig) -> dict:
    from .common import fmt

    n_seeds = config.pick(1, 4, 20)
    n_views = config.pick(8, 12, 15)
    res = Result(NAME, "Hand-eye: ours beside OpenCV's calibrateHandEye and calibrateRobotWorldHandEye", config)
    methods = [OURS, *HAND_EYE_METHODS, *ROBOT_WORLD_METHODS]
    samples: dict = {}
    failures: list = []
    views_used: dict = {mount: [] for mount in MOUNTS}
    planar_rms: list = []
    for s in range(n_seeds):
        for mount in MOUNTS:  # interleaved: each seed renders both mounts before the next seed
            seed = config.seed + 1000 * s + (0 if mount == "static" else 500)
            data = make_dataset(mount, n_views, seed)
            views_used[mount].append(len(data.object_points))
            for k, level in enumerate(NOISE_LEVELS):
                rows = evaluate(data, level, np.random.default_rng([seed, k]))
                if "_ours_error" in rows:
                    failures.append(f"{mount}, seed {seed}, {level[0]} mm: {rows.pop('_ours_error')}")
                planar_rms.append(rows.pop("_planar_rms_px"))
                for method, values in rows.items():
                    samples.setdefault((mount, k, method), []).append(values)
    summary: dict = {}
    for mount in MOUNTS:
        for k, level in enumerate(NOISE_LEVELS):
            for method in methods:
                values = np.array(samples.get((mount, k, method), []), dtype=float).reshape(-1, 3)
                mm = _percentiles(values[:, 0])
                deg = _percentiles(values[:, 1])
                fx = _percentiles(np.abs(values[:, 2]))
                summary[f"{mount}|{level[0]}mm|{method}"] = {
                    "mm_median": mm[0],
                    "mm_p90": mm[1],
                    "deg_median": deg[0],
                    "deg_p90": deg[1],
                    "fx_abs_err_median_px": fx[0],
                    "fx_abs_err_p90_px": fx[1],
                    "n": int(len(values)),
                }
    used = f"static {min(views_used['static'])}-{max(views_used['static'])}, " + (
        f"tracked {min(views_used['tracked'])}-{max(views_used['tracked'])}"
    )
    common = f"median / 90th percentile over {n_seeds} seeds; views used per dataset: {used}"
    for unit, key, what in (
        ("mm", "mm", "camera position error"),
        ("deg", "deg", "camera rotation error"),
    ):
        rows = []
        for mount in MOUNTS:
            for level in NOISE_LEVELS:
                cells = [summary[f"{mount}|{level[0]}mm|{m}"] for m in methods]
                rows.append(
                    [mount, f"{level[0]:g} mm / {level[1]:g}°"]
                    + [f"{fmt(c[key + '_median'])} / {fmt(c[key + '_p90'])}" for c in cells]
                )
        res.table(
            f"Hand-eye {what} against the truth, {unit} (static: T_world_camera; tracked: T_tracked_camera)",
            ["mount", "arm noise per axis", *methods],
            rows,
            note=common,
        )
    fx_rows = []
    for mount in MOUNTS:
        for level in NOISE_LEVELS:
            ours = summary[f"{mount}|{level[0]}mm|{OURS}"]
            theirs = summary[f"{mount}|{level[0]}mm|{HAND_EYE_METHODS[0]}"]
            fx_rows.append(
                [
                    mount,
                    f"{level[0]:g} mm / {level[1]:g}°",
                    f"{fmt(ours['fx_abs_err_median_px'])} / {fmt(ours['fx_abs_err_p90_px'])}",
                    f"{fmt(theirs['fx_abs_err_median_px'])} / {fmt(theirs['fx_abs_err_p90_px'])}",
                ]
            )
    res.table(
        "By-product: |fx error| px on the same renders, ours (known poses) vs cv2.calibrateCamera (planar)",
        ["mount", "arm noise per axis", "ours known-pose", "calibrateCamera (all OpenCV rows)"],
        fx_rows,
        note=common + "; the focal-length gain of known poses is the accuracy benchmark's subject (see notes)",
    )
    for mount in MOUNTS:
        for level in NOISE_LEVELS:
            ours = summary[f"{mount}|{level[0]}mm|{OURS}"]["mm_median"]
            best_name, best = min(
                ((m, summary[f"{mount}|{level[0]}mm|{m}"]["mm_median"]) for m in methods[1:]), key=lambda mv: mv[1]
            )
            ratio = ours / best if best > 0 else math.nan
            res.goal(
                f"{mount}, arm noise {level[0]:g} mm / {level[1]:g}°: median camera position error, ours / the best of OpenCV's 7 methods in that cell",
                "≤ 1",
                f"{fmt(ratio)} ({fmt(ours)} mm vs {best_name} {fmt(best)} mm)",
                bool(ratio <= 1.0) if math.isfinite(ratio) else None,
            )
    res.data.update(
        {
            "summary": summary,
            "failures": failures,
            "views_used": views_used,
            "n_seeds": n_seeds,
            "planar_rms_px_median": float(np.median(planar_rms)),
        }
    )
    _notes(res, summary, n_seeds, float(np.median(planar_rms)))
    if failures:
        res.note("Failed solves (counted as missing): " + "; ".join(failures))
    return res.finish()


def _notes(res: Result, summary: dict, n_seeds: int, planar_rms_px: float) -> None:
    from .common import fmt

    res.note(
        "Setup: a simulated UR10e (camcal_ros/sim/arm.py) in both mounts. static: fixed camera, 9x6 chessboard "
        "(25 mm) on the flange with an unknown 30 mm / 10° offset, judged transform T_world_camera; tracked: wrist "
        "camera 70 mm beside the flange, board on a table, judged T_tracked_camera. Views reachable by the arm's "
        "IK, tilts up to 45°, rendered exactly through a plumb_bob lens at 640x480 with 1.5 grey levels of noise; "
        "all methods get the same detected corners and, per noise level, the same perturbed flange poses."
    )
    res.note(
        "Arm noise: each published flange pose right-multiplied by a random motion in the flange frame, per-axis "
        "1-sigma as in the table (bench/scene.py perturb_poses), one independent draw per view."
    )
    res.note(
        "OpenCV's methods: cv2.calibrateCamera (plumb_bob, CALIB_FIX_K3) for the intrinsics, cv2.solvePnP per "
        "view, then cv2.calibrateHandEye (5 methods; for the fixed camera the inverted flange poses, as OpenCV "
        "documents) and cv2.calibrateRobotWorldHandEye (SHAH, LI). Ours: calibrate_known_poses in one bundle "
        "adjustment over the corners and the poses (target offset estimated, pose_noise auto, no per-view PnP)."
    )
    res.note(
        f"Median and 90th percentile over {n_seeds} seeds (each seed: new views and renders for both mounts, "
        "interleaved). Accuracy only; nothing here is timed."
    )
    res.note(
        "Known-pose intrinsics against planar calibration (the README's 'about 10x' and its condition) are "
        "measured by the accuracy benchmark's 'Tracker noise on the given poses' table (fx gain over planar "
        "with exact poses and at 0.2, 0.5 and 1 mm of tracker noise) and by bench/pose_noise_montecarlo.py "
        "(RMS fx error and the gain over planar per noise level); not repeated here. The |fx err| table is "
        "a by-product on these arm renders."
    )
    ranks = []
    for mount in MOUNTS:
        for level in NOISE_LEVELS:
            for key in ("mm", "deg"):
                medians = {m: summary[f"{mount}|{level[0]}mm|{m}"][f"{key}_median"] for m in [OURS, *ALL_OPENCV]}
                ranks.append(1 + sum(v < medians[OURS] for v in medians.values()))
    per_mount = len(NOISE_LEVELS) * 2
    res.note(
        "Rank of ours among the 8 methods by median error (1 = lowest), per noise level 0 / 0.5 / 1 / 2 mm as "
        "(position, rotation): "
        + "; ".join(
            f"{mount} "
            + " ".join(
                f"({a},{b})"
                for a, b in zip(
                    ranks[i * per_mount : (i + 1) * per_mount : 2], ranks[i * per_mount + 1 : (i + 1) * per_mount : 2]
                )
            )
            for i, mount in enumerate(MOUNTS)
        )
        + "."
    )
    gains = []
    for mount in MOUNTS:
        for level in NOISE_LEVELS:
            ours = summary[f"{mount}|{level[0]}mm|{OURS}"]["fx_abs_err_median_px"]
            planar = summary[f"{mount}|{level[0]}mm|{HAND_EYE_METHODS[0]}"]["fx_abs_err_median_px"]
            gains.append(f"{mount} {level[0]:g} mm: {fmt(planar / ours if ours > 0 else math.nan)}x")
    res.note(
        "What the gain depends on: the ratio of corner noise to pose noise. These renders have nearly exact "
        f"corners (calibrateCamera RMS {fmt(planar_rms_px)} px, median), so arm noise dominates early: the median "
        "|fx error| of planar calibration over that of ours is " + ", ".join(gains) + "." + _accuracy_gains()
    )


def _accuracy_gains() -> str:
    """The accuracy benchmark's measured fx gains over planar per tracker-noise level, as a sentence ("" if absent)."""
    import json

    from .common import REPO_ROOT

    try:
        record = json.loads((REPO_ROOT / "bench" / "results" / "accuracy.json").read_text(encoding="utf-8"))
        table = next(t for t in record["tables"] if t["title"].startswith("Tracker noise"))
        columns = table["columns"]
        rows = [r for r in table["rows"] if r[columns.index("param")] == "fx"]
        gains = [f"{r[0].split(' ')[0]} {r[1]}: {r[columns.index('measured gain over planar')]}x" for r in rows]
    except (OSError, ValueError, KeyError, StopIteration, IndexError):
        return ""
    return f" The accuracy benchmark's fx gains over planar ({table['title']}) are {', '.join(gains)}."


def main(argv=None) -> int:
    """``python -m bench.hand_eye [--smoke | --quick]`` (see :func:`bench.run_all.run_standalone`)."""
    from .run_all import run_standalone

    return run_standalone(NAME, argv)


if __name__ == "__main__":
    raise SystemExit(main())
