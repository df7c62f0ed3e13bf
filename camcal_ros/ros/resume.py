"""What the node starts from: the views kept in ``output_dir``, or nothing (and then says what is there).

With ``resume: true`` the journals win over ``observations.npz`` unless that
file is newer than all of them: they hold every view accepted up to a crash,
and a ``/camcal/reset`` after the last save, whereas a newer ``.npz`` was put
there after the journaling session (by hand, or by a run with ``journal:
false``). Views of another target or another camera are refused (the session
checks both), never merged, and so are journaled views of the other
``camera_mount`` (checked here: a view of a wrist camera holds the tracked
pose of the camera, one of a static camera that of the target, and a solve
of one with the other is wrong without looking wrong). Without ``resume``, views journaled in
``output_dir`` are named at start: a restart that forgot ``resume:=true``
would otherwise leave them unused without a word.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..bag.journal import journal_paths, load_journals
from ..core.config import SessionConfig
from ..core.errors import ConfigurationError
from ..core.observations import ObservationSet
from ..core.session import OBSERVATIONS_FILE

__all__ = ["ResumePlan", "plan_resume"]


@dataclass
class ResumePlan:
    """Where the node's first views come from.

    Attributes
    ----------
    observations : ObservationSet or None
        The journaled views (None: let the session read ``observations.npz``
        itself, or start empty).
    source : str
        ``"journal"``, ``"observations.npz"``, or "" (nothing to resume, or no resume).
    files : list of str
        File names read.
    damaged : list of str
        One line per damaged journal (a record cut short: a killed session).
    not_resumed : str
        Without ``resume``: what ``output_dir`` holds that this run does not use ("" if nothing).
    """

    observations: ObservationSet | None = None
    source: str = ""
    files: list[str] = field(default_factory=list)
    damaged: list[str] = field(default_factory=list)
    not_resumed: str = ""

    @property
    def continues_journal(self) -> bool:
        return self.source == "journal"

    def summary(self, n_views: int) -> dict:
        """``~/status`` ``resumed``."""
        return {
            "source": self.source,
            "files": list(self.files),
            "damaged": list(self.damaged),
            "views": n_views,
        }


def plan_resume(config: SessionConfig) -> ResumePlan:
    """The plan for ``config`` (reads the journals of ``output_dir`` when they are what resumes).

    Raises
    ------
    FileFormatError
        A journal of mixed targets or mounts, or not a journal.
    ConfigurationError
        Journals written with the other ``camera_mount`` (the message names both).
    """
    output_dir = config.output_path
    journals = journal_paths(output_dir)
    npz = output_dir / OBSERVATIONS_FILE
    if not config.resume:
        return ResumePlan(not_resumed=_not_resumed(output_dir, journals, npz))
    npz_is_newer = npz.is_file() and all(npz.stat().st_mtime_ns > j.stat().st_mtime_ns for j in journals)
    if journals and not npz_is_newer:
        found = load_journals(output_dir)
        _check_mount(found.metadata.get("camera_mount"), config, output_dir, len(found.views))
        return ResumePlan(
            observations=ObservationSet(found.views, metadata=found.metadata),
            source="journal",
            files=[Path(f).name for f in found.used],
            damaged=[d.summary for d in found.damaged],
        )
    if npz.is_file():
        return ResumePlan(source=OBSERVATIONS_FILE, files=[OBSERVATIONS_FILE])
    return ResumePlan()


def _check_mount(journaled: object, config: SessionConfig, output_dir: Path, n_views: int) -> None:
    """Refuse views journaled with the other mount (journals before camera_mount was recorded: no check)."""
    if journaled is None or config.mode != "known_pose" or not n_views or journaled == config.camera_mount:
        return
    raise ConfigurationError(
        f"resume: the {n_views} views journaled in {output_dir} were taken with camera_mount {journaled}, but "
        f"this node has camera_mount {config.camera_mount}; views of one mount cannot be calibrated as the "
        f"other: set camera_mount: {journaled} to continue them, or move the journal files away "
        "(or resume: false) to start anew"
    )


def _not_resumed(output_dir: Path, journals: list[Path], npz: Path) -> str:
    if not journals and not npz.is_file():
        return ""
    try:
        n_journaled = len(load_journals(output_dir).views) if journals else 0
    except Exception:  # only a hint: an unreadable journal is reported by a resume
        n_journaled = -1
    held = []
    if journals:
        held.append(
            f"{len(journals)} journal file{'s' if len(journals) > 1 else ''}"
            + (f" with {n_journaled} views" if n_journaled >= 0 else "")
        )
    if npz.is_file():
        held.append(OBSERVATIONS_FILE)
    return (
        f"{output_dir} holds {' and '.join(held)} from an earlier run, not used: this run starts empty "
        "(set resume: true to continue from them; a new journal chain starts with this run's first view)"
    )
