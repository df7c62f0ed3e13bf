"""``target.search_max_side`` reaches the detector, in the session and in ``camcal calibrate``."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest

import camcal_ros.core.detection as detection
from camcal_ros.cli import main
from camcal_ros.core.config import SessionConfig, format_params_file
from camcal_ros.core.errors import ConfigurationError
from camcal_ros.core.session import CalibrationSession


@pytest.fixture()
def detect_calls(monkeypatch):
    """The keyword arguments of every call of the real detector."""
    calls: list[dict] = []
    real = detection.detect

    def recording(image, target, **kwargs):
        calls.append(kwargs)
        return real(image, target, **kwargs)

    monkeypatch.setattr(detection, "detect", recording)
    return calls


@pytest.mark.parametrize(("value", "expected"), [(None, 640), (0, None), (1280, 1280)])
def test_the_session_detects_with_the_configured_search_side(detect_calls, value, expected):
    params = {} if value is None else {"target.search_max_side": value}
    session = CalibrationSession(SessionConfig.from_params(params))
    session.add_image(np.zeros((120, 160), np.uint8), 1)
    assert detect_calls == [{"search_max_side": expected}]


@pytest.mark.parametrize("value", [-1, 10])
def test_a_search_side_below_64_is_refused_at_start(value):
    with pytest.raises(ConfigurationError, match="target.search_max_side"):
        SessionConfig.from_params({"target.search_max_side": value})


def test_camcal_calibrate_detects_with_the_params_files_search_side(detect_calls, tmp_path):
    bag = tmp_path / "scene.mcap"
    assert main(["synth", "--output", str(bag), "--views", "3", "--seed", "3", "--resolution", "320x240"]) == 0
    params = tmp_path / "params.yaml"
    params.write_text(format_params_file(SessionConfig.from_params({"target.search_max_side": 0}), "camcal"))
    detect_calls.clear()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        main(["calibrate", str(bag), "--params", str(params), "--output", str(tmp_path / "camera.yaml")])
    assert detect_calls, "camcal calibrate never detected"
    assert all(call == {"search_max_side": None} for call in detect_calls)
