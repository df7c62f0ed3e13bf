"""Shared pytest fixtures.

``shared_data``: the folder of real images from other people's cameras
(``../shared/data`` beside the repository; override with ``CAMCAL_SHARED_DATA``).
It exists in CI and is absent on a user's machine, where only the tests that
need it skip, with that reason; ``CAMCAL_REQUIRE_SHARED_DATA=1`` (CI) makes them
fail instead (see ``availability.py``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from availability import REQUIRE_SHARED_DATA, skip_or_fail

REPO_ROOT = Path(__file__).resolve().parents[1]


def _shared_data_dir() -> Path:
    env = os.environ.get("CAMCAL_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    path = _shared_data_dir()
    if not path.is_dir():
        skip_or_fail(
            f"real-image data not available: {path} does not exist (it ships beside the repo in CI only)",
            REQUIRE_SHARED_DATA,
        )
    return path
