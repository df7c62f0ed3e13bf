"""camcal_ros.core's public API: what type checkers see is what runs, and importing it stays cheap.

The package declares every public name twice on purpose: ``if TYPE_CHECKING:``
imports (read by IDEs, mypy, pyright) and the lazy run-time table ``_EXPORTS``
(so that ``from camcal_ros.core.errors import X`` does not import scipy and cv2,
about 1 s). This test keeps the two identical.
"""

from __future__ import annotations

import ast
import subprocess
import sys

from conftest import REPO_ROOT

import camcal_ros.core as core


def _type_checking_imports() -> dict[str, str]:
    """``{name: submodule}`` of the ``if TYPE_CHECKING:`` block of core/__init__.py."""
    tree = ast.parse((REPO_ROOT / "camcal_ros" / "core" / "__init__.py").read_text())
    found: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            for statement in node.body:
                assert isinstance(statement, ast.ImportFrom) and statement.level == 1, ast.dump(statement)
                for alias in statement.names:
                    # "X as X": the explicit re-export form every type checker accepts
                    assert alias.asname == alias.name, alias.name
                    found[alias.name] = str(statement.module)
    return found


def test_type_checking_imports_are_exactly_the_runtime_exports():
    assert _type_checking_imports() == core._EXPORTS
    assert sorted(core.__all__) == sorted(core._EXPORTS)


def test_every_export_resolves_to_the_object_its_module_defines():
    import importlib

    for name, module in core._EXPORTS.items():
        assert getattr(core, name) is getattr(importlib.import_module(f"camcal_ros.core.{module}"), name), name


def test_importing_the_package_loads_neither_scipy_nor_cv2():
    code = "import sys, camcal_ros.core; print(sorted(m for m in ('scipy', 'cv2') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
