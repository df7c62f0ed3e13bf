"""Drift check: false alarms on unchanged cameras, power against drift size, views needed.

Monte-Carlo over synthetic calibrations with ground truth (the webcam of
``test/calibration_scenes.py``, 9x6 board, 0.3 px noise per coordinate, OpenCV's
projection). Every trial draws a new calibration (30 views; its own error is
part of what the check must tolerate) and new views to check (15 unless
stated), so the rates are over what a deployed camera meets. The reference of
every rate is the false-alarm level the check states (``alpha``) or, for power,
the drift size in units of the combined standard deviation the check reports
(``median sigma`` column), measured in the same run.

Drifts: the camera displaced by d mm in a random direction, turned by an angle
about a random axis through its centre, or its focal length scaled (fx and fy
together). "Named" counts checks whose message names the right group (as the
change, or as the largest suspect when only the residual test fires).

Run: ``python -m bench.drift_power [--smoke | --quick]`` (stores the record, prints the
section); ``python -m bench.run_all --only drift_power`` also re-renders BENCHMARKS.md.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import math  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from calibration_scenes import IMAGE_SIZE, K_TRUE, chessboard, observe, random_poses  # noqa: E402

from camcal_ros.core import calibrate_known_poses, calibrate_planar, invert_transform, make_transform  # noqa: E402
from camcal_ros.core.drift_check import DeployedCalibration, Verdict, check_drift  # noqa: E402
from camcal_ros.core.transforms import rodrigues_to_matrix  # noqa: E402

from .common import BenchConfig, Result  # noqa: E402

NAME = "drift_power"
TITLE = "Drift check: false alarms, power against drift size, views needed (synthetic)"
OBJ = chessboard()
T_CAMERA_WORLD = make_transform(rodrigues_to_matrix([0.05, -0.1, 0.02]), [0.1, 0.0, 0.5])
NOISE_PX = 0.3
ALPHAS = (0.01, 0.05)
SHIFTS_MM = (0.5, 1.0, 2.0, 5.0, 10.0)
TURNS_DEG = (0.05, 0.1, 0.2, 0.5, 1.0)
FOCAL_PCT = (0.05, 0.1, 0.2, 0.3, 0.5, 1.0)
VIEW_COUNTS = (2, 3, 4, 6, 8, 12, 20)


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _views(rng, n, K=K_TRUE, T_camera_world=T_CAMERA_WORLD):
    poses = random_poses(rng, n, OBJ, K=K)
    o, i = observe(rng, OBJ, poses, K=K, noise_px=NOISE_PX)
    return o, i, [invert_transform(T_camera_world) @ T for T in poses]


def _drifted(rng, kind: str, size: float):
    """(K, T_camera_world) of the camera after a drift of ``size``."""
    K, T = K_TRUE.copy(), T_CAMERA_WORLD
    if kind == "shift":
        c = -T[:3, :3].T @ T[:3, 3] + 1e-3 * size * _unit(rng)  # centre in the world, moved
        T = make_transform(T[:3, :3], -T[:3, :3] @ c)
    elif kind == "turn":
        dR = rodrigues_to_matrix(math.radians(size) * _unit(rng))
        T = make_transform(dR @ T[:3, :3], dR @ T[:3, 3])  # about the camera centre
    elif kind == "focal":
        K[:2, :2] *= 1.0 + size / 100.0
    return K, T


GROUP = {"shift": ("position", "moved"), "turn": ("orientation", "turned"), "focal": ("focal", "focal")}


def _calibration(rng, mode: str, n=30) -> DeployedCalibration:
    o, i, T = _views(rng, n)
    if mode == "planar":
        return DeployedCalibration.from_result(calibrate_planar(o, i, IMAGE_SIZE))
    return DeployedCalibration.from_result(calibrate_known_poses(o, i, T, IMAGE_SIZE))


def _check(deployed, rng, n_check, mode, kind="", size=0.0, min_views=1):
    K, T = _drifted(rng, kind, size) if kind else (K_TRUE, T_CAMERA_WORLD)
    o, i, Twt = _views(rng, n_check, K, T)
    return check_drift(deployed, o, i, None if mode == "planar" else Twt, alpha=ALPHAS[0], min_views=min_views)


def _drift_at(result, alpha: float) -> bool:
    """Verdict at another level: Holm's decisions are monotone in alpha."""
    return result.verdict is not Verdict.CANNOT_TELL and any(t.p_adjusted <= alpha for t in result.tests)


