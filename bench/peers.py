"""The reference tools the benchmarks compare against: OpenCV and mrcal.

OpenCV runs in this process (``cv2.calibrateCamera``). mrcal 2.2 comes from
Debian and runs with Debian's ``/usr/bin/python3``: :func:`ensure_mrcal` installs
it if missing (root and apt only), :func:`mrcal_calibrate` writes mrgingham's
corners cache and runs ``mrcal-calibrate-cameras`` on it, then reads the result
back through ``mrcal.cameramodel`` in a ``/usr/bin/python3`` subprocess.

Conventions: OpenCV's RMS is per 2-D point, mrcal's per measured coordinate
(smaller by sqrt(2)); everything returned here is converted to *per 2-D point*.
Both use (0, 0) at the centre of the top-left pixel, as camcal_ros does.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

MRCAL_PYTHON = "/usr/bin/python3"
MRCAL_TOOL = "mrcal-calibrate-cameras"
PLUMB_BOB_NAMES = ("k1", "k2", "p1", "p2", "k3")


@dataclass
class PeerResult:
    """One calibration by a reference tool. ``params`` has fx fy cx cy k1 k2 p1 p2 k3."""

    tool: str
    params: dict
    rms_px: float  # per 2-D point
    solve_s: float
    std: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- OpenCV


def opencv_calibrate(object_points, image_points, image_size, fix_k3=True, with_std=False) -> PeerResult:
    """``cv2.calibrateCamera`` with default termination criteria and zero skew.

    Parameters
    ----------
    object_points : list of (N, 3) target-frame points, metres
    image_points : list of (N, 2) pixels
    image_size : (width, height)
    fix_k3 : bool
        ``CALIB_FIX_K3`` (plumb_bob with k3 = 0) when True, else the 5-term model.
    with_std : bool
        Use ``calibrateCameraExtended`` and return OpenCV's own parameter std.
    """
    obj = [np.ascontiguousarray(o, dtype=np.float32).reshape(-1, 1, 3) for o in object_points]
    img = [np.ascontiguousarray(u, dtype=np.float32).reshape(-1, 1, 2) for u in image_points]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    t0 = time.perf_counter()
    if with_std:
        rms, K, d, _, _, std_intr, _, _ = cv2.calibrateCameraExtended(obj, img, tuple(image_size), None, None, flags=flags)
    else:
        rms, K, d, _, _ = cv2.calibrateCamera(obj, img, tuple(image_size), None, None, flags=flags)
    solve_s = time.perf_counter() - t0
    d = np.asarray(d, dtype=float).ravel()
    params = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    params.update({name: float(d[i]) for i, name in enumerate(PLUMB_BOB_NAMES)})
    std = {}
    if with_std:
        s = np.asarray(std_intr, dtype=float).ravel()
        std = {name: float(s[i]) for i, name in enumerate(("fx", "fy", "cx", "cy") + PLUMB_BOB_NAMES)}
    return PeerResult("opencv", {k: float(v) for k, v in params.items()}, float(rms), solve_s, std)


# --------------------------------------------------------------------------- mrcal


def mrcal_available() -> bool:
    return shutil.which(MRCAL_TOOL) is not None and Path(MRCAL_PYTHON).exists() and subprocess.run(
        [MRCAL_PYTHON, "-c", "import mrcal"], capture_output=True).returncode == 0


def ensure_mrcal(allow_install: bool) -> tuple[bool, str]:
    """mrcal usable? Installs Debian's ``mrcal python3-mrcal`` when allowed and possible.

    Returns ``(available, note)``; the note says what happened, for the report.
    """
    if mrcal_available():
        return True, f"mrcal {mrcal_version()} (Debian package)"
    if not allow_install:
        return False, "mrcal is not installed and installing was not allowed (smoke run or --no-install)"
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        return False, "mrcal is not installed and this is not a root Debian system: " \
                      "`apt-get install -y --no-install-recommends mrcal python3-mrcal` to include it"
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    lists = Path("/var/lib/apt/lists")
    if not any(lists.glob("*_Packages*")):
        subprocess.run(["apt-get", "update", "-qq"], env=env, capture_output=True, timeout=600)
    proc = subprocess.run(["apt-get", "install", "-y", "--no-install-recommends", "mrcal", "python3-mrcal"],
                          env=env, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0 or not mrcal_available():
        return False, f"installing mrcal failed: {proc.stderr.strip()[-300:]}"
    return True, f"mrcal {mrcal_version()} (installed by the bench from Debian)"


def mrcal_version() -> str:
    proc = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "python3-mrcal"], capture_output=True, text=True)
    return proc.stdout.strip() or "unknown"


def write_corners_vnl(path: Path, image_names: list[str], image_points: list[np.ndarray]) -> None:
    """mrgingham's corners cache: ``filename x y level``, one row per corner, board row-major.

    ``image_points`` per image are (cols*rows, 2) in OpenCV's row-major corner order,
    which is mrcal's order with ``--object-width-n cols``. Level 0 = full resolution
    (weight 1). An image with no detection gets the single row ``filename - - -``.
    """
    lines = ["# filename x y level"]
    for name, uv in zip(image_names, image_points):
        if uv is None:
            lines.append(f"{name} - - -")
            continue
        lines.extend(f"{name} {x:.6f} {y:.6f} 0" for x, y in np.asarray(uv, dtype=float).reshape(-1, 2))
    path.write_text("\n".join(lines) + "\n", encoding="ascii")


_READ_MODEL = r"""
import json, sys
import numpy as np
import mrcal
m = mrcal.cameramodel(sys.argv[1])
lensmodel, intr = m.intrinsics()
oi = m.optimization_inputs()
r = mrcal.residuals_chessboard(oi).reshape(-1, 2)
obs = oi["observations_board"].reshape(-1, 3)
inlier = obs[:, 2] > 0  # mrcal marks outliers with weight <= 0
warp = oi.get("calobject_warp")
print(json.dumps({
    "lensmodel": lensmodel,
    "intrinsics": [float(v) for v in intr],
    "rms_per_coordinate_px": float(np.sqrt(np.mean(r[inlier] ** 2))),
    "rms_per_point_px": float(np.sqrt(np.mean(np.sum(r[inlier] ** 2, axis=1)))),
    "n_points": int(len(obs)),
    "n_outliers": int((~inlier).sum()),
    "calobject_warp": None if warp is None else [float(v) for v in np.ravel(warp)],
}))
"""


def mrcal_calibrate(work_dir: Path, image_names, image_points, image_size, board_cols, board_rows, square_size_m,
                    focal_px, lensmodel="LENSMODEL_OPENCV5", warp=True, outlier_rejection=True,
                    regularization=True, glob="*") -> PeerResult:
    """Run ``mrcal-calibrate-cameras`` on the given corners; the images need not exist.

    Parameters mirror the CLI: ``warp=False`` adds ``--skip-calobject-warp-solve``,
    ``outlier_rejection=False`` ``--skip-outlier-rejection``, ``regularization=False``
    ``--skip-regularization``. ``solve_s`` is the wall time of the CLI process
    (solve, outlier rejection, uncertainty, writing), not of the optimiser alone.
    """
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    corners = work_dir / "corners.vnl"
    write_corners_vnl(corners, list(image_names), list(image_points))
    out = work_dir / "out"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir()
    cmd = [MRCAL_TOOL, "--corners-cache", str(corners), "--lensmodel", lensmodel, "--focal", f"{focal_px:.3f}",
           "--object-spacing", repr(float(square_size_m)), "--object-width-n", str(board_cols),
           "--object-height-n", str(board_rows), "--imagersize", str(image_size[0]), str(image_size[1]),
           "--outdir", str(out)]
    if not warp:
        cmd.append("--skip-calobject-warp-solve")
    if not outlier_rejection:
        cmd.append("--skip-outlier-rejection")
    if not regularization:
        cmd.append("--skip-regularization")
    cmd.append(glob)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=work_dir, timeout=600)
    solve_s = time.perf_counter() - t0
    models = sorted(out.glob("*.cameramodel"))
    if proc.returncode != 0 or not models:
        raise RuntimeError(f"mrcal-calibrate-cameras failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    read = subprocess.run([MRCAL_PYTHON, "-c", _READ_MODEL, str(models[0])], capture_output=True, text=True, timeout=120)
    if read.returncode != 0:
        raise RuntimeError(f"reading the mrcal model failed: {read.stderr.strip()[-400:]}")
    info = json.loads(read.stdout)
    intr = info["intrinsics"]
    params = dict(zip(("fx", "fy", "cx", "cy"), intr[:4]))
    dist = list(intr[4:]) + [0.0] * (5 - len(intr[4:]))
    params.update(dict(zip(PLUMB_BOB_NAMES, dist[:5])))
    flags = " ".join(c for c in cmd if c.startswith("--skip"))
    return PeerResult("mrcal", params, info["rms_per_point_px"], solve_s,
                      extra={**info, "command": " ".join(cmd[:1] + [c for c in cmd[1:] if c != str(out)]), "flags": flags})
