"""Atomic writes keep the previous file when a write fails; outputs stay inside output_dir."""

from __future__ import annotations

import os
import stat

import pytest

from camcal_ros.core import fileio
from camcal_ros.core.errors import ConfigurationError, InvalidInputError
from camcal_ros.core.fileio import atomic_write, resolve_inside


def _leftovers(directory):
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def test_atomic_write_writes_bytes_and_text(tmp_path):
    target = tmp_path / "camera.yaml"
    atomic_write(target, "image_width: 640\n")
    assert target.read_text() == "image_width: 640\n"
    atomic_write(target, b"\x00\x01binary")
    assert target.read_bytes() == b"\x00\x01binary"
    assert _leftovers(tmp_path) == []


def test_failure_mid_write_keeps_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "camera.yaml"
    target.write_text("previous calibration\n")

    def write_half_then_fail(fd, payload):
        os.write(fd, payload[: len(payload) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fileio, "_write_all", write_half_then_fail)
    with pytest.raises(OSError, match="No space left"):
        atomic_write(target, "new calibration that is long enough to be cut in half\n" * 100)
    assert target.read_text() == "previous calibration\n"
    assert _leftovers(tmp_path) == []  # the half-written temporary file is gone


def test_failure_at_rename_keeps_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "camera.yaml"
    target.write_text("previous\n")

    def refuse(src, dst):
        raise PermissionError("rename refused")

    monkeypatch.setattr(fileio.os, "replace", refuse)
    with pytest.raises(PermissionError):
        atomic_write(target, "new\n")
    assert target.read_text() == "previous\n"
    assert _leftovers(tmp_path) == []


def test_interrupt_mid_write_keeps_previous_file(tmp_path, monkeypatch):
    # Ctrl-C during a write is a BaseException, not an Exception: it must clean up too.
    target = tmp_path / "observations.npz"
    target.write_bytes(b"old")

    def interrupted(fd, payload):
        os.write(fd, payload[:3])
        raise KeyboardInterrupt

    monkeypatch.setattr(fileio, "_write_all", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, b"new content")
    assert target.read_bytes() == b"old"
    assert _leftovers(tmp_path) == []


def test_existing_permissions_are_kept(tmp_path):
    target = tmp_path / "private.yaml"
    target.write_text("x")
    target.chmod(0o600)
    atomic_write(target, "y")
    assert stat.S_IMODE(target.stat().st_mode) == 0o600


def test_new_file_is_not_owner_only(tmp_path):
    # mkstemp creates 0600; a calibration file must be readable by the camera driver's user.
    target = tmp_path / "camera.yaml"
    atomic_write(target, "x")
    mode = stat.S_IMODE(target.stat().st_mode)
    assert mode == 0o666 & ~fileio._process_umask()


def test_rejects_non_bytes(tmp_path):
    with pytest.raises(InvalidInputError, match="bytes or str"):
        atomic_write(tmp_path / "x", 12)


def test_missing_directory_raises_oserror(tmp_path):
    with pytest.raises(FileNotFoundError):
        atomic_write(tmp_path / "missing" / "camera.yaml", "x")


def test_resolve_inside_accepts_relative_and_nested(tmp_path):
    assert resolve_inside(tmp_path, "camera.yaml") == (tmp_path / "camera.yaml").resolve()
    assert resolve_inside(tmp_path, "sub/../camera.yaml") == (tmp_path / "camera.yaml").resolve()
    assert resolve_inside(tmp_path, tmp_path / "a" / "b.yaml") == (tmp_path / "a" / "b.yaml").resolve()


@pytest.mark.parametrize("request_path", ["../escape.yaml", "/etc/passwd", "a/../../escape.yaml", "."])
def test_resolve_inside_refuses_escapes(tmp_path, request_path):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(ConfigurationError, match="output_dir"):
        resolve_inside(out, request_path)


def test_resolve_inside_refuses_symlink_out(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (out / "link").symlink_to(outside, target_is_directory=True)
    with pytest.raises(ConfigurationError, match="outside output_dir"):
        resolve_inside(out, "link/camera.yaml")
