"""Camera rigs: relative-pose accuracy vs the Cramér–Rao bound and vs cv2.stereoCalibrate.

Synthetic stereo pair (:func:`camcal_ros.sim.rig.stereo_rig`: 0.1 m baseline,
1.5 deg toe-in, two different 640x480 lenses, plumb_bob truth with k3 = 0), 20
fixed board poses both cameras see whole (seeded), fresh Gaussian corner noise
of sigma px per coordinate in every trial; ours
(:func:`camcal_ros.core.rig.calibrate_rig_planar`) and OpenCV (per-camera
``calibrateCamera``, then ``stereoCalibrate`` with ``CALIB_USE_INTRINSIC_GUESS``:
the joint refinement of everything, the same maximum-likelihood problem) see
the same noisy corners; model plumb_bob with k3 fixed for both.

The bound: ``sigma^2 (J^T J)^-1`` at the truth over every unknown (both
cameras' intrinsics and distortion, ``T_cam1_cam0``, 20 board poses), ``J`` by
central differences of the rig residuals (not the solver's analytic columns),
propagated to ``T_cam0_cam1``'s translation (mm) and rotation (deg, camera 0's
axes) by the exact first-order jacobian of the inversion.

Known-pose rig: two cameras back to back (:func:`non_overlapping_pair`) that
never see the board together, 12 tracked views each, exact poses: the error of
their relative pose against the bound of that problem and its reported sigma
(no peer solves this). Then the same pair with a real tracker's noise (0.5 mm,
0.05 deg per axis on every tracked pose): the coverage of the reported sigma of
camera -> camera and world -> camera with ``pose_noise`` auto (the default) and
with the poses taken as exact.

Real pair: the shared left/right set, ours vs ``stereoCalibrate`` on the same
corners (ours' detector), and Bouguet's stereo result from the set's README.

Run: ``python -m bench.rig_accuracy [--quick|--smoke]`` (writes
``bench/results/rig_accuracy.json`` for a full run).
"""

from __future__ import annotations

import math
import sys
import time

import cv2
import numpy as np

from camcal_ros.core.bundle import CameraParameterization
from camcal_ros.core.rig import calibrate_rig_known_poses, calibrate_rig_planar, relative_pose_jacobian
from camcal_ros.core.rig_bundle import RigChainBundle, RigChainState, RigPlanarBundle, RigPlanarState
from camcal_ros.core.transforms import invert_transform, matrix_to_rodrigues
from camcal_ros.sim import rig as simrig

from .common import BenchConfig, Result, fmt, median, ratio, shared_data_dir

NAME = "rig_accuracy"
N_VIEWS = 20
SIGMAS = (0.1, 0.3)
#: k3 fixed, skew fixed: plumb_bob with 4 coefficients, as OpenCV's CALIB_FIX_K3.
FIXED = frozenset({"skew", "k3"})
COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")
BOUGUET_T_MM = (-99.80, 1.12, 0.05)


def _pack_planar(views, K: int):
    N = max(len(o) for ob in views.object_points for o in ob if o is not None)
    V = len(views.T_cam0_target)
    obj, img = np.zeros((V, K * N, 3)), np.zeros((V, K * N, 2))
    mask = np.zeros((V, K * N), dtype=bool)
    for k in range(K):
        for i in range(V):
            o = views.object_points[k][i]
            if o is not None:
                obj[i, k * N : k * N + len(o)] = o
                img[i, k * N : k * N + len(o)] = views.image_points[k][i]
                mask[i, k * N : k * N + len(o)] = True
    return obj, img, mask


