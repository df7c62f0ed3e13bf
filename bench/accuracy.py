"""Accuracy against the Cramér–Rao lower bound, OpenCV and mrcal (synthetic, Monte Carlo).

Scene: 9x6 chessboard, 25 mm squares, 20 fixed seeded board poses 0.4–1.2 m away
tilted up to 45 deg, two 640x480 cameras (:data:`bench.scene.CAMERAS`), plumb_bob
truth k1=-0.28 k2=0.07 p1=0.001 p2=-0.0005 k3=0. Each trial adds fresh Gaussian
noise of sigma px per coordinate to the same corners; every estimator sees the
same noisy corners. The model is plumb_bob with k3 fixed at 0 and zero skew for
all of them (OpenCV ``CALIB_FIX_K3``; mrcal ``LENSMODEL_OPENCV4``, whose
parameters are exactly fx fy cx cy k1 k2 p1 p2).

Figures of merit (per parameter): RMS error over trials / CRLB std (1.0 is
efficient), bias in CRLB units, the fraction of trials whose truth lies within the
estimator's own reported 1 sigma / 3 sigma, and for known poses the gain
(planar RMS error / known-pose RMS error) against the gain the bounds allow.
"""

from __future__ import annotations

import math

import numpy as np

from . import crlb, ours, peers
from .common import BenchConfig, Result, fmt, ratio
from .plot import bar_plot, line_plot
from .scene import CAMERAS, TRUE_DISTORTION, make_scene, perturb_poses

NAME = "accuracy"
REPORTED = ("fx", "fy", "cx", "cy", "k1", "k2")
KNOWN_POSE_REPORTED = ("fx", "cx", "k1")
N_VIEWS = 20
#: Tracker noise levels: (translation std per axis in metres, rotation std per axis in degrees).
POSE_NOISE = ((0.0, 0.0), (0.2e-3, 0.02), (0.5e-3, 0.05), (1.0e-3, 0.1), (2.0e-3, 0.2))
POSE_NOISE_SIGMA_PX = 0.3


