"""Journals of two camera mounts are never merged into one resume (``load_journals``, ``plan_resume``)."""

from __future__ import annotations

import numpy as np
import pytest
from test_journal import METADATA, make_view

from camcal_ros.bag.journal import load_journals, open_journal
from camcal_ros.core.config import SessionConfig
from camcal_ros.core.errors import ConfigurationError, FileFormatError
from camcal_ros.ros.resume import plan_resume


def test_journals_of_different_mounts_are_not_mixed(tmp_path):
    rng = np.random.default_rng(17)
    with open_journal(tmp_path, dict(METADATA, camera_mount="static")) as writer:
        writer.append(make_view(rng, 0))
    with open_journal(tmp_path, dict(METADATA, camera_mount="tracked"), resumed=True) as writer:
        writer.append(make_view(rng, 1))
    with pytest.raises(FileFormatError, match="different camera mounts") as refused:
        load_journals(tmp_path)
    assert "journal_0001.mcap: camera_mount static" in str(refused.value)
    assert "journal_0002.mcap: camera_mount tracked" in str(refused.value)


@pytest.mark.parametrize("journaled", ["static", "tracked", None])
def test_plan_resume_checks_the_mount_of_the_journaled_views(tmp_path, journaled):
    rng = np.random.default_rng(18)
    metadata = dict(METADATA) if journaled is None else dict(METADATA, camera_mount=journaled)
    with open_journal(tmp_path, metadata) as writer:
        for i in range(3):
            writer.append(make_view(rng, i))
    for mount in ("static", "tracked"):
        config = SessionConfig.from_params({"output_dir": str(tmp_path), "resume": True, "camera_mount": mount})
        if journaled is None or journaled == mount:  # journals from before the mount was recorded: no check
            assert len(plan_resume(config).observations) == 3
            continue
        with pytest.raises(ConfigurationError) as refused:
            plan_resume(config)
        text = str(refused.value)
        assert f"camera_mount {journaled}" in text and f"camera_mount {mount}" in text
        assert "3 views" in text and f"set camera_mount: {journaled}" in text
