"""What machine and software a benchmark run measured: recorded with every run.

Includes the BLAS thread setting actually in force (threadpoolctl when it is
installed; otherwise the OpenBLAS library loaded by numpy is asked directly
through ctypes, and the environment variables are recorded as well).
"""

from __future__ import annotations

import ctypes
import os
import platform
import subprocess
import sys
from pathlib import Path

from .common import REPO_ROOT

THREAD_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _memory_gb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass
    return None


def _version(distribution: str) -> str | None:
    """Installed version of a distribution, without importing it."""
    from importlib import metadata

    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def _openblas_threads_ctypes() -> list[dict]:
    """Ask every OpenBLAS loaded in this process for its thread count (Linux only)."""
    found = []
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return found
    paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and line.split()[-1].startswith("/")})
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix, suffix in (("", ""), ("scipy_", "64_"), ("scipy_", ""), ("", "64_")):
            fn = getattr(lib, f"{prefix}openblas_get_num_threads{suffix}", None)
            if fn is None:
                continue
            fn.restype = ctypes.c_int
            entry = {"library": path, "num_threads": int(fn())}
            cfg = getattr(lib, f"{prefix}openblas_get_config{suffix}", None)
            if cfg is not None:
                cfg.restype = ctypes.c_char_p
                entry["config"] = cfg().decode(errors="replace")
            found.append(entry)
            break
    return found


def blas_info() -> dict:
    """BLAS libraries and thread counts in force in this process."""
    import numpy  # noqa: F401  (load numpy's BLAS before asking)
    import scipy.linalg  # noqa: F401
    info: dict = {"env": {k: os.environ.get(k) for k in THREAD_ENV_VARS}}
    try:
        from threadpoolctl import threadpool_info

        info["source"] = "threadpoolctl"
        info["pools"] = [{k: p.get(k) for k in ("user_api", "internal_api", "num_threads", "version", "filepath")}
                         for p in threadpool_info()]
    except ImportError:
        info["source"] = "ctypes (threadpoolctl not installed)"
        info["pools"] = [{"internal_api": "openblas", **e} for e in _openblas_threads_ctypes()]
    return info


def git_commit() -> str | None:
    """The commit the benchmarked tree is based on (read-only git call); '+dirty' when modified."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=REPO_ROOT, capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_ROOT,
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def collect(mrcal_note: str | None = None) -> dict:
    """Everything the report prints under "Machine and software"."""
    import cv2
    import numpy
    import scipy

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    import camcal_ros

    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "memory_gb": _memory_gb(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "opencv": cv2.__version__,
        "opencv_threads": cv2.getNumThreads(),
        "camcal_ros": camcal_ros.__version__,
        "git_commit": git_commit(),
        "rclpy": _version("rclpy"),
        "mrcal": mrcal_note,
        "blas": blas_info(),
    }

