"""Monte-Carlo honesty of known-pose calibration under tracked-pose noise.

For each pose-noise level (0, 0.2 mm/0.02 deg, 0.5/0.05, 1/0.1, 2/0.2) and each way of
treating the poses (``exact``, ``fixed`` sigma = truth, ``auto`` = variance components
estimated from the data), prints the fraction of trials whose truth lies within the
reported 1 sigma / 3 sigma per parameter, the 6-dof chi-square coverage of the extrinsic,
the RMS fx error and its gain over planar calibration of the same views.

Run from the repository root (2 worker processes):
    GEOM=fixed|random NV=20 .venv/bin/python bench/pose_noise_montecarlo.py 200 [LEVELS]
"""
import sys, time, math, json, os
from pathlib import Path
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
import numpy as np
from multiprocessing import Pool
from calibration_scenes import IMAGE_SIZE, chessboard, observe, random_poses
from scipy.spatial.transform import Rotation
from camcal_ros.core import calibrate_known_poses, calibrate_planar, make_transform
from camcal_ros.core.transforms import rodrigues_to_matrix

TRUTH = dict(fx=800.0, fy=795.0, cx=330.0, cy=245.0, k1=-0.25, k2=0.09)
T_CW = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [0.1, -0.05, 0.3])
PN = ["rx", "ry", "rz", "tx", "ty", "tz"]
NAMES = list(TRUTH) + [f"T_camera_world.{c}" for c in PN]
LEVELS = [(0.0, 0.0), (0.2, 0.02), (0.5, 0.05), (1.0, 0.1), (2.0, 0.2)]  # mm, deg
N_VIEWS = int(os.environ.get("NV", 20))
FIXED_GEOM = os.environ.get("GEOM", "fixed") == "fixed"
FIX = os.environ.get("FIX", "k3")

def scene(rng, n):
    obj = chessboard(9, 6, 0.025)
    poses = random_poses(rng, n, obj)
    X = [np.linalg.inv(T_CW) @ T for T in poses]
    clean = observe(rng, obj, poses, noise_px=0.0)
    return clean[0], clean[1], X

def values(r, known):
    v = dict(zip(("fx", "fy", "cx", "cy"), r.intrinsics.as_array()))
    v.update(r.distortion.as_dict())
    out = {n: (v[n] - TRUTH[n], r.std[n]) for n in TRUTH}
    if known:
        T = r.T_camera_world
        e = np.r_[Rotation.from_matrix(T[:3, :3] @ T_CW[:3, :3].T).as_rotvec(), T[:3, 3] - T_CW[:3, 3]]
        names = [f"T_camera_world.{c}" for c in PN]
        cov = r.covariance[np.ix_([r.parameter_names.index(n) for n in names], [r.parameter_names.index(n) for n in names])]
        for n, ei in zip(names, e):
            out[n] = (ei, r.std[n])
        out["maha2"] = (float(e @ np.linalg.solve(cov, e)), 1.0)
    return out

def trial(args):
    level, seed = args
    st, sr = level[0] * 1e-3, math.radians(level[1])
    rng = np.random.default_rng(seed)
    geom_rng = np.random.default_rng(1234 if FIXED_GEOM else seed + 10**6)
    O, I0, X = scene(geom_rng, N_VIEWS)
    I = [uv + rng.normal(0, 0.3, uv.shape) for uv in I0]
    Xn = []
    for T in X:
        T = T.copy()
        T[:3, :3] = T[:3, :3] @ rodrigues_to_matrix(rng.normal(0, sr, 3))
        T[:3, 3] += rng.normal(0, st, 3)
        Xn.append(T)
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
    t0 = time.perf_counter()
    r = calibrate_planar(O, I, IMAGE_SIZE, fix=FIX)
    res["planar"] = values(r, False)
    res["planar"]["time"] = (time.perf_counter() - t0, 0)
    return res

if __name__ == "__main__":
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    levels = LEVELS if len(sys.argv) <= 2 else [LEVELS[int(i)] for i in sys.argv[2].split(",")]
    summary = {}
    with Pool(2) as pool:
        for level in levels:
            t0 = time.perf_counter()
            out = pool.map(trial, [(level, 1000 * k + 7) for k in range(trials)])
            print(f"\n=== pose noise {level[0]} mm / {level[1]} deg, {trials} trials, {N_VIEWS} views, geom {'fixed' if FIXED_GEOM else 'random'} ({time.perf_counter()-t0:.0f} s)")
            rms_planar = math.sqrt(np.mean([o["planar"]["fx"][0] ** 2 for o in out]))
            for m in ("exact", "fixed", "auto"):
                if m not in out[0]:
                    continue
                line = f"{m:6s}"
                fr1, fr3 = [], []
                for n in NAMES:
                    z = np.array([abs(o[m][n][0] / o[m][n][1]) for o in out])
                    fr1.append(np.mean(z < 1)); fr3.append(np.mean(z < 3))
                maha = np.array([o[m]["maha2"][0] for o in out])
                rms_fx = math.sqrt(np.mean([o[m]["fx"][0] ** 2 for o in out]))
                mean_std_fx = np.mean([o[m]["fx"][1] for o in out])
                tm = np.median([o[m]["time"][0] for o in out]) * 1000
                print(f"{m:6s} 1σ " + " ".join(f"{f:.2f}" for f in fr1) + f" | min {min(fr1):.2f} max {max(fr1):.2f}")
                print(f"{'':6s} 3σ " + " ".join(f"{f:.2f}" for f in fr3) + f" | min {min(fr3):.2f}  chi2_6(99.7%) frac {np.mean(maha < 20.06):.3f}")
                print(f"{'':6s} RMS fx err {rms_fx:.3f} (mean std {mean_std_fx:.3f}) gain over planar {rms_planar / rms_fx:.2f}  median time {tm:.0f} ms")
                if m == "auto":
                    sm = np.array([o[m]["sig_m"][0] for o in out]) * 1e3
                    sr = np.degrees([o[m]["sig_rad"][0] for o in out])
                    it = np.array([o[m]["vce_it"][0] for o in out])
                    print(f"{'':6s} est σ_t mm median {np.median(sm):.3f} [{np.percentile(sm,5):.3f},{np.percentile(sm,95):.3f}]  σ_r deg median {np.median(sr):.4f} [{np.percentile(sr,5):.4f},{np.percentile(sr,95):.4f}]  VCE it median {np.median(it):.0f} max {it.max()}")
            z = np.array([[abs(o["planar"][n][0] / o["planar"][n][1]) for n in TRUTH] for o in out])
            print(f"planar 1σ " + " ".join(f"{f:.2f}" for f in np.mean(z < 1, 0)) + f"  RMS fx {rms_planar:.3f} median time {np.median([o['planar']['time'][0] for o in out])*1000:.0f} ms")
    print("names:", NAMES)
