"""One parameter table: the node's descriptors, README.md and config/camcal.yaml all come from it."""

from __future__ import annotations

from pathlib import Path

from camcal_ros.cli import main as camcal
from camcal_ros.core.config import flatten_params, load_params_file, parameter_table, parameter_table_markdown

REPO = Path(__file__).resolve().parents[1]


def test_readme_shows_the_generated_table(capsys):
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    begin, end = "<!-- parameters:begin -->\n", "<!-- parameters:end -->"
    assert begin in readme and end in readme
    shown = readme.split(begin, 1)[1].split(end, 1)[0]
    assert shown == parameter_table_markdown(), "README's parameter table is stale: paste `camcal params` into it"
    assert camcal(["params"]) == 0
    assert capsys.readouterr().out == shown


def test_the_shipped_params_file_lists_exactly_the_table():
    listed = set(flatten_params(load_params_file(REPO / "config" / "camcal.yaml", "camcal_left")))
    assert listed == {row.name for row in parameter_table()}


def test_every_parameter_says_what_it_does():
    undocumented = [row.name for row in parameter_table() if not row.description]
    assert undocumented == []
    assert not any("checked against the image size" in row.description for row in parameter_table())


def test_the_check_defaults_are_the_drift_checks():
    from camcal_ros.core.config import SessionConfig
    from camcal_ros.core.drift_check import DEFAULT_ALPHA, DEFAULT_MIN_VIEWS, DEFAULT_NOISE_TOLERANCE

    check = SessionConfig().check
    assert (check.alpha, check.min_views, check.noise_tolerance) == (DEFAULT_ALPHA, DEFAULT_MIN_VIEWS, DEFAULT_NOISE_TOLERANCE)
