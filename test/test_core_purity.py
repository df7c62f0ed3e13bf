"""The core is a pure library: it imports with rclpy and every ROS message package absent.

Runs in a subprocess whose import system refuses ROS modules, then imports every
module of camcal_ros.core and resolves every public name. (The Jazzy-stack CI run
repeats the whole core suite in a venv where rclpy is genuinely not installed.)
"""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO_ROOT

BLOCKER = r"""
import importlib, importlib.abc, pkgutil, sys

BLOCKED = ("rclpy", "rosidl", "sensor_msgs", "geometry_msgs", "std_msgs", "std_srvs",
           "tf2_msgs", "builtin_interfaces", "diagnostic_msgs", "rpyutils")

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"ROS module {name} imported by the pure core")
        return None

sys.meta_path.insert(0, Refuse())
import camcal_ros.core as core
for info in pkgutil.iter_modules(core.__path__):
    importlib.import_module(f"camcal_ros.core.{info.name}")
missing = [n for n in core.__all__ if not hasattr(core, n)]
assert not missing, f"exported but not defined: {missing}"
print("ok", len(core.__all__))
"""


def test_core_imports_without_ros_and_every_export_resolves():
    out = subprocess.run(
        [sys.executable, "-c", BLOCKER], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok")