def _numeric_jacobian(problem, state, n_view: int, step: float = 1e-6) -> np.ndarray:
    """Dense d residuals / d all unknowns (rows masked), central differences of ``retract``."""
    r0, _ = problem.evaluate(state, jacobians=False)
    V = r0.shape[0]
    P = problem.n_shared
    cols = []
    for j in range(P + V * n_view):
        out = []
        for sign in (1.0, -1.0):
            d_shared = np.zeros(P)
            d_views = np.zeros((V, n_view))
            if j < P:
                d_shared[j] = sign * step
            else:
                d_views[(j - P) // n_view, (j - P) % n_view] = sign * step
            r, _ = problem.evaluate(problem.retract(state, d_shared, d_views if n_view else None), jacobians=False)
            out.append(r[problem.mask].ravel())
        cols.append((out[0] - out[1]) / (2 * step))
    return np.stack(cols, axis=1)


def _bound(J: np.ndarray, sigma_px: float, J_rel: np.ndarray) -> np.ndarray:
    """CRLB std of ``J_rel @ theta`` (6,: rotation rad, translation m)."""
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    Js = J / scale
    cov = np.linalg.inv(Js.T @ Js) / np.outer(scale, scale) * sigma_px**2
    return np.sqrt(np.diag(J_rel @ cov @ J_rel.T))


def planar_crlb(scene, views, sigma_px: float) -> dict:
    """CRLB std of ``T_cam0_cam1`` (mm, deg per component) for the planar stereo problem."""
    K = len(scene.cameras)
    obj, img, mask = _pack_planar(views, K)
    params = tuple(CameraParameterization.build("plumb_bob", FIXED) for _ in range(K))
    problem = RigPlanarBundle(obj, img, mask, params, scene.names)
    T_k0 = [invert_transform(scene.T_cam0_camk(k)) for k in range(K)]
    state = RigPlanarState(
        tuple(np.concatenate([c.intrinsics.as_array(), c.distortion.as_array()]) for c in scene.cameras),
        np.stack([T[:3, :3] for T in T_k0]),
        np.stack([T[:3, 3] for T in T_k0]),
        np.stack([T[:3, :3] for T in views.T_cam0_target]),
        np.stack([T[:3, 3] for T in views.T_cam0_target]),
    )
    J = _numeric_jacobian(problem, state, 6)
    _, J_k = relative_pose_jacobian(np.eye(4), T_k0[1])
    J_rel = np.zeros((6, J.shape[1]))
    e = problem.extrinsic_offset(1)
    J_rel[:, e : e + 6] = J_k
    std = _bound(J, sigma_px, J_rel)
    return _as_components(std)


def known_pose_crlb(scene, views, sigma_px: float) -> dict:
    """CRLB std of ``T_cam0_cam1`` for the known-pose (static cameras, tracked board) rig."""
    K = len(scene.cameras)
    rows = [(k, j) for k in range(K) for j in range(len(views.object_points[k]))]
    obj = np.stack([views.object_points[k][j] for k, j in rows])
    img = np.stack([views.image_points[k][j] for k, j in rows])
    X = np.stack([views.T_world_tracked[k][j] for k, j in rows])
    params = tuple(CameraParameterization.build("plumb_bob", FIXED) for _ in range(K))
    problem = RigChainBundle(
        obj,
        img,
        np.ones(obj.shape[:2], dtype=bool),
        np.array([k for k, _ in rows]),
        X[:, :3, :3],
        X[:, :3, 3],
        params,
        scene.names,
    )
    A = [invert_transform(c.T_base_camera) for c in scene.cameras]
    state = RigChainState(
        tuple(np.concatenate([c.intrinsics.as_array(), c.distortion.as_array()]) for c in scene.cameras),
        np.stack([T[:3, :3] for T in A]),
        np.stack([T[:3, 3] for T in A]),
        views.T_offset[:3, :3],
        views.T_offset[:3, 3],
    )
    J = _numeric_jacobian(problem, state, 0)
    J_0, J_k = relative_pose_jacobian(A[0], A[1])
    J_rel = np.zeros((6, J.shape[1]))
    J_rel[:, problem.A_offset(0) : problem.A_offset(0) + 6] = J_0
    J_rel[:, problem.A_offset(1) : problem.A_offset(1) + 6] = J_k
    return _as_components(_bound(J, sigma_px, J_rel))


def _as_components(std6: np.ndarray) -> dict:
    """(rotation rad, translation m) -> {tx ty tz: mm, rx ry rz: deg}."""
    return {
        "tx": 1e3 * std6[3],
        "ty": 1e3 * std6[4],
        "tz": 1e3 * std6[5],
        "rx": math.degrees(std6[0]),
        "ry": math.degrees(std6[1]),
        "rz": math.degrees(std6[2]),
    }


def _error(T: np.ndarray, T_true: np.ndarray) -> dict:
    rot = np.degrees(matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T))
    t = 1e3 * (T[:3, 3] - T_true[:3, 3])
    return dict(zip(COMPONENTS, (*t, *rot)))


def _sigmas(result) -> dict:
    """The reported formal 1-sigma of T_cam0_cam1 per component (mm, deg)."""
    std = result.relative_std[1]
    assert std is not None
    return dict(zip(COMPONENTS, (*std.translation_mm, *std.rotation_deg)))


