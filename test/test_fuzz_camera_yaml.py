"""Fuzzing the YAML loaders: a malformed file is a FileFormatError that names the problem.

A calibration file edited by hand, a truncated copy, someone else's format, a
hostile file: ``read_camera_yaml`` must return a validated
:class:`~camcal_ros.core.camera_yaml.CameraCalibration` or raise
:class:`~camcal_ros.core.errors.FileFormatError` -- quickly, with a message of
reasonable size. The same holds for the ROS 2 params files the node and
``camcal`` read (``core/config.py``), where a typo is the most common user
error (those raise ``FileFormatError`` or ``ConfigurationError``).

Profiles: ``CAMCAL_FUZZ_PROFILE=ci`` (default) or ``long`` (``bench/fuzz_long.py``); see ``fuzz_settings.py``.
"""

from __future__ import annotations

import atexit
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from fuzz_settings import fuzz
from hypothesis import given
from hypothesis import strategies as st

from camcal_ros.core.camera_yaml import CameraCalibration, format_camera_yaml, parse_camera_yaml, read_camera_yaml
from camcal_ros.core.errors import CalibrationError, ConfigurationError, FileFormatError
from camcal_ros.core.intrinsics import DISTORTION_COEFFICIENTS, Distortion, Intrinsics

#: An error message quoting the offending value must stay readable (and cheap to build).
MAX_MESSAGE_CHARS = 2000

# One scratch file for the examples that go through the file readers (a fresh
# directory per example costs more than the parse).
_SCRATCH = Path(tempfile.mkdtemp(prefix="camcal-fuzz-yaml-"))
atexit.register(shutil.rmtree, _SCRATCH, ignore_errors=True)


def _calibration(model: str = "plumb_bob") -> CameraCalibration:
    coefficients = {
        "none": (),
        "plumb_bob": (-0.21, 0.05, 1e-3, -5e-4, 0.01),
        "rational_polynomial": (-0.2, 0.04, 1e-3, -5e-4, 0.01, 0.1, -0.02, 0.003),
        "equidistant": (0.05, -0.01, 0.002, -0.0003),
    }[model]
    return CameraCalibration.from_intrinsics(
        Intrinsics(612.3, 611.9, 319.6, 241.2, 0.0), Distortion(model, coefficients), (640, 480), "narrow_stereo"
    )


VALID_TEXT = format_camera_yaml(_calibration())
VALID_DOC = yaml.safe_load(VALID_TEXT)


def parse_outcome(text: str):
    """Parse; return the calibration or the FileFormatError. Anything else fails the test."""
    try:
        return parse_camera_yaml(text, source="fuzz.yaml")
    except Exception as exc:
        assert isinstance(exc, FileFormatError), f"undocumented {type(exc).__name__}: {str(exc)[:300]}"
        message = str(exc)
        assert message.startswith("fuzz.yaml"), message[:200]
        assert len(message) <= MAX_MESSAGE_CHARS, f"{len(message)}-character message"
        return exc


def assert_usable(calib: CameraCalibration) -> None:
    """What an accepted file guarantees a consumer (image_proc, our node)."""
    width, height = calib.image_size
    assert width > 0 and height > 0
    for matrix in (calib.K, calib.R, calib.P):
        assert np.all(np.isfinite(matrix))
    assert calib.K[0, 0] > 0 and calib.K[1, 1] > 0 and calib.K[2, 2] == 1.0
    assert len(calib.distortion.coefficients) == len(DISTORTION_COEFFICIENTS[calib.distortion.model])


# ----------------------------------------------------------------------------- strategies

scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=10)
    | st.sampled_from([10**400, -(10**30), 2**64, math.nan, math.inf, "", "plumb_bob", 3, 0, -1])
)
yaml_values = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8) | st.integers(), children, max_size=5)
    ),
    max_leaves=20,
)

KEYS = [
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
]
MATRIX_KEYS = ["camera_matrix", "distortion_coefficients", "rectification_matrix", "projection_matrix"]


