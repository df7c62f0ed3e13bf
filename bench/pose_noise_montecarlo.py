"""Monte-Carlo honesty of known-pose calibration under tracked-pose noise.

For each pose-noise level (0, 0.2 mm/0.02 deg, 0.5/0.05, 1/0.1, 2/0.2), each number of
views and each way of treating the poses (``exact``, ``fixed`` sigma = truth, ``auto`` =
variance components estimated from the data, and ``plugin``: the same ``auto`` solve with
the covariance that plugs the estimated sigmas in as if exact, as before they were
integrated over), prints the fraction of trials whose truth lies within the reported
1 sigma / 3 sigma per parameter, the 6-dof chi-square coverage of the extrinsic, the RMS fx
error and its gain over planar calibration of the same views. A summary table of the
``plugin`` and ``auto`` coverage per view count closes the run.

Run from the repository root (2 worker processes):
    GEOM=fixed|random NV=20 .venv/bin/python bench/pose_noise_montecarlo.py 200 [LEVELS]
``NV`` may list several view counts (``NV=5,8,12,20``); ``LEVELS`` are indices into the
levels above (``2,4``).
"""
import sys, time, math, os
from pathlib import Path
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for bench.scene
import numpy as np
from multiprocessing import Pool
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from scipy.spatial.transform import Rotation
from camcal_ros.core import calibrate_known_poses, calibrate_planar, make_transform
from camcal_ros.core.uncertainty import estimate_uncertainty
from bench.scene import perturb_poses

TRUTH = dict(fx=800.0, fy=795.0, cx=330.0, cy=245.0, k1=-0.25, k2=0.09)
T_CW = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [0.1, -0.05, 0.3])
PN = ["rx", "ry", "rz", "tx", "ty", "tz"]
NAMES = list(TRUTH) + [f"T_camera_world.{c}" for c in PN]
LEVELS = [(0.0, 0.0), (0.2, 0.02), (0.5, 0.05), (1.0, 0.1), (2.0, 0.2)]  # mm, deg
VIEW_COUNTS = [int(v) for v in os.environ.get("NV", "20").split(",")]
FIXED_GEOM = os.environ.get("GEOM", "fixed") == "fixed"
FIX = os.environ.get("FIX", "k3")
CHI2_6_997 = 20.06  # chi2_6 quantile at 0.997 (3 sigma in 6 dof)

def scene(rng, n):
    obj = chessboard(9, 6, 0.025)
    poses = random_poses(rng, n, obj)
    X = [np.linalg.inv(T_CW) @ T for T in poses]
    clean = observe(rng, obj, poses, noise_px=0.0)
    return clean[0], clean[1], X

def values(r, known, covariance=None):
    """(error, std) per name, and the extrinsic's squared Mahalanobis distance."""
    covariance = r.covariance if covariance is None else covariance
    std = np.sqrt(np.diag(covariance))
    index = {n: r.parameter_names.index(n) for n in r.parameter_names}
    v = dict(zip(("fx", "fy", "cx", "cy"), r.intrinsics.as_array()))
    v.update(r.distortion.as_dict())
    out = {n: (v[n] - TRUTH[n], std[index[n]]) for n in TRUTH}
    if known:
        T = r.T_camera_world
        e = np.r_[Rotation.from_matrix(T[:3, :3] @ T_CW[:3, :3].T).as_rotvec(), T[:3, 3] - T_CW[:3, 3]]
        names = [f"T_camera_world.{c}" for c in PN]
        rows = [index[n] for n in names]
        for n, ei in zip(names, e):
            out[n] = (ei, std[index[n]])
        out["maha2"] = (float(e @ np.linalg.solve(covariance[np.ix_(rows, rows)], e)), 1.0)
    return out

def trial(args):
    level, n_views, seed = args
    st, sr = level[0] * 1e-3, math.radians(level[1])
    rng = np.random.default_rng(seed)
    geom_rng = np.random.default_rng(1234 if FIXED_GEOM else seed + 10**6)
    O, I0, X = scene(geom_rng, n_views)
    I = [uv + rng.normal(0, 0.3, uv.shape) for uv in I0]
    Xn = perturb_poses(X, st, level[1], rng)  # the tracker's error, as the accuracy bench makes it
    res = {}
    modes = {"exact": dict(), "auto": dict(pose_sigma_m="auto", pose_sigma_rad="auto")}
    if st > 0:
        modes["fixed"] = dict(pose_sigma_m=st, pose_sigma_rad=sr)
    for m, kw in modes.items():
        t0 = time.perf_counter()
        r = calibrate_known_poses(O, I, Xn, IMAGE_SIZE, fix=FIX, **kw)
        res[m] = values(r, True)
        res[m]["time"] = (time.perf_counter() - t0, 0)
        if m == "auto":
            res[m]["sig_m"] = (r.pose_sigma_m, 0); res[m]["sig_rad"] = (r.pose_sigma_rad, 0)
            res[m]["vce_it"] = (r.variance_components["iterations"], 0)
            res[m]["inflation"] = (r.variance_components.get("std_inflation", 1.0), 0)
            # the same solve, the estimated sigmas plugged in as if exact
            p = r.problem
            plugin = estimate_uncertainty(p.bundle, p.solution, p.pixel_noise_px).covariance
            res["plugin"] = values(r, True, plugin)
            res["plugin"]["time"] = res[m]["time"]
    t0 = time.perf_counter()
    r = calibrate_planar(O, I, IMAGE_SIZE, fix=FIX)
    res["planar"] = values(r, False)
    res["planar"]["time"] = (time.perf_counter() - t0, 0)
    return res