def _rate(k: int, n: int) -> str:
    """``k/n = rate [95 % Clopper-Pearson interval]``."""
    lo = stats.beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
    hi = stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
    return f"{k}/{n} = {k / n:.3f} [{lo:.3f}, {hi:.3f}]"


def _named(result, kind: str) -> bool:
    group, word = GROUP[kind]
    return result.verdict is Verdict.DRIFT and (group in result.drifted or group.replace("_", " ") in result.message)


def run(config: BenchConfig) -> dict:
    res = Result(NAME, TITLE, config)
    n_null = config.pick(10, 60, 500)
    n_power = config.pick(5, 20, 60)
    rng = np.random.default_rng(config.seed + 15)
    res.note(
        f"Scene: 640x480 webcam (fx 800, plumb_bob), 9x6 board of 30 mm squares at 0.4-1.2 m, {NOISE_PX} px noise; "
        "calibration from 30 views, check on 15 new views (unless stated). Camera 0.5 m from the world origin."
    )
    res.note(
        "False-alarm level: Holm over the family (residual test + up to 5 parameter groups); a rate is "
        "k/n with its 95 % Clopper-Pearson interval, to be compared with the stated alpha."
    )

    # ---------------------------------------------------------------- false alarms
    null_rows, data_null = [], {}
    for mode in ("known_poses", "planar"):
        results = []
        for _ in range(n_null):
            deployed = _calibration(rng, mode)
            results.append(_check(deployed, rng, 15, mode))
        row = [mode, n_null]
        for alpha in ALPHAS:
            k = sum(_drift_at(r, alpha) for r in results)
            row.append(_rate(k, n_null))
        p = np.array([r.test("residuals").p_value for r in results])
        row.append(f"{p.mean():.3f}")
        row.append(f"{stats.kstest(p, 'uniform').pvalue:.2f}")
        null_rows.append(row)
        data_null[mode] = {a: sum(_drift_at(r, a) for r in results) / n_null for a in ALPHAS}
    res.table(
        "False alarms on unchanged cameras (new calibration and new views per trial)",
        ["mode", "trials", "drift at alpha 0.01", "drift at alpha 0.05", "mean p (residuals)", "KS p (uniform)"],
        null_rows,
        note="An unbiased check alarms at about alpha; Holm is conservative when the tests are correlated. "
        "The residual test's p-values should be uniform (mean 0.5; KS p-value not small).",
    )
    for mode, rates in data_null.items():
        res.goal(
            f"false alarms at alpha 0.01 ({mode})",
            "<= 0.01 within the binomial interval",
            f"{rates[0.01]:.3f}",
            rates[0.01] <= 0.01 + 2 * math.sqrt(0.01 * 0.99 / n_null),
        )

    # ---------------------------------------------------------------- power
    power_rows = []
    known = [_calibration(rng, "known_poses") for _ in range(n_power)]
    planar = [_calibration(rng, "planar") for _ in range(n_power)]
    data_power: dict[str, dict] = {}
    for mode, deployed_list, kinds in (
        ("known_poses", known, (("shift", SHIFTS_MM, "mm"), ("turn", TURNS_DEG, "deg"), ("focal", FOCAL_PCT, "%"))),
        ("planar", planar, (("focal", FOCAL_PCT + (2.0,), "%"),)),
    ):
        for kind, sizes, unit in kinds:
            for size in sizes:
                results = [_check(d, rng, 15, mode, kind, size) for d in deployed_list]
                caught = sum(r.verdict is Verdict.DRIFT for r in results)
                named = sum(_named(r, kind) for r in results)
                group = GROUP[kind][0]
                sig = [r.test(group).sigma for r in results if r.test(group) is not None]
                std = [max(r.test(group).std) for r in results if r.test(group) is not None]
                power_rows.append(
                    [
                        mode,
                        kind,
                        f"{size:g} {unit}",
                        _rate(caught, len(results)),
                        f"{named / len(results):.2f}",
                        f"{np.median(sig):.1f}" if sig else "-",
                        f"{np.median(std):.3g} {unit}" if std else "-",
                    ]
                )
                data_power.setdefault(mode, {})[f"{kind} {size:g}"] = caught / len(results)
    res.table(
        "Power: drift detected (alpha 0.01) against drift size",
        ["mode", "drift", "size", "detected", "named", "median sigma of the group", "median std of the group"],
        power_rows,
        note="'std of the group': the largest per-axis standard deviation of the change under no drift "
        "(deployed and new uncertainty combined). A turn about an axis in the image plane moves pixels as a "
        "principal-point shift would, so the groups share it and the residual test is what catches small turns.",
    )
    res.goal(
        "2 mm camera move caught (known poses, 15 views)",
        ">= 0.95",
        f"{data_power['known_poses']['shift 2']:.2f}",
        data_power["known_poses"]["shift 2"] >= 0.95,
    )
    res.goal(
        "0.3 % focal change caught (known poses, 15 views)",
        ">= 0.95",
        f"{data_power['known_poses']['focal 0.3']:.2f}",
        data_power["known_poses"]["focal 0.3"] >= 0.95,
    )

    # ---------------------------------------------------------------- views needed
    view_rows = []
    n_views_trials = config.pick(5, 30, 150)
    for mode in ("known_poses", "planar"):
        for n_check in VIEW_COUNTS:
            calibrations = [_calibration(rng, mode) for _ in range(n_views_trials)]
            null = [_check(d, rng, n_check, mode) for d in calibrations]
            if mode == "known_poses":
                shift = [_check(d, rng, n_check, mode, "shift", 2.0) for d in calibrations]
                focal = [_check(d, rng, n_check, mode, "focal", 0.3) for d in calibrations]
                caught_rates = [
                    f"{sum(r.verdict is Verdict.DRIFT for r in rs) / n_views_trials:.2f}" for rs in (shift, focal)
                ]
            else:
                # planar views pin the focal length to ~0.4 %: a 2 % refocus is the planar reference drift
                focal = [_check(d, rng, n_check, mode, "focal", 2.0) for d in calibrations]
                caught_rates = ["-", f"{sum(r.verdict is Verdict.DRIFT for r in focal) / n_views_trials:.2f} (2 %)"]
            view_rows.append(
                [
                    mode,
                    n_check,
                    _rate(sum(_drift_at(r, 0.01) for r in null), n_views_trials),
                    _rate(sum(_drift_at(r, 0.05) for r in null), n_views_trials),
                    f"{sum(len(r.tests) == 1 for r in null) / n_views_trials:.2f}",
                    *caught_rates,
                ]
            )
    res.table(
        "Views the check needs (min_views forced to 1)",
        [
            "mode",
            "new views",
            "false alarms at 0.01",
            "false alarms at 0.05",
            "groups not re-estimated",
            "2 mm move caught",
            "0.3 % focal caught",
        ],
        view_rows,
        note="Each row: new calibrations and new views. 'groups not re-estimated': the new views alone did not "
        "determine the parameters (only the residual test ran; the verdict is then drift or cannot tell). "
        "camcal's default min_views (drift_check.DEFAULT_MIN_VIEWS) is 4.",
    )
    res.data.update({"false_alarms": data_null, "power": data_power})
    return res.finish()


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.drift_power [--smoke | --quick]`` (see :func:`bench.run_all.run_standalone`)."""
    from .run_all import run_standalone

    return run_standalone(NAME, argv)


if __name__ == "__main__":
    sys.exit(main())