@st.composite
def mutated_documents(draw):
    """A valid file with 1-4 structural mutations, dumped back to YAML text."""
    doc = yaml.safe_load(VALID_TEXT)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.integers(0, 6))
        key = draw(st.sampled_from(KEYS))
        if kind == 0:
            doc.pop(key, None)  # deleted key
        elif kind == 1:
            doc[key] = draw(yaml_values)  # wrong type
        elif kind == 2 and key in MATRIX_KEYS and isinstance(doc.get(key), dict):
            field = draw(st.sampled_from(["rows", "cols", "data"]))
            doc[key].pop(field, None) if draw(st.booleans()) else doc[key].__setitem__(field, draw(yaml_values))
        elif (
            kind == 3
            and key in MATRIX_KEYS
            and isinstance(doc.get(key), dict)
            and isinstance(doc[key].get("data"), list)
        ):
            data = doc[key]["data"]
            if data:
                data[draw(st.integers(0, len(data) - 1))] = draw(scalars)  # non-finite, string, bool, huge
        elif (
            kind == 4
            and key in MATRIX_KEYS
            and isinstance(doc.get(key), dict)
            and isinstance(doc[key].get("data"), list)
        ):
            n = draw(st.integers(0, 20))  # wrong matrix size, rows/cols consistent or not
            doc[key]["data"] = [draw(st.floats(-1e3, 1e3)) for _ in range(n)]
            if draw(st.booleans()):
                doc[key]["rows"], doc[key]["cols"] = draw(st.integers(0, 5)), draw(st.integers(0, 5))
        elif kind == 5:
            doc["distortion_model"] = draw(st.sampled_from(sorted(DISTORTION_COEFFICIENTS) + ["Plumb_Bob", "fisheye"]))
        else:
            doc[draw(st.text(min_size=1, max_size=8))] = draw(yaml_values)  # unknown extra key
    return yaml.safe_dump(doc, allow_unicode=draw(st.booleans()))


@st.composite
def text_mutations(draw):
    """Character-level damage to the valid text: cuts, insertions, deletions, replaced spans."""
    text = VALID_TEXT
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(text)))
        kind = draw(st.integers(0, 3))
        if kind == 0:
            text = text[:i]
        elif kind == 1:
            text = (
                text[:i]
                + draw(
                    st.text(max_size=8)
                    | st.sampled_from(
                        [": ", "- ", "&a ", "*a", "!!python/object:os.system ", "\t", "{", "]", "\x00", "\ufeff"]
                    )
                )
                + text[i:]
            )
        elif kind == 2:
            text = text[:i] + text[i + draw(st.integers(1, 20)) :]
        else:
            text = (
                text[:i]
                + draw(
                    st.sampled_from(
                        [
                            "nan",
                            ".inf",
                            "-.inf",
                            "1e400",
                            "0x1F",
                            "0o17",
                            "true",
                            "~",
                            "1_000",
                            "12:30:00",
                            "2001-12-14",
                            "[]",
                            "{}",
                        ]
                    )
                )
                + text[i + draw(st.integers(1, 6)) :]
            )
    return text


# ----------------------------------------------------------------------------- properties


@pytest.mark.slow  # 9 s on the 2-core machine (full suite, --durations)
@fuzz(400)
@given(mutated_documents())
def test_mutated_files_give_a_usable_calibration_or_a_file_format_error(text):
    outcome = parse_outcome(text)
    if isinstance(outcome, CameraCalibration):
        assert_usable(outcome)


@fuzz(400)
@given(text_mutations())
def test_damaged_text_gives_a_usable_calibration_or_a_file_format_error(text):
    outcome = parse_outcome(text)
    if isinstance(outcome, CameraCalibration):
        assert_usable(outcome)


@fuzz(300)
@given(yaml_values)
def test_arbitrary_yaml_documents_are_file_format_errors(value):
    outcome = parse_outcome(yaml.safe_dump(value))
    assert isinstance(outcome, FileFormatError)


@fuzz(200)
@given(st.binary(max_size=300))
def test_binary_garbage_is_a_file_format_error(data):
    path = _SCRATCH / "camera.yaml"
    path.write_bytes(data)
    try:
        read_camera_yaml(path)
    except Exception as exc:
        assert isinstance(exc, FileFormatError), f"undocumented {type(exc).__name__}: {exc}"
    else:
        pytest.fail(f"{data!r} was read as a calibration")


@fuzz(150)
@given(
    st.sampled_from(sorted(DISTORTION_COEFFICIENTS)),
    st.tuples(*[st.floats(1.0, 1e4)] * 2, *[st.floats(-1e4, 1e4)] * 3),
    st.integers(0, 2**32 - 1),
)
def test_written_files_read_back_identically(model, k, seed):
    """write -> read is the identity, to the last bit, for any camera (the node's save path).

    ``none`` is written as ROS expects it, ``plumb_bob`` with zeros, and reads back as that.
    """
    fx, fy, cx, cy, skew = k
    n = len(DISTORTION_COEFFICIENTS[model])
    coefficients = tuple(np.random.default_rng(seed).normal(scale=1e-2, size=n))
    calib = CameraCalibration(
        (640, 480),
        "cam",
        Intrinsics(fx, fy, cx, cy, skew).K,
        Distortion(model, coefficients),
        np.eye(3),
        np.hstack([Intrinsics(fx, fy, cx, cy, skew).K, np.zeros((3, 1))]),
    )
    if model == "none":
        calib = CameraCalibration(
            calib.image_size, calib.camera_name, calib.K, Distortion("plumb_bob", (0.0,) * 5), calib.R, calib.P
        )
    assert parse_camera_yaml(format_camera_yaml(calib)) == calib