def coverage(out, m):
    z = np.array([[abs(o[m][n][0] / o[m][n][1]) for n in NAMES] for o in out])
    maha = np.array([o[m]["maha2"][0] for o in out])
    return np.mean(z < 1, axis=0), np.mean(z < 3, axis=0), float(np.mean(maha < CHI2_6_997))

if __name__ == "__main__":
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    levels = LEVELS if len(sys.argv) <= 2 else [LEVELS[int(i)] for i in sys.argv[2].split(",")]
    summary = []
    with Pool(2) as pool:
        for n_views in VIEW_COUNTS:
            for level in levels:
                t0 = time.perf_counter()
                out = pool.map(trial, [(level, n_views, 1000 * k + 7) for k in range(trials)])
                print(f"\n=== pose noise {level[0]} mm / {level[1]} deg, {trials} trials, {n_views} views, geom {'fixed' if FIXED_GEOM else 'random'} ({time.perf_counter()-t0:.0f} s)")
                rms_planar = math.sqrt(np.mean([o["planar"]["fx"][0] ** 2 for o in out]))
                for m in ("exact", "fixed", "plugin", "auto"):
                    if m not in out[0]:
                        continue
                    fr1, fr3, chi2 = coverage(out, m)
                    rms_fx = math.sqrt(np.mean([o[m]["fx"][0] ** 2 for o in out]))
                    mean_std_fx = np.mean([o[m]["fx"][1] for o in out])
                    tm = np.median([o[m]["time"][0] for o in out]) * 1000
                    print(f"{m:6s} 1σ " + " ".join(f"{f:.2f}" for f in fr1) + f" | min {min(fr1):.3f} max {max(fr1):.3f}")
                    print(f"{'':6s} 3σ " + " ".join(f"{f:.3f}" for f in fr3) + f" | min {min(fr3):.3f}  chi2_6(99.7%) frac {chi2:.3f}")
                    print(f"{'':6s} RMS fx err {rms_fx:.3f} (mean std {mean_std_fx:.3f}) gain over planar {rms_planar / rms_fx:.2f}  median time {tm:.0f} ms")
                    if m in ("plugin", "auto"):
                        summary.append((n_views, level, m, fr1, fr3, chi2))
                    if m == "auto":
                        sm = np.array([o[m]["sig_m"][0] for o in out]) * 1e3
                        sr = np.degrees([o[m]["sig_rad"][0] for o in out])
                        it = np.array([o[m]["vce_it"][0] for o in out])
                        infl = np.array([o[m]["inflation"][0] for o in out])
                        print(f"{'':6s} est σ_t mm median {np.median(sm):.3f} [{np.percentile(sm,5):.3f},{np.percentile(sm,95):.3f}]  σ_r deg median {np.median(sr):.4f} [{np.percentile(sr,5):.4f},{np.percentile(sr,95):.4f}]  VCE it median {np.median(it):.0f} max {it.max()}")
                        print(f"{'':6s} std inflation over plug-in (largest per trial): median {np.median(infl):.3f}, 95th pct {np.percentile(infl, 95):.3f}")
                z = np.array([[abs(o["planar"][n][0] / o["planar"][n][1]) for n in TRUTH] for o in out])
                print(f"planar 1σ " + " ".join(f"{f:.2f}" for f in np.mean(z < 1, 0)) + f"  RMS fx {rms_planar:.3f} median time {np.median([o['planar']['time'][0] for o in out])*1000:.0f} ms")
    print("names:", NAMES)
    print(f"\n| views | pose noise | covariance | 1σ mean [min, max] | 3σ mean (min) | chi2_6 99.7 % |")
    print("|---|---|---|---|---|---|")
    for n_views, level, m, fr1, fr3, chi2 in summary:
        print(f"| {n_views} | {level[0]} mm / {level[1]}° | {'plug-in' if m == 'plugin' else 'integrated'} | "
              f"{fr1.mean():.3f} [{fr1.min():.3f}, {fr1.max():.3f}] | {fr3.mean():.4f} ({fr3.min():.3f}) | {chi2:.3f} |")
