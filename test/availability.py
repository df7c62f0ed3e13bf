"""Skip a test whose environment is missing, or fail it where that environment is required.

On a user's machine a test that needs ROS (rclpy + DDS) or the real data beside
the repository (``../shared/data``) skips, with the reason. In CI both are
expected, and a silent skip would hide a broken setup: there the variables

* ``CAMCAL_REQUIRE_ROS=1``          (rclpy, message packages, installed ``.msg`` files)
* ``CAMCAL_REQUIRE_SHARED_DATA=1``  (``../shared/data`` or ``CAMCAL_SHARED_DATA``)

turn those skips into failures naming what is missing.
"""

from __future__ import annotations

import os
from typing import NoReturn

import pytest

REQUIRE_ROS = "CAMCAL_REQUIRE_ROS"
REQUIRE_SHARED_DATA = "CAMCAL_REQUIRE_SHARED_DATA"


def required(variable: str) -> bool:
    """True if ``variable`` is set to anything but ``""`` or ``"0"``."""
    return os.environ.get(variable, "") not in ("", "0")


def skip_or_fail(reason: str, variable: str, module_level: bool = False) -> NoReturn:
    """``pytest.skip(reason)``, or ``pytest.fail`` when ``variable`` says this environment is required."""
    __tracebackhide__ = True  # report the caller's line, not this one
    if required(variable):
        pytest.fail(f"{reason} ({variable}={os.environ[variable]}: this environment is required)", pytrace=False)
    pytest.skip(reason, allow_module_level=module_level)


def require_module(name: str, variable: str = REQUIRE_ROS):
    """``pytest.importorskip(name)`` that fails instead when ``variable`` is set."""
    __tracebackhide__ = True
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as exc:
        skip_or_fail(f"could not import {name!r}: {exc}", variable)
