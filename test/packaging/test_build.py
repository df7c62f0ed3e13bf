"""The package builds both ways a user expects: ``pip install .`` and ``colcon build``.

Each build runs into a temporary directory from a copy of the source tree, and the
test checks what a user then relies on: the console scripts, the ament index
marker, package.xml, the params file and the launch file, and an importable core.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO_ROOT

SOURCE_ITEMS = ["camcal_ros", "config", "launch", "resource", "package.xml", "setup.py", "setup.cfg", "README.md"]


def _copy_source(dest: Path) -> Path:
    dest.mkdir(parents=True)
    for name in SOURCE_ITEMS:
        src = REPO_ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        elif src.exists():
            shutil.copy2(src, dest / name)
    return dest


def test_pip_install_gives_console_scripts_and_importable_core(tmp_path):
    src = _copy_source(tmp_path / "src")
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
         "--target", str(target), str(src)],
        check=True, capture_output=True, timeout=300,
    )
    assert (target / "bin" / "camcal").exists()
    assert (target / "bin" / "camcal_node").exists()
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run(
        [sys.executable, "-c", "import camcal_ros.core as c, camcal_ros; print(camcal_ros.__file__); c.Intrinsics(1, 1, 0, 0)"],
        check=True, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )
    assert str(target) in out.stdout


def test_colcon_build_installs_an_ament_python_package(tmp_path):
    colcon = shutil.which("colcon") or str(Path(sys.executable).parent / "colcon")
    if not Path(colcon).exists():
        pytest.skip("colcon is not installed in this environment (requirements/test.txt installs it)")
    ws = tmp_path / "ws"
    _copy_source(ws / "src" / "camcal_ros")
    subprocess.run(
        [colcon, "build", "--base-paths", "src"], cwd=ws, check=True, capture_output=True, timeout=300,
    )
    install = ws / "install" / "camcal_ros"
    # ros2 run looks for executables in lib/<package> (setup.cfg script_dir)
    assert (install / "lib" / "camcal_ros" / "camcal_node").exists()
    assert (install / "lib" / "camcal_ros" / "camcal").exists()
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "camcal_ros").exists()
    share = install / "share" / "camcal_ros"
    assert (share / "package.xml").exists()
    assert (share / "config" / "camcal.yaml").exists()
    assert (share / "launch" / "camcal.launch.py").exists()