# ----------------------------------------------------------------------------- pinned findings: camera_yaml


def _alias_bomb(depth: int, target_key: str) -> str:
    """'Billion laughs': ``depth`` levels of 9 aliases each; a few hundred bytes of text."""
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, depth + 1):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]")
    return "\n".join(lines) + f"\n{target_key}: *l{depth}\n"


@pytest.mark.parametrize("key", ["image_width", "camera_name", "camera_matrix", "distortion_model"])
def test_alias_bomb_is_rejected_with_a_short_message(key):
    """A 500-byte file must not make the loader build a message quoting 9**6 strings.

    At depth 9 the same file takes >20 s and gigabytes before a MemoryError.
    """
    text = VALID_TEXT.replace(f"{key}:", "unused_key:", 1) + _alias_bomb(5, key)
    assert len(text) < 1500
    with pytest.raises(FileFormatError) as info:
        parse_camera_yaml(text, source="bomb.yaml")
    assert len(str(info.value)) <= MAX_MESSAGE_CHARS


@pytest.mark.parametrize(
    "replace, by",
    [
        ("image_width: 640", "image_width: " + "1" * 5000),  # int beyond Python's 4300-digit str limit
        ("data: [612.3", "data: [" + "1" * 400),  # an integer too large for a float
        ("camera_name: narrow_stereo", "camera_name: " + "[" * 3000 + "]" * 3000),  # nesting depth
        ("distortion_model: plumb_bob", "distortion_model: [plumb_bob]"),  # unhashable model
    ],
    ids=["5000_digit_int", "400_digit_matrix_entry", "3000_deep_nesting", "list_as_distortion_model"],
)
def test_numbers_and_nesting_beyond_limits_are_file_format_errors(replace, by):
    assert replace in VALID_TEXT
    with pytest.raises(FileFormatError) as info:
        parse_camera_yaml(VALID_TEXT.replace(replace, by, 1), source="huge.yaml")
    message = str(info.value)
    key = replace.split(":")[0]
    # short, starts with the file, names the key (camera_matrix for its data entry)
    assert message.startswith("huge.yaml: ") and len(message) <= 300, message[:400]
    assert (key if key != "data" else "camera_matrix.data[0]") in message


# ----------------------------------------------------------------------------- the params file (core/config.py)


def _load_params(tmp_path, text):
    from camcal_ros.core.config import load_config

    path = tmp_path / "params.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    return load_config(path)


@fuzz(200)
@given(
    st.dictionaries(
        st.sampled_from(
            [
                "mode",
                "target",
                "model",
                "fix",
                "gates",
                "selection",
                "output_dir",
                "pose_sync_tolerance_s",
                "targt",
                "image_topic",
                "resume",
            ]
        ),
        yaml_values,
        max_size=4,
    )
)
def test_params_files_with_wrong_values_give_a_configuration_error(params):
    text = yaml.safe_dump({"camcal": {"ros__parameters": params}})
    try:
        _load_params(_SCRATCH, text)
    except Exception as exc:
        assert isinstance(exc, (ConfigurationError, FileFormatError)), f"undocumented {type(exc).__name__}: {exc}"
        assert str(exc).strip()
        assert len(str(exc)) <= 20 * MAX_MESSAGE_CHARS  # one line per problem


@pytest.mark.parametrize(
    "text",
    [
        "camcal:\n  ros__parameters:\n    target:\n      square_size: " + "1" * 400 + "\n",
        "camcal:\n  ros__parameters:\n    target:\n      cols: " + "9" * 5000 + "\n",
        "camcal:\n  ros__parameters: &a\n    target: *a\n",
        "camcal:\n  ros__parameters:\n    camera_name: " + "[" * 3000 + "]" * 3000 + "\n",
        b"camcal:\n  ros__parameters:\n    camera_name: \xe9t\xe9\n",
    ],
    ids=["float_overflow", "5000_digit_int", "recursive_alias", "3000_deep_nesting", "latin1_bytes"],
)
def test_params_files_beyond_limits_are_typed_errors(tmp_path, text):
    with pytest.raises(CalibrationError):
        _load_params(tmp_path, text)


def test_params_file_alias_bomb_is_rejected_with_a_short_message(tmp_path):
    text = _alias_bomb(5, "bomb") + "camcal:\n  ros__parameters:\n    camera_name: *l5\n"
    with pytest.raises(ConfigurationError) as info:
        _load_params(tmp_path, text)
    assert len(str(info.value)) <= MAX_MESSAGE_CHARS