def _noisy(image_points, sigma: float, rng: np.random.Generator) -> list[list[np.ndarray | None]]:
    """``[camera][view]`` pixels plus fresh Gaussian noise (None stays None)."""
    return [[None if uv is None else uv + rng.normal(0.0, sigma, uv.shape) for uv in cam] for cam in image_points]


def _opencv_stereo(obj, img, size=(640, 480)):
    """Per-camera calibrateCamera, then stereoCalibrate refining everything (k3 fixed).
    Returns T_cam0_cam1 (4, 4) and the stereo RMS (per 2-D point)."""
    both = [i for i in range(len(obj[0])) if obj[0][i] is not None and obj[1][i] is not None]
    pts = [np.asarray(obj[0][i], np.float32) for i in both]
    uv0 = [np.asarray(img[0][i], np.float32) for i in both]
    uv1 = [np.asarray(img[1][i], np.float32) for i in both]
    _, K0, D0, _, _ = cv2.calibrateCamera(pts, uv0, size, None, None, flags=cv2.CALIB_FIX_K3)
    _, K1, D1, _, _ = cv2.calibrateCamera(pts, uv1, size, None, None, flags=cv2.CALIB_FIX_K3)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    out = cv2.stereoCalibrate(
        pts, uv0, uv1, K0, D0, K1, D1, size, flags=cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3, criteria=criteria
    )
    T_cam1_cam0 = np.eye(4)
    T_cam1_cam0[:3, :3], T_cam1_cam0[:3, 3] = out[5], out[6].ravel()
    return invert_transform(T_cam1_cam0), float(out[0])


def _ours(obj, img, names):
    return calibrate_rig_planar(obj, img, (640, 480), camera_names=names, fix="k3", cross_validation_groups=0)


def _stereo_monte_carlo(res: Result, config: BenchConfig) -> dict:
    trials = config.pick(3, 40, 200)
    scene = simrig.stereo_rig()
    rng = np.random.default_rng(config.seed)
    base = simrig.planar_observations(scene, N_VIEWS, rng, noise_px=0.0)
    T_true = scene.T_cam0_camk(1)
    out = {}
    rows, goal_ratios, speed = [], [], []
    for s_i, sigma in enumerate(SIGMAS):
        bound = planar_crlb(scene, base, sigma)
        err: dict[str, list[dict]] = {"ours": [], "opencv": []}
        z: list[float] = []
        t_ours, t_cv = [], []
        noise_rng = np.random.default_rng(config.seed + 1000 * (s_i + 1))
        for _ in range(trials):
            img = _noisy(base.image_points, sigma, noise_rng)
            t0 = time.perf_counter()
            result = _ours(base.object_points, img, scene.names)
            t_ours.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            T_cv, _ = _opencv_stereo(base.object_points, img)
            t_cv.append(time.perf_counter() - t0)
            e = _error(result.T_cam0_camk[1], T_true)
            err["ours"].append(e)
            err["opencv"].append(_error(T_cv, T_true))
            sig = _sigmas(result)
            z.extend(abs(e[c]) / sig[c] for c in COMPONENTS)
        z_arr = np.array(z)
        stats = {}
        for c in COMPONENTS:
            rms_ours = math.sqrt(np.mean([e[c] ** 2 for e in err["ours"]]))
            rms_cv = math.sqrt(np.mean([e[c] ** 2 for e in err["opencv"]]))
            stats[c] = {"crlb": bound[c], "ours": rms_ours, "opencv": rms_cv}
            rows.append(
                [
                    fmt(sigma),
                    c,
                    fmt(bound[c]),
                    fmt(ratio(rms_ours, bound[c])),
                    fmt(ratio(rms_cv, bound[c])),
                    fmt(ratio(rms_ours, rms_cv)),
                ]
            )
            goal_ratios.append((ratio(rms_ours, bound[c]), sigma, c))
        within1, within3 = float(np.mean(z_arr < 1.0)), float(np.mean(z_arr < 3.0))
        speed.append(
            [fmt(sigma), fmt(1e3 * median(t_ours)), fmt(1e3 * median(t_cv)), fmt(ratio(median(t_ours), median(t_cv)))]
        )
        out[str(sigma)] = {
            "stats": stats,
            "within_1sigma": within1,
            "within_3sigma": within3,
            "time_ours_s": median(t_ours),
            "time_opencv_s": median(t_cv),
        }
        res.goal(
            f"stereo: truth within reported ±1σ / ±3σ (σ {sigma} px, 6 components × {trials} trials)",
            "≈ 68 % (63–73 %) / ≥ 99 %",
            f"{100 * within1:.1f} % / {100 * within3:.1f} %",
            0.63 <= within1 <= 0.73 and within3 >= 0.99 if trials >= 40 else None,
        )
    res.table(
        f"Stereo pair, {N_VIEWS} views: RMS error of T_left_right over {trials} trials / CRLB std",
        ["σ px", "component", "CRLB std (mm or deg)", "ours / CRLB", "OpenCV / CRLB", "ours / OpenCV"],
        rows,
        note="t in mm (camera 1's centre in camera 0's frame), r in degrees about camera 0's axes. Monte-Carlo "
        f"standard error of an RMS ratio ~1/sqrt(2n) = {100 / math.sqrt(2 * trials):.0f} %.",
    )
    res.table(
        "Stereo pair: time per calibration (median; both include the per-camera initialisation)",
        ["σ px", "ours ms", "OpenCV ms", "ours / OpenCV"],
        speed,
    )
    worst = max(goal_ratios)
    se = worst[0] / math.sqrt(2 * trials)
    res.goal(
        "stereo: RMS error of every baseline and rotation component / CRLB, σ ≤ 0.3 px",
        "≤ 1.1 within Monte-Carlo noise (ratio − 1.96 SE ≤ 1.1)",
        f"worst {fmt(worst[0])} ± {fmt(se, 2)} ({worst[2]}, σ {worst[1]})",
        worst[0] - 1.96 * se <= 1.1 if trials >= 40 else None,
    )
    return out


