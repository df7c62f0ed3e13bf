"""The node's journal: opened at the first view, kept honest about the disk.

Wraps :class:`camcal_ros.bag.journal.JournalWriter` with what a running node
needs: no new ``journal_NNNN.mcap`` until there is something to write (a view,
or a reset that must survive a crash); a journal whose file was deleted (the
``output_dir`` removed under the node) is noticed after the next view and a
new one started in a re-created directory with every view collected so far;
a failed write stops the journal with advice that can work (a full disk:
free space, then save); ``views_written`` stays what the files hold after
the journal stopped.

Called by the pipeline thread (:meth:`append`) and, under the pipeline's
lock, by a reset (:meth:`append_reset`); its own lock guards only what
``~/status`` reads.
"""

from __future__ import annotations

import errno
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..bag.journal import JournalWriter, open_journal
from ..core.errors import CalibrationError
from ..core.observations import View

__all__ = ["JournalKeeper"]


class JournalKeeper:
    """The journal of one node run.

    Parameters
    ----------
    enabled : bool
        Parameter ``journal``.
    output_dir : Path
    metadata : dict
        Session metadata (target, mode, camera_name, and camera_mount, which a resume checks) written into each file.
    continues_chain : bool
        True when the session resumed from the journals of ``output_dir``: the
        first file opened continues them; else it is a barrier (a resume starts
        from it) and first holds ``seed_views``.
    seed_views : sequence of View
        Views the session started with that the journals do not hold (from
        ``observations.npz``).
    current_views : callable
        Every view the session holds now (to start a new file after a deletion).
    warn : callable
        ``warn(text)``: log and keep for ``~/status``.
    save_service : str
        The save service's name, for advice.
    """

    def __init__(
        self,
        enabled: bool,
        output_dir: Path,
        metadata: dict[str, Any],
        continues_chain: bool,
        seed_views: Sequence[View],
        current_views: Callable[[], Sequence[View]],
        warn: Callable[[str], None],
        save_service: str,
    ) -> None:
        self._enabled = enabled
        self._output_dir = Path(output_dir)
        self._metadata = metadata
        self._continues_chain = continues_chain
        self._seed: list[View] = list(seed_views)
        self._current_views = current_views
        self._warn = warn
        self._save_service = save_service
        self._writer: JournalWriter | None = None
        self._stopped = not enabled
        self._lock = threading.Lock()
        self._info: dict[str, Any] = {
            "enabled": enabled,
            "path": "",
            "error": "",
            "last_stamp_ns": None,
            "views_written": 0,
            "views_synced": 0,
        }

    # -- writing (pipeline thread, or a reset under the pipeline lock) -------------------

    def _open(self, continues_chain: bool, views: Sequence[View]) -> JournalWriter | None:
        try:
            writer = open_journal(self._output_dir, self._metadata, resumed=continues_chain)
            for view in views:
                writer.append(view)
        except (OSError, CalibrationError) as exc:
            self._stop(exc, "could not start")
            return None
        self._writer = writer
        with self._lock:
            self._info.update(path=str(writer.path), error="", views_written=writer.views_written)
        return writer

    def _stop(self, exc: BaseException, what: str) -> None:
        self._stopped = True
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except OSError:
                pass
        with self._lock:
            self._info["error"] = str(exc)
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
            advice = f"the disk is full: free space there, then call {self._save_service} to keep them"
        else:
            advice = f"call {self._save_service} to keep them"
        self._warn(f"journal {what}: {exc}; views are still collected, but a crash now loses them ({advice})")

    def append(self, view: View) -> None:
        """Journal one accepted view (opening the journal first if this is the first)."""
        if self._stopped:
            return
        writer = self._writer
        if writer is None:
            writer = self._open(self._continues_chain, self._seed)
            self._seed = []
            if writer is None:
                return
        try:
            writer.append(view)
        except (OSError, CalibrationError) as exc:
            self._stop(exc, "stopped")
            return
        with self._lock:
            self._info.update(
                last_stamp_ns=view.stamp_ns, views_written=writer.views_written, views_synced=writer.views_synced
            )
        if not writer.linked:
            self._reopen_after_deletion(writer)

    def _reopen_after_deletion(self, lost: JournalWriter) -> None:
        self._writer = None
        try:
            lost.close()
        except OSError:
            pass
        views = list(self._current_views())
        if self._open(False, views) is not None:
            self._warn(
                f"journal {lost.path} was deleted while in use ({self._output_dir} removed?): "
                f"started {self._info['path']} with the {len(views)} views collected so far"
            )

    def append_reset(self) -> str:
        """Record a reset so that a resume starts after it; returns a warning, or ""."""
        if self._stopped:
            return ""
        views_on_disk = bool(self._seed) or self._continues_chain
        self._seed = []
        writer = self._writer
        if writer is None:
            if views_on_disk:
                # a resume would restore the views of the chain or of observations.npz:
                # a new (barrier) file without views makes the reset survive a restart
                self._continues_chain = False
                self._open(False, [])
            return ""
        try:
            writer.append_reset()
        except (OSError, CalibrationError) as exc:
            return f"journal: could not record the reset ({exc}); a resume would restore the views cleared now"
        return ""

    # -- any thread ------------------------------------------------------------------------

    def info(self) -> dict[str, Any]:
        """``~/status`` ``journal``: enabled, path, error, last_stamp_ns, views_written, views_synced."""
        writer = self._writer
        with self._lock:
            if writer is not None:
                self._info["views_synced"] = writer.views_synced  # the timer's fsync moves it too
            return dict(self._info)

    def close(self) -> None:
        """Finish the file (summary and footer: a complete MCAP file)."""
        writer, self._writer = self._writer, None
        self._stopped = True
        if writer is not None:
            writer.close()
