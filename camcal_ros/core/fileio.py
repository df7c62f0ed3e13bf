"""Crash-safe file writes and output-directory confinement.

A calibration that took ten minutes of waving a board must never be lost to a
half-written file: :func:`atomic_write` writes a temporary file beside the
target, flushes it to disk, and renames it over the target, so a reader (or a
crash) sees either the old file or the new one, never a mix.

:func:`resolve_inside` keeps every file the tool writes inside the configured
``output_dir``: a service request or parameter naming ``../../etc/passwd`` is
refused with a :class:`~camcal_ros.core.errors.ConfigurationError`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Union

from .errors import ConfigurationError, InvalidInputError

PathLike = Union[str, "os.PathLike[str]"]


def _write_all(fd: int, payload: bytes) -> None:
    """Write every byte of ``payload`` to the open descriptor ``fd``.

    Module level on purpose: it is the one place bytes reach the temporary
    file, so tests replace it (``monkeypatch.setattr(fileio, "_write_all", ...)``)
    to fail mid-write and prove the previous file survives.
    """
    view = memoryview(payload)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _process_umask() -> int:
    """The process umask, read without changing it.

    ``os.umask`` can only be read by setting it, which races with other threads
    creating files; Linux exposes it in ``/proc/self/status`` instead.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o022  # the usual default where /proc is unavailable


def _fsync_directory(directory: Path) -> None:
    """Persist the rename itself (POSIX: the directory entry lives in the directory)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return  # platforms without directory descriptors (Windows): the rename is all we get
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems refuse fsync on directories; the data itself is already synced
    finally:
        os.close(fd)


def atomic_write(path: PathLike, data: bytes | str, *, encoding: str = "utf-8") -> Path:
    """Replace ``path`` with ``data`` so that no reader ever sees a partial file.

    Steps: create a temporary file in the same directory (a rename is atomic
    only within one filesystem), write, ``fsync`` the file, ``os.replace`` it
    over ``path``, ``fsync`` the directory. On any failure the temporary file is
    removed and ``path`` keeps its previous content.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file. Its directory must exist.
    data : bytes or str
        Content; ``str`` is encoded with ``encoding``.
    encoding : str
        Text encoding for ``str`` data.

    Returns
    -------
    pathlib.Path
        The destination path.

    Raises
    ------
    InvalidInputError
        If ``data`` is neither bytes nor str.
    OSError
        If the directory does not exist or is not writable, or the disk is full
        (the previous file is untouched).
    """
    if isinstance(data, str):
        payload = data.encode(encoding)
    elif isinstance(data, (bytes, bytearray, memoryview)):
        payload = bytes(data)
    else:
        raise InvalidInputError(f"atomic_write: data must be bytes or str, got {type(data).__name__}")

    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    # Keep an existing file's permissions; new files get 0666 & ~umask like open() would.
    try:
        mode = target.stat().st_mode & 0o7777
    except FileNotFoundError:
        mode = 0o666 & ~_process_umask()

    import tempfile  # local: only writers pay for it

    fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=f".{target.name}.", suffix=".tmp")
    try:
        try:
            os.fchmod(fd, mode)
        except (AttributeError, OSError):
            pass  # not supported on this platform; the file stays owner-only
        _write_all(fd, payload)
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        _unlink_quietly(tmp_name)
        raise
    os.close(fd)
    try:
        os.replace(tmp_name, target)
    except BaseException:
        _unlink_quietly(tmp_name)
        raise
    _fsync_directory(directory)
    return target


@contextlib.contextmanager
def replaced_on_success(path: PathLike) -> Iterator[str]:
    """Yield a temporary name beside ``path``; rename it onto ``path`` when the block succeeds.

    For writers that need a file name rather than bytes (an MCAP writer): an
    interrupted or failed run never leaves a half-written file under the requested
    name, and the temporary file is removed.
    """
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    tmp_name = str(directory / f".{target.name}.{os.getpid()}.tmp")
    try:
        yield tmp_name
        os.replace(tmp_name, target)
    except BaseException:
        _unlink_quietly(tmp_name)
        raise


def _unlink_quietly(name: str) -> None:
    try:
        os.unlink(name)
    except OSError:
        pass


def resolve_inside(output_dir: PathLike, path: PathLike) -> Path:
    """Resolve ``path`` and refuse it unless it lies inside ``output_dir``.

    A relative ``path`` is taken relative to ``output_dir``. Symbolic links are
    resolved before the check, so a link pointing out of the directory is
    refused too.

    Parameters
    ----------
    output_dir : str or os.PathLike
        The directory every output must stay in (need not exist yet).
    path : str or os.PathLike
        Requested file, absolute or relative to ``output_dir``.

    Returns
    -------
    pathlib.Path
        The resolved absolute path.

    Raises
    ------
    ConfigurationError
        If the resolved path is outside ``output_dir`` (or is ``output_dir`` itself).
    """
    base = Path(output_dir).expanduser().resolve()
    requested = Path(path).expanduser()
    candidate = (requested if requested.is_absolute() else base / requested).resolve()
    try:
        relative = candidate.relative_to(base)
    except ValueError:
        raise ConfigurationError(
            f"refusing to write {str(path)!r}: it resolves to {candidate}, outside output_dir {base}; "
            "give a file name inside output_dir or change the output_dir parameter"
        ) from None
    if relative == Path("."):
        raise ConfigurationError(f"refusing to write {str(path)!r}: it is output_dir {base} itself; give a file name")
    return candidate