def _known_pose_monte_carlo(res: Result, config: BenchConfig) -> dict:
    trials = config.pick(2, 20, 200)
    sigma = 0.3
    scene = simrig.non_overlapping_pair()
    rng = np.random.default_rng(config.seed + 7)
    base = simrig.known_pose_observations(scene, 12, rng, noise_px=0.0)
    bound = known_pose_crlb(scene, base, sigma)
    T_true = scene.T_cam0_camk(1)
    noise_rng = np.random.default_rng(config.seed + 8)
    errors: list[dict] = []
    z: list[float] = []
    for _ in range(trials):
        img = _noisy(base.image_points, sigma, noise_rng)
        result = calibrate_rig_known_poses(
            base.object_points,
            img,
            base.T_world_tracked,
            (640, 480),
            fix="k3",
            cross_validation_groups=0,
            pose_sigma_m=None,  # exact poses, as the bound assumes (tracker noise: _pose_noise_monte_carlo)
            pose_sigma_rad=None,
        )
        e = _error(result.T_cam0_camk[1], T_true)
        errors.append(e)
        sig = _sigmas(result)
        z.extend(abs(e[c]) / sig[c] for c in COMPONENTS)
    rows = []
    ratios = []
    for c in COMPONENTS:
        rms = math.sqrt(np.mean([e[c] ** 2 for e in errors]))
        ratios.append(ratio(rms, bound[c]))
        rows.append([c, fmt(bound[c]), fmt(rms), fmt(ratio(rms, bound[c]))])
    within1 = float(np.mean(np.array(z) < 1.0))
    res.table(
        f"Non-overlapping pair, known poses (12 tracked views per camera, σ {sigma} px): RMS error over {trials} trials / CRLB",
        ["component", "CRLB std (mm or deg)", "ours RMS error", "ours / CRLB"],
        rows,
        note=f"truth within reported ±1σ in {100 * within1:.1f} % of the {len(z)} normalised components.",
    )
    worst = max(ratios)
    se = worst / math.sqrt(2 * trials)
    res.goal(
        "non-overlapping known-pose pair: RMS error of every component / CRLB (σ 0.3 px)",
        "≤ 1.1 within Monte-Carlo noise (ratio − 1.96 SE ≤ 1.1)",
        f"worst {fmt(worst)} ± {fmt(se, 2)} ({COMPONENTS[ratios.index(worst)]})",
        worst - 1.96 * se <= 1.1 if trials >= 20 else None,
    )
    res.goal(
        "non-overlapping known-pose pair: truth within reported ±1σ",
        "≈ 68 % (63–73 %)",
        f"{100 * within1:.1f} %",
        0.63 <= within1 <= 0.73 if trials >= 20 else None,
    )
    return {"bound": bound, "ratios": dict(zip(COMPONENTS, ratios)), "within_1sigma": within1}


