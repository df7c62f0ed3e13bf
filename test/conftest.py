"""Shared pytest fixtures.

``shared_data``: the folder of real images from other people's cameras
(``../shared/data`` beside the repository; override with ``CAMCAL_SHARED_DATA``).
It exists in CI and is absent on a user's machine, where only the tests that
need it skip, with that reason.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _shared_data_dir() -> Path:
    env = os.environ.get("CAMCAL_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    path = _shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"real-image data not available: {path} does not exist (it ships beside the repo in CI only)")
    return path
