"""camcal_ros's calibration, called the way the benchmarks compare it.

One place that knows the library's calling convention, so a benchmark reads the
same ``params`` / ``std`` dicts from camcal_ros, OpenCV and mrcal.

The solve is what is compared: the cross-validated std, model check and
projection-uncertainty grid that every library result also carries
(``cross_validate=True``, 5-10x a solve on the real sets) are off here unless a
benchmark asks for them; ``bench/honest_sigma.py`` measures them.

Model used everywhere in the benchmarks unless a table says otherwise:
``plumb_bob`` with ``k3`` fixed at 0 and zero skew (OpenCV's ``CALIB_FIX_K3``;
mrcal's ``LENSMODEL_OPENCV4``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .common import optional_import

FIX_K3 = ("skew", "k3")
FIX_NONE = ("skew",)
PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass
class OurResult:
    params: dict
    std: dict
    rms_px: float
    solve_s: float
    success: bool
    raw: object = field(default=None, repr=False)


def available() -> tuple[bool, str]:
    mod, reason = optional_import("camcal_ros.core.calibrate")
    if mod is None:
        return False, reason
    missing = [n for n in ("calibrate_planar", "calibrate_known_poses") if not hasattr(mod, n)]
    if missing:
        return False, f"camcal_ros.core.calibrate lacks {missing}"
    return True, ""


def _unpack(result, solve_s: float) -> OurResult:
    intr = result.intrinsics
    params = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy}
    params.update(dict(zip(result.distortion.names, result.distortion.coefficients)))
    std = {k: float(v) for k, v in dict(result.std).items()}
    return OurResult({k: float(v) for k, v in params.items()}, std, float(result.rms_px), solve_s,
                     bool(getattr(result, "success", True)), result)


def calibrate_planar(object_points, image_points, image_size, fix=FIX_K3, **kwargs) -> OurResult:
    """``camcal_ros.core.calibrate.calibrate_planar`` (initialisation included in the time)."""
    from camcal_ros.core.calibrate import calibrate_planar as _calibrate

    obj = [np.asarray(o, dtype=float) for o in object_points]
    img = [np.asarray(u, dtype=float).reshape(-1, 2) for u in image_points]
    kwargs.setdefault("cross_validate", False)
    t0 = time.perf_counter()
    result = _calibrate(obj, img, tuple(image_size), model="plumb_bob", fix=tuple(fix), **kwargs)
    return _unpack(result, time.perf_counter() - t0)


def calibrate_known_poses(object_points, image_points, T_world_tracked, image_size, fix=FIX_K3, **kwargs) -> OurResult:
    """``camcal_ros.core.calibrate.calibrate_known_poses``: static camera, tracked target."""
    from camcal_ros.core.calibrate import calibrate_known_poses as _calibrate

    obj = [np.asarray(o, dtype=float) for o in object_points]
    img = [np.asarray(u, dtype=float).reshape(-1, 2) for u in image_points]
    poses = [np.asarray(T, dtype=float) for T in T_world_tracked]
    kwargs.setdefault("cross_validate", False)
    t0 = time.perf_counter()
    result = _calibrate(obj, img, poses, tuple(image_size), model="plumb_bob", fix=tuple(fix), **kwargs)
    return _unpack(result, time.perf_counter() - t0)