#: Tracked-pose noise of the pose-noise Monte Carlo, 1-sigma per axis (a real arm's, README).
POSE_SIGMA_M = 0.5e-3
POSE_SIGMA_DEG = 0.05


def _tracked(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A measurement of the true ``T_world_tracked``: ``[exp([w]x) R, t + tau]`` (the solver's model)."""
    from camcal_ros.core.transforms import rodrigues_to_matrix

    out = np.array(T, dtype=float)
    out[:3, :3] = rodrigues_to_matrix(rng.normal(0.0, math.radians(POSE_SIGMA_DEG), 3)) @ out[:3, :3]
    out[:3, 3] += rng.normal(0.0, POSE_SIGMA_M, 3)
    return out


def _mount_z(result, scene) -> list[float]:
    """|error| / formal sigma of each camera's T_camk_world (``result.std``), 6 per camera."""
    z = []
    for name, T, cam in zip(result.camera_names, result.T_camera_world, scene.cameras):
        T_true = invert_transform(cam.T_base_camera)
        err = np.concatenate([matrix_to_rodrigues(T[:3, :3] @ T_true[:3, :3].T), T[:3, 3] - T_true[:3, 3]])
        std = [result.std[f"T_{name}_world.{c}"] for c in ("rx", "ry", "rz", "tx", "ty", "tz")]
        z.extend(np.abs(err) / np.array(std))
    return z


def _pose_noise_monte_carlo(res: Result, config: BenchConfig) -> dict:
    """The non-overlapping pair with a real tracker's noise: is every sigma still honest?"""
    trials = config.pick(2, 20, 100)
    sigma = 0.3
    scene = simrig.non_overlapping_pair()
    T_true = scene.T_cam0_camk(1)
    rng = np.random.default_rng(config.seed + 9)
    out: dict = {}
    rows = []
    modes: dict[str, dict] = {"auto": {}, "exact": {"pose_sigma_m": None, "pose_sigma_rad": None}}
    for mode in modes:
        out[mode] = {"z_relative": [], "z_mount": [], "errors": [], "sigma_m": [], "sigma_deg": []}
    for _ in range(trials):
        views = simrig.known_pose_observations(scene, 12, rng, noise_px=sigma)
        poses = [[_tracked(T, rng) for T in per_camera] for per_camera in views.T_world_tracked]
        for mode, options in modes.items():
            result = calibrate_rig_known_poses(
                views.object_points,
                views.image_points,
                poses,
                (640, 480),
                camera_names=scene.names,
                fix="k3",
                cross_validation_groups=0,
                **options,
            )
            e = _error(result.T_cam0_camk[1], T_true)
            sig = _sigmas(result)
            out[mode]["errors"].append(e)
            out[mode]["z_relative"].extend(abs(e[c]) / sig[c] for c in COMPONENTS)
            out[mode]["z_mount"].extend(_mount_z(result, scene))
            out[mode]["sigma_m"].append(result.pose_sigma_m)
            out[mode]["sigma_deg"].append(math.degrees(result.pose_sigma_rad))
    for mode in ("auto", "exact"):
        d = out[mode]
        zr, zm = np.array(d["z_relative"]), np.array(d["z_mount"])
        rms_b = math.sqrt(np.mean([sum(e[c] ** 2 for c in ("tx", "ty", "tz")) for e in d["errors"]]))
        d["summary"] = {
            "relative_within_1sigma": float(np.mean(zr < 1)),
            "relative_within_2sigma": float(np.mean(zr < 2)),
            "mount_within_1sigma": float(np.mean(zm < 1)),
            "mount_within_2sigma": float(np.mean(zm < 2)),
            "rms_baseline_vector_error_mm": rms_b,
        }
        rows.append(
            [
                "auto (default)" if mode == "auto" else "exact poses",
                f"{fmt(1e3 * median(d['sigma_m']))} mm, {fmt(median(d['sigma_deg']))} deg",
                f"{100 * np.mean(zr < 1):.1f} % / {100 * np.mean(zr < 2):.1f} %",
                f"{100 * np.mean(zm < 1):.1f} % / {100 * np.mean(zm < 2):.1f} %",
                fmt(rms_b),
            ]
        )
    res.table(
        f"Non-overlapping pair with tracked-pose noise ({1e3 * POSE_SIGMA_M:g} mm, {POSE_SIGMA_DEG:g} deg per axis; "
        f"12 views per camera, corners σ {sigma} px, {trials} trials): is the reported σ honest?",
        ["pose_noise", "estimated pose noise (median)", "camera→camera within ±1σ / ±2σ",
         "world→camera within ±1σ / ±2σ", "RMS baseline-vector error mm"],
        rows,
        note="Each trial draws new board poses, corner noise and pose noise; ±1σ should hold 68 %, ±2σ 95 % "
        "(6 components per transform, 2 world→camera transforms per trial). Exact poses (the solver ignoring the "
        "tracker's noise) report sigmas several times too small.",
    )
    auto = out["auto"]["summary"]
    ok = all(0.63 <= auto[f"{k}_within_1sigma"] <= 0.73 for k in ("relative", "mount"))
    res.goal(
        "known-pose pair with tracked-pose noise (pose_noise auto): truth within reported ±1σ",
        "≈ 68 % (63–73 %), camera→camera and world→camera",
        f"{100 * auto['relative_within_1sigma']:.1f} % / {100 * auto['mount_within_1sigma']:.1f} %",
        ok if trials >= 50 else None,
    )
    return {mode: out[mode]["summary"] for mode in out}


def _rendered_stereo(res: Result, config: BenchConfig) -> dict:
    """Rendered stereo views through the detector: is the reported sigma honest there?"""
    from camcal_ros.core import detect

    trials = config.pick(1, 4, 20)
    scene = simrig.stereo_rig()
    T_true = scene.T_cam0_camk(1)
    z: list[float] = []
    errors: list[dict] = []
    sigmas: list[dict] = []
    sigma_px = []
    for trial in range(trials):
        rng = np.random.default_rng(config.seed + 500 + trial)
        views = simrig.planar_observations(scene, 12, rng, noise_px=0.0)
        images = simrig.render_views(scene, views.T_cam0_target, rng)
        obj: list[list] = [[], []]
        img: list[list] = [[], []]
        for k in range(2):
            for image in images[k]:
                d = detect(image, scene.target)
                obj[k].append(None if d is None else d.object_points)
                img[k].append(None if d is None else d.image_points)
        result = _ours(obj, img, scene.names)
        e, sig = _error(result.T_cam0_camk[1], T_true), _sigmas(result)
        errors.append(e)
        sigmas.append(sig)
        sigma_px.append(result.sigma_px)
        z.extend(abs(e[c]) / sig[c] for c in COMPONENTS)
    z_arr = np.array(z)
    rows = []
    for c in COMPONENTS:
        rms_err = math.sqrt(np.mean([e[c] ** 2 for e in errors]))
        rms_sig = math.sqrt(np.mean([s[c] ** 2 for s in sigmas]))
        rows.append([c, fmt(rms_sig), fmt(rms_err), fmt(ratio(rms_err, rms_sig))])
    within1, within2 = float(np.mean(z_arr < 1.0)), float(np.mean(z_arr < 2.0))
    res.table(
        f"Rendered stereo pair (12 views, detector corners, {trials} scenes): error vs reported σ",
        ["component", "RMS reported σ (mm or deg)", "RMS error", "error / σ"],
        rows,
        note=f"estimated corner noise {fmt(median(sigma_px))} px per coordinate (median); truth within ±1σ in "
        f"{100 * within1:.0f} %, ±2σ in {100 * within2:.0f} % of {len(z)} components.",
    )
    res.goal(
        "rendered stereo: truth within reported ±2σ (detector corners)",
        "≥ 90 %",
        f"{100 * within2:.1f} % ({len(z)} components)",
        within2 >= 0.9 if trials >= 10 else None,
    )
    return {"within_1sigma": within1, "within_2sigma": within2, "sigma_px": sigma_px}


def _real_pair(res: Result) -> dict:
    from camcal_ros.core import detect, target_from_config

    root = shared_data_dir() / "opencv_left_right"
    if not root.is_dir():
        res.skip("real pair", f"{root} does not exist")
        return {}
    target = target_from_config({"pattern": "chessboard", "cols": 9, "rows": 6, "square_size": 0.03})
    obj: list[list] = [[], []]
    img: list[list] = [[], []]
    for i in range(1, 15):
        for k, side in enumerate(("left", "right")):
            image = cv2.imread(str(root / side / f"{side}{i:02d}.jpg"))
            d = None if image is None else detect(image, target)
            obj[k].append(None if d is None else d.object_points)
            img[k].append(None if d is None else d.image_points)
    t0 = time.perf_counter()
    _ours(obj, img, ("left", "right"))
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours = calibrate_rig_planar(obj, img, (640, 480), camera_names=("left", "right"), fix="k3")
    t_ours_cv = time.perf_counter() - t0
    t0 = time.perf_counter()
    T_cv, rms_cv = _opencv_stereo(obj, img)
    t_cv = time.perf_counter() - t0
    T_ours_cv = 1e3 * invert_transform(ours.T_cam0_camk[1])[:3, 3]  # OpenCV's T (p_right = R p_left + T)
    T_cv_cv = 1e3 * invert_transform(T_cv)[:3, 3]
    std, cv = ours.relative_std[1], ours.cross_validated_std[1]
    assert std is not None and cv is not None
    rows = [
        [
            "ours (joint)",
            *(fmt(v, 4) for v in T_ours_cv),
            fmt(1e3 * ours.baseline_m(), 5),
            fmt(ours.rms_px, 4),
            f"{fmt(1e3 * t_ours)} ({fmt(1e3 * t_ours_cv)} with the jackknife)",
        ],
        [
            "cv2.stereoCalibrate",
            *(fmt(v, 4) for v in T_cv_cv),
            fmt(1e3 * np.linalg.norm(T_cv[:3, 3]), 5),
            fmt(rms_cv, 4),
            fmt(1e3 * t_cv),
        ],
        ["Bouguet (README)", *(fmt(v, 4) for v in BOUGUET_T_MM), fmt(float(np.linalg.norm(BOUGUET_T_MM)), 5), "—", "—"],
    ]
    res.table(
        "Real left/right pair (14 views, same corners for ours and OpenCV, plumb_bob k3 = 0): T in OpenCV's convention",
        ["solver", "Tx mm", "Ty mm", "Tz mm", "baseline mm", "RMS px", "time ms"],
        rows,
        note=f"ours' 1σ: baseline {fmt(std.baseline_mm)} mm formal, {fmt(cv.baseline_mm)} mm jackknife "
        f"({ours.cv_groups} groups); rotation {fmt(std.angle_deg)} / {fmt(cv.angle_deg)} deg. "
        "OpenCV's time is calibrateCamera ×2 + stereoCalibrate; ours includes the per-camera solves (and, in "
        "brackets, the 14 jackknife re-solves of the cross-validated σ).",
    )
    diff = abs(1e3 * ours.baseline_m() - 1e3 * np.linalg.norm(T_cv[:3, 3]))
    res.goal(
        "real pair: baseline difference ours − stereoCalibrate (same corners)",
        "≤ 0.3 mm",
        f"{diff:.4f} mm",
        diff <= 0.3,
    )
    return {
        "T_ours_mm": T_ours_cv,
        "T_opencv_mm": T_cv_cv,
        "rms_ours": ours.rms_px,
        "rms_opencv": rms_cv,
        "time_ours_s": t_ours,
        "time_ours_with_jackknife_s": t_ours_cv,
        "time_opencv_s": t_cv,
        "baseline_std_mm": std.baseline_mm,
        "baseline_cv_std_mm": cv.baseline_mm,
    }


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Camera rigs: relative pose vs the Cramér–Rao bound and cv2.stereoCalibrate", config)
    res.note(__doc__.split("\n\n")[1].replace("\n", " "))
    res.note(
        "Rig parameters: camera 1 at (100, 2, 1) mm from camera 0, rotated (0.23, −1.5, 0.34) deg; lenses fx 560 "
        "and 580 px, k1 −0.12. Every component's error is the estimate minus the truth of T_cam0_cam1."
    )
    res.note(
        "Also standalone: `OPENBLAS_NUM_THREADS=1 python -m bench.rig_accuracy` (prints this section; "
        "`--quick`, `--smoke`)."
    )
    res.data["stereo"] = _stereo_monte_carlo(res, config)
    res.data["known_pose"] = _known_pose_monte_carlo(res, config)
    res.data["pose_noise"] = _pose_noise_monte_carlo(res, config)
    res.data["rendered"] = _rendered_stereo(res, config)
    res.data["real"] = _real_pair(res)
    return res.finish()


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.rig_accuracy [--smoke | --quick]`` (see :func:`bench.run_all.run_standalone`)."""
    from .run_all import run_standalone

    return run_standalone(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