def _truth(intrinsics) -> dict:
    t = {"fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx, "cy": intrinsics.cy}
    t.update(TRUE_DISTORTION.as_dict())
    return t


def _error_row(params: dict, truth: dict, names=REPORTED) -> list[float]:
    return [params[n] - truth[n] for n in names]


def _stats(errors: list, bound: dict, names=REPORTED) -> dict:
    """RMS / bound, its Monte-Carlo standard error, bias / bound, per parameter."""
    out = {}
    e = np.asarray(errors, dtype=float).reshape(-1, len(names))
    n = e.shape[0]
    for k, name in enumerate(names):
        if n == 0:
            out[name] = {"n": 0}
            continue
        rms = float(np.sqrt(np.mean(e[:, k] ** 2)))
        r = ratio(rms, bound[name])
        out[name] = {
            "n": n,
            "rms": rms,
            "rms_over_crlb": r,
            # RMS of n Gaussian samples has relative standard error ~ 1/sqrt(2n)
            "rms_over_crlb_se": r / math.sqrt(2 * n) if math.isfinite(r) else None,
            "bias_over_crlb": ratio(float(np.mean(e[:, k])), bound[name]),
            "bias_se": 1.0 / math.sqrt(n) * ratio(float(np.std(e[:, k])), bound[name]),
        }
    return out


def _coverage(errors: list, stds: list, names=REPORTED) -> dict:
    """Fraction of (trial, parameter) pairs with |error| <= 1 and 3 reported std."""
    e = np.abs(np.asarray(errors, dtype=float).reshape(-1, len(names)))
    s = np.asarray(stds, dtype=float).reshape(-1, len(names))
    ok = np.isfinite(s) & (s > 0)
    if not ok.any():
        return {"n": 0}
    return {
        "n": int(ok.sum()),
        "within_1sigma": float(np.mean(e[ok] <= s[ok])),
        "within_3sigma": float(np.mean(e[ok] <= 3 * s[ok])),
    }


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Accuracy vs the Cramér–Rao bound, OpenCV and mrcal (synthetic)", config)
    trials = config.pick(smoke=3, quick=12, full=200)
    sigmas = config.pick(smoke=(0.3,), quick=(0.1, 0.3, 1.0), full=(0.1, 0.3, 1.0))
    cameras = list(CAMERAS.items())[: config.pick(1, 2, 2)]
    mrcal_trials = config.pick(smoke=0, quick=1, full=20)
    pose_trials = config.pick(smoke=2, quick=6, full=100)

    have_ours, why_not = ours.available()
    if not have_ours:
        res.skip("camcal_ros (ours)", why_not)
    have_mrcal, mrcal_note = (
        (False, "not used at this level") if mrcal_trials == 0 else peers.ensure_mrcal(config.install_peers)
    )
    if not have_mrcal:
        res.skip("mrcal", mrcal_note)
    res.data["mrcal"] = mrcal_note
    res.data.update(trials=trials, sigmas=list(sigmas), n_views=N_VIEWS, mrcal_trials=mrcal_trials if have_mrcal else 0)
    res.note(
        f"{N_VIEWS} fixed board poses per camera (seed {config.seed} + camera index), {trials} trials of fresh "
        "noise per (camera, sigma); every estimator sees the same noisy corners. Model for all: plumb_bob, "
        "k3 = 0 fixed, skew 0 (OpenCV CALIB_FIX_K3, default termination criteria; mrcal LENSMODEL_OPENCV4 with "
        "--skip-calobject-warp-solve --skip-outlier-rejection --skip-regularization, i.e. plain maximum "
        "likelihood like the others, on the first trials only)."
    )
    res.note(
        f"Monte-Carlo uncertainty: an RMS over n trials has relative standard error ~1/sqrt(2n) "
        f"({100 / math.sqrt(2 * trials):.0f} % at n = {trials}); the ours/OpenCV column pairs identical noise "
        "draws and is much tighter than either ratio to the bound."
    )

    planar_rows, honesty_rows, kp_rows, pose_rows = {}, [], [], []
    summary = {}
    for ci, (cam_name, intr) in enumerate(cameras):
        scene = make_scene(intr, N_VIEWS, seed=config.seed + ci)
        truth = _truth(intr)
        obj = [scene.object_points] * scene.n_views
        T_world_tracked = scene.T_world_tracked
        cross = crlb.planar_crlb_via_bundle(scene, 1.0)
        if cross:
            mine = crlb.planar_crlb(scene, 1.0)
            diff = max(abs(cross[k] / mine[k] - 1) for k in REPORTED)
            res.data.setdefault("crlb_crosscheck_max_rel_diff", {})[cam_name] = diff
        cam_summary = summary.setdefault(cam_name, {})
        for si, sigma in enumerate(sigmas):
            bound = crlb.planar_crlb(scene, sigma)
            kp_bound = crlb.known_pose_crlb(scene, sigma)
            rng = np.random.default_rng([config.seed, ci, si])
            err = {"ours": [], "opencv": [], "mrcal": [], "ours_kp": []}
            std = {"ours": [], "opencv": [], "ours_kp": []}
            failures = {"ours": 0, "ours_kp": 0, "mrcal": 0}
            for t in range(trials):
                uv = list(scene.noisy(sigma, rng))
                cv = peers.opencv_calibrate(obj, uv, scene.image_size, fix_k3=True, with_std=True)
                err["opencv"].append(_error_row(cv.params, truth))
                std["opencv"].append([cv.std[n] for n in REPORTED])
                if have_ours:
                    for key, call in (
                        ("ours", lambda: ours.calibrate_planar(obj, uv, scene.image_size)),
                        (
                            "ours_kp",
                            lambda: ours.calibrate_known_poses(
                                obj, uv, T_world_tracked, scene.image_size, pose_sigma_m=None, pose_sigma_rad=None
                            ),
                        ),
                    ):
                        try:
                            r = call()
                        except Exception as exc:  # a failed solve is a result: count it
                            failures[key] += 1
                            res.data.setdefault("failure_messages", []).append(f"{key}: {type(exc).__name__}: {exc}")
                            continue
                        if not r.success:
                            failures[key] += 1
                        err[key].append(_error_row(r.params, truth))
                        std[key].append([r.std.get(n, float("nan")) for n in REPORTED])
                if have_mrcal and t < mrcal_trials:
                    try:
                        m = peers.mrcal_calibrate(
                            config.work_dir / "mrcal_accuracy",
                            [f"frame{i:03d}.png" for i in range(len(uv))],
                            uv,
                            scene.image_size,
                            9,
                            6,
                            0.025,
                            0.5 * (intr.fx + intr.fy),
                            lensmodel="LENSMODEL_OPENCV4",
                            warp=False,
                            outlier_rejection=False,
                            regularization=False,
                            glob="frame*.png",
                        )
                        err["mrcal"].append(_error_row(m.params, truth))
                    except Exception as exc:
                        failures["mrcal"] += 1
                        res.data.setdefault("failure_messages", []).append(f"mrcal: {exc}")
            stats = {k: _stats(err[k], bound) for k in ("ours", "opencv", "mrcal")}
            # mrcal ran on the first trials only: compare it with ours on exactly those (paired)
            n_m = len(err["mrcal"])
            ours_on_mrcal_trials = _stats(err["ours"][:n_m], bound) if n_m and len(err["ours"]) >= n_m else None
            kp_stats = _stats(err["ours_kp"], kp_bound)
            cover = {k: _coverage(err[k], std[k]) for k in std}
            cam_summary[str(sigma)] = {
                "crlb": bound,
                "crlb_known_pose": kp_bound,
                "planar": stats,
                "known_pose": kp_stats,
                "coverage": cover,
                "failures": failures,
            }
            for name in REPORTED:
                planar_rows.setdefault(cam_name, []).append(
                    [
                        sigma,
                        name,
                        fmt(bound[name]),
                        fmt(stats["ours"][name].get("rms_over_crlb")),
                        fmt(stats["opencv"][name].get("rms_over_crlb")),
                        fmt(stats["mrcal"][name].get("rms_over_crlb")),
                        fmt(ratio(stats["ours"][name].get("rms"), stats["opencv"][name].get("rms"))),
                        fmt(ratio(ours_on_mrcal_trials[name].get("rms"), stats["mrcal"][name].get("rms")))
                        if ours_on_mrcal_trials
                        else "—",
                        fmt(stats["ours"][name].get("bias_over_crlb"), 2),
                        fmt(stats["opencv"][name].get("bias_over_crlb"), 2),
                    ]
                )
            honesty_rows.append(
                [
                    cam_name,
                    sigma,
                    _pct(cover["ours"].get("within_1sigma")),
                    _pct(cover["ours"].get("within_3sigma")),
                    _pct(cover["ours_kp"].get("within_1sigma")),
                    _pct(cover["ours_kp"].get("within_3sigma")),
                    _pct(cover["opencv"].get("within_1sigma")),
                    _pct(cover["opencv"].get("within_3sigma")),
                    f"{failures['ours']} / {failures['ours_kp']}",
                ]
            )
            for name in KNOWN_POSE_REPORTED:
                kp_rows.append(
                    [
                        cam_name,
                        sigma,
                        name,
                        fmt(kp_bound[name]),
                        fmt(kp_stats[name].get("rms_over_crlb")),
                        fmt(ratio(stats["ours"][name].get("rms"), kp_stats[name].get("rms"))),
                        fmt(ratio(bound[name], kp_bound[name])),
                    ]
                )

        # tracker noise on the given poses, one image noise level
        sigma = POSE_NOISE_SIGMA_PX if POSE_NOISE_SIGMA_PX in sigmas else sigmas[0]
        planar_rms = cam_summary[str(sigma)]["planar"]["ours"]
        planar_bound = cam_summary[str(sigma)]["crlb"]
        kp_bound0 = crlb.known_pose_crlb(scene, sigma)
        pose_summary = cam_summary.setdefault("pose_noise", {"sigma_px": sigma, "levels": []})
        for li, (s_t, s_r) in enumerate(POSE_NOISE):
            bound_noisy = crlb.known_pose_crlb(scene, sigma, s_t, s_r)
            errs = []
            if have_ours:
                rng = np.random.default_rng([config.seed, ci, 100 + li])
                for _ in range(pose_trials):
                    uv = list(scene.noisy(sigma, rng))
                    poses = perturb_poses(T_world_tracked, s_t, s_r, rng)
                    try:
                        # pose_noise "auto" (the node's default): the tracker noise is
                        # estimated from the data (variance components) and modelled
                        r = ours.calibrate_known_poses(
                            obj, uv, poses, scene.image_size, pose_sigma_m="auto", pose_sigma_rad="auto"
                        )
                    except Exception:
                        continue
                    errs.append(_error_row(r.params, truth))
            st = _stats(errs, kp_bound0)
            level = {
                "sigma_t_mm": s_t * 1e3,
                "sigma_r_deg": s_r,
                "n": len(errs),
                "bound_gain": {n: ratio(planar_bound[n], bound_noisy[n]) for n in REPORTED},
                "measured_gain": {n: ratio(planar_rms[n].get("rms"), st[n].get("rms")) for n in REPORTED},
                "over_noise_free_crlb": {n: st[n].get("rms_over_crlb") for n in REPORTED},
                "over_noisy_bound": {n: ratio(st[n].get("rms"), bound_noisy[n]) for n in REPORTED},
            }
            pose_summary["levels"].append(level)
            for name in KNOWN_POSE_REPORTED:
                pose_rows.append(
                    [
                        cam_name,
                        f"{s_t * 1e3:g} mm / {s_r:g}°",
                        name,
                        fmt(level["over_noise_free_crlb"][name]),
                        fmt(level["over_noisy_bound"][name]),
                        fmt(level["measured_gain"][name]),
                        fmt(level["bound_gain"][name]),
                    ]
                )

    res.data["summary"] = summary
    cross = res.data.get("crlb_crosscheck_max_rel_diff")
    if cross:
        res.note(
            "The bound is computed from this benchmark's own Jacobian (projection jacobians + pose "
            "perturbations, checked against finite differences); the solver's assembly "
            "(camcal_ros.core.bundle) gives the same planar bound to a relative "
            f"{max(cross.values()):.1e}."
        )
    cols = [
        "σ px",
        "param",
        "CRLB std",
        "ours / CRLB",
        "OpenCV / CRLB",
        f"mrcal / CRLB (n={mrcal_trials if have_mrcal else 0})",
        "ours / OpenCV",
        "ours / mrcal (same trials)",
        "ours bias / CRLB",
        "OpenCV bias / CRLB",
    ]
    for cam_name, rows in planar_rows.items():
        res.table(
            f"Planar calibration, camera {cam_name}: RMS error over {trials} trials / CRLB std",
            cols,
            rows,
            note="CRLB std in the parameter's unit (px for fx fy cx cy). Bias = mean error in CRLB std units "
            f"(Monte-Carlo standard error ~{1 / math.sqrt(trials):.2f}).",
        )
    res.table(
        "Honesty of the reported uncertainty: fraction of (trial, parameter) with the truth inside ±1σ / ±3σ",
        [
            "camera",
            "σ px",
            "ours planar 1σ",
            "ours planar 3σ",
            "ours known-pose 1σ",
            "ours known-pose 3σ",
            "OpenCV 1σ",
            "OpenCV 3σ",
            "failed solves (planar / known-pose)",
        ],
        honesty_rows,
        note="Over fx fy cx cy k1 k2, each estimator's own reported std; Gaussian ideal 68.3 % / 99.7 %. "
        "OpenCV's std comes from calibrateCameraExtended.",
    )
    res.table(
        "Known target poses (exact) vs planar: RMS error / known-pose CRLB, and the gain",
        [
            "camera",
            "σ px",
            "param",
            "known-pose CRLB std",
            "ours known-pose / CRLB",
            "measured gain (ours planar / ours known-pose)",
            "bound gain (planar CRLB / known-pose CRLB)",
        ],
        kp_rows,
        note="Known-pose bound: camera parameters and the one camera pose T_camera_world are free.",
    )
    res.table(
        f"Tracker noise on the given poses (σ = {POSE_NOISE_SIGMA_PX} px, {pose_trials} trials per level)",
        [
            "camera",
            "pose noise per axis",
            "param",
            "ours / noise-free known-pose CRLB",
            "ours / bound with tracker noise",
            "measured gain over planar",
            "bound gain with tracker noise",
        ],
        pose_rows,
        note="The 'bound with tracker noise' treats each tracked pose as a nuisance parameter with a Gaussian prior "
        "of the tracker's std: the best any estimator that models the tracker noise could do. An estimator that "
        "takes the poses as exact can be worse than it.",
    )

    _tracker_note(res, summary)
    _figures(res, config, summary, cameras, sigmas)
    _goals(res, summary, sigmas, have_ours)
    return res.finish()


def _tracker_note(res: Result, summary: dict) -> None:
    """Say where trusting noisy tracked poses stops paying off, if it does."""
    for cam, by_sigma in summary.items():
        levels = by_sigma.get("pose_noise", {}).get("levels", [])
        for lv in levels:
            # 0.9, not 1.0: a gain within Monte-Carlo noise of 1 is no finding
            worse = [
                n
                for n in KNOWN_POSE_REPORTED
                if lv["n"] and math.isfinite(lv["measured_gain"][n] or float("nan")) and lv["measured_gain"][n] < 0.9
            ]
            if worse:
                res.note(
                    f"Camera {cam.split()[0]}: from tracker noise {lv['sigma_t_mm']:g} mm / {lv['sigma_r_deg']:g}° per "
                    f"axis, calibrate_known_poses (pose_noise auto) is *less* accurate than planar calibration "
                    f"for {', '.join(worse)} (gain "
                    + ", ".join(f"{lv['measured_gain'][n]:.2f}" for n in worse)
                    + "), while the bound for an estimator that models the tracker noise still allows "
                    + ", ".join(f"{lv['bound_gain'][n]:.2f}" for n in worse)
                    + "."
                )
                break


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def _figures(res: Result, config: BenchConfig, summary: dict, cameras, sigmas) -> None:
    sigma = 0.3 if 0.3 in sigmas else sigmas[0]
    for ci, (cam_name, _) in enumerate(cameras):
        st = summary[cam_name][str(sigma)]["planar"]
        series = [
            (label, [st[key][n].get("rms_over_crlb") for n in REPORTED])
            for label, key in (("camcal_ros", "ours"), ("OpenCV", "opencv"), ("mrcal", "mrcal"))
            if any(st[key][n].get("n") for n in REPORTED)
        ]
        file = f"accuracy_planar_cam{'AB'[ci]}.png"
        bar_plot(
            config.figures_dir / file,
            list(REPORTED),
            series,
            f"RMS error / CRLB, camera {cam_name}, sigma = {sigma} px",
            "RMS error / CRLB std",
            hlines=[("goal 1.05", 1.05)],
        )
        res.figure(
            file,
            f"Planar calibration error relative to the Cramér–Rao bound, camera {cam_name}, σ = {sigma} px "
            "(1.0 = efficient).",
        )
    series = []
    color = 0
    for cam_name, _ in cameras:
        levels = summary[cam_name]["pose_noise"]["levels"]
        x = [lv["sigma_t_mm"] for lv in levels]
        tag = cam_name.split()[0]
        for n in ("fx", "cx"):
            if any(lv["n"] for lv in levels):
                series.append((f"{n} ours, cam {tag}", x, [lv["measured_gain"][n] for lv in levels], {"color": color}))
            series.append(
                (f"{n} bound, cam {tag}", x, [lv["bound_gain"][n] for lv in levels], {"color": color, "dashed": True})
            )
            color += 1
    file = "accuracy_gain_vs_pose_noise.png"
    line_plot(
        config.figures_dir / file,
        series,
        "Known-pose gain over planar vs tracker noise",
        "tracker noise per axis: translation mm (rotation = 0.1 deg per mm)",
        "RMS error planar / known-pose",
        logy=True,
        hlines=[("1 = no gain", 1.0)],
        legend="right",
    )
    res.figure(
        file,
        "Gain of known target poses over planar calibration (RMS error ratio) as tracker noise grows; "
        "'bound' is planar CRLB / known-pose CRLB with the tracker noise modelled.",
    )


def _goals(res: Result, summary: dict, sigmas, have_ours: bool) -> None:
    low = [s for s in sigmas if s <= 0.3]
    for key, label in (("planar", "planar"), ("known_pose", "known-pose")):
        ratios, worst = [], (float("nan"), 0.0, "")
        for cam, by_sigma in summary.items():
            for s in low:
                st = by_sigma[str(s)][key] if key == "known_pose" else by_sigma[str(s)][key]["ours"]
                for n in REPORTED:
                    r, se = st[n].get("rms_over_crlb"), st[n].get("rms_over_crlb_se")
                    if r is None:
                        continue
                    ratios.append(r)
                    if not (r <= worst[0]):
                        worst = (r, se, f"{n}, camera {cam.split()[0]}, σ {s}")
        if not (have_ours and ratios):
            res.goal(f"{label} RMS error / CRLB at σ ≤ 0.3 px", "≤ 1.05", "not measured", None)
            continue
        pooled = float(np.sqrt(np.mean(np.square(ratios))))
        res.goal(
            f"{label} RMS error / CRLB at σ ≤ 0.3 px, pooled over fx fy cx cy k1 k2, cameras and σ "
            "(root mean square of the ratios)",
            "≤ 1.05",
            fmt(pooled),
            pooled <= 1.05,
        )
        r, se, where = worst
        # the worst of many Monte-Carlo ratios is biased upwards: judge it against its own noise
        res.goal(
            f"{label} RMS error / CRLB, worst single parameter at σ ≤ 0.3 px",
            "≤ 1.05 within Monte-Carlo noise (ratio − 1.96 SE ≤ 1.05)",
            f"{fmt(r)} ± {fmt(se, 2)} ({where})",
            (r - 1.96 * se) <= 1.05,
        )
    if have_ours:
        vs_cv = [
            ratio(by_sigma[str(s)]["planar"]["ours"][n].get("rms"), by_sigma[str(s)]["planar"]["opencv"][n].get("rms"))
            for by_sigma in summary.values()
            for s in sigmas
            for n in REPORTED
        ]
        vs_cv = [v for v in vs_cv if math.isfinite(v)]
        if vs_cv:
            res.goal(
                "planar RMS error / OpenCV's on the same noisy corners, every parameter and σ",
                "≤ 1.01 (both are the maximum-likelihood estimator: equal up to convergence tolerance)",
                f"{min(vs_cv):.4f}–{max(vs_cv):.4f}",
                max(vs_cv) <= 1.01,
            )
    for k, target, test in (
        ("within_1sigma", "≈ 68 % (63–73 %)", lambda v: 0.63 <= v <= 0.73),
        ("within_3sigma", "≥ 99 %", lambda v: v >= 0.99),
    ):
        vals = [by_sigma[str(s)]["coverage"]["ours"].get(k) for by_sigma in summary.values() for s in sigmas]
        vals = [v for v in vals if v is not None]
        if vals:
            lo, hi = min(vals), max(vals)
            res.goal(
                f"truth within reported ±{k[7]}σ (planar, each camera and σ)",
                target,
                f"{100 * lo:.1f}–{100 * hi:.1f} %",
                all(test(v) for v in vals),
            )
        else:
            res.goal(f"truth within reported ±{k[7]}σ", target, "not measured", None)
