"""A fleet of recordings: ``camcal check`` and ``camcal calibrate`` over many, in parallel on Dask.

Recordings are named by local paths, folders of recordings, globs (``logs/robot-*/night.mcap``) or
fsspec URLs (``s3://bucket/robot-*/night.mcap``, ``file://``, ``memory://``;
needs ``fsspec`` and the protocol's package). Each becomes one task that never
raises: its outcome, or its error, is one row of the summary table
(:data:`SUMMARY_COLUMNS`), so one bad recording never stops the rest.

Parallelism comes from Dask distributed (``pip install camcal_ros[fleet]``): a
``LocalCluster`` of ``--workers`` single-threaded worker processes by default,
or an existing cluster with ``--scheduler tcp://host:8786`` (its workers need
camcal_ros installed, and must reach the recordings: URLs rather than local
paths). Without Dask the recordings run one after the other in this process,
and the command says how to get parallelism. Rows stream in as recordings
finish (``on_row``); the table keeps the input order.

Summary files: ``.csv`` always; ``.parquet`` when pyarrow (or pandas with a
parquet engine) is importable, otherwise a :class:`ConfigurationError` says so
before any work starts.

Hook for ``camcal calibrate`` (integrator): make its ``bag`` argument
``nargs="+"``, call :func:`add_fleet_arguments` on its parser, and at the top
of ``calibrate_bag.run``::

    recordings = fleet.expand_recordings(args.bag)
    if len(recordings) > 1 or fleet.wants_fleet(args):
        return fleet.run_calibrate_many(recordings, args)

With several recordings ``--output`` is a directory (one ``NAME.yaml``, and
with ``--report`` one ``NAME.json``, per recording).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import glob
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .core.errors import ConfigurationError, FileFormatError

#: Groups of the drift check with a column each in the summary.
CHECK_GROUPS = ("residuals", "focal", "principal_point", "distortion", "position", "orientation")

#: Columns of the summary table, in order. ``verdict``: consistent / drift /
#: cannot_tell / calibrated / rejected / error; ``<group>`` the group's figure
#: (its ``unit`` in ``<group>_unit`` of the JSON, fixed here: residuals px RMS,
#: focal %, principal point px, distortion px, position mm, orientation deg) and
#: ``<group>_sigma`` its normal-equivalent sigma.
SUMMARY_COLUMNS = (
    "recording",
    "camera",
    "verdict",
    "exit_code",
    "message",
    "n_views",
    "rms_px",
    "expected_rms_px",
    *(f"{g}{s}" for g in CHECK_GROUPS for s in ("", "_sigma")),
    "fx",
    "fy",
    "cx",
    "cy",
    "output",
    "elapsed_s",
    "peak_rss_mb",
    "error",
)

_NO_DASK = (
    "Dask is not installed: running the recordings one after the other; "
    "`pip install camcal_ros[fleet]` runs them in parallel"
)


# ----------------------------------------------------------------------------- recordings


def _is_url(text: str) -> bool:
    return "://" in text


def _fsspec():
    try:
        import fsspec
    except ImportError:
        raise ConfigurationError(
            "recording URLs need fsspec: `pip install camcal_ros[fleet]` (and the protocol's package, e.g. s3fs)"
        ) from None
    return fsspec


def expand_recordings(items: Sequence[str | os.PathLike]) -> list[str]:
    """Recordings named by paths, globs and fsspec URLs, in order, without repeats.

    A path is kept as given (a missing one fails in its own row); a folder
    that is not itself a rosbag2 folder stands for the recordings in it (its
    ``.mcap`` files and rosbag2 folders, at any depth); a glob must match
    something.

    Raises
    ------
    FileFormatError
        A glob, URL pattern or folder that holds no recording.
    ConfigurationError
        A URL without fsspec installed.
    """
    out: list[str] = []
    for item in items:
        text = os.fspath(item)
        if _is_url(text):
            fs, _, paths = _fsspec().core.get_fs_token_paths(text)
            found = [fs.unstrip_protocol(p) for p in paths] if glob.has_magic(text) else [text]
            found = [p for p in found if not glob.has_magic(text) or fs.exists(p)]
        elif glob.has_magic(text):
            found = sorted(glob.glob(text))
        elif os.path.isdir(text) and not os.path.isfile(os.path.join(text, "metadata.yaml")):
            found = _recordings_in(Path(text))
        else:
            found = [text]
        if not found and os.path.isdir(text):
            raise FileFormatError(f"no recording (.mcap file or rosbag2 folder) in {text}")
        if not found:
            raise FileFormatError(f"no recording matches {text}")
        out.extend(p for p in found if p not in out)
    return out


def _recordings_in(folder: Path) -> list[str]:
    """The recordings of a folder of recordings: its ``.mcap`` files and its rosbag2
    folders (a ``metadata.yaml`` inside), at any depth, sorted."""
    bags = sorted(str(p.parent) for p in folder.rglob("metadata.yaml"))
    files = sorted(str(p) for p in folder.rglob("*.mcap") if not any(str(p).startswith(b + os.sep) for b in bags))
    return sorted(files + bags)


@contextlib.contextmanager
def local_copy(recording: str) -> Iterator[str]:
    """A local path of ``recording``: itself, or for a URL a temporary copy (removed after).

    The reader needs a seekable local file (MCAP's summary is at its end), so a
    remote recording is copied once, in chunks.
    """
    if not _is_url(recording):
        yield recording
        return
    fsspec = _fsspec()
    name = Path(recording.split("://", 1)[1]).name or "recording.mcap"
    with tempfile.TemporaryDirectory(prefix="camcal-fleet-") as tmp:
        path = Path(tmp) / name
        with fsspec.open(recording, "rb") as src, open(path, "wb") as dst:
            while chunk := src.read(1 << 20):
                dst.write(chunk)
        yield str(path)


# ----------------------------------------------------------------------------- rows


def _peak_rss_mb() -> float:
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    except (ImportError, OSError):
        return math.nan


def _row(recording: str, **values: Any) -> dict:
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    row.update(recording=recording, error="", message="")
    row.update(values)
    return row


def _error_row(recording: str, exc: BaseException, started: float) -> dict:
    return _row(
        recording,
        verdict="error",
        exit_code=1,
        message=f"{type(exc).__name__}: {exc}",
        error=f"{type(exc).__name__}: {exc}",
        elapsed_s=round(time.perf_counter() - started, 3),
        peak_rss_mb=round(_peak_rss_mb(), 1),
    )


def check_row(outcome: Any, started: float) -> dict:
    """The summary row of a :class:`~camcal_ros.commands.check.CheckOutcome`."""
    result = outcome.result
    values: dict[str, Any] = {
        "camera": outcome.camera,
        "verdict": result.verdict.value,
        "exit_code": outcome.exit_code,
        "message": result.message,
        "n_views": result.n_views,
        "rms_px": result.rms_px,
        "expected_rms_px": result.expected_rms_px,
    }
    for test in result.tests:
        values[test.group] = test.magnitude
        values[f"{test.group}_sigma"] = test.sigma
    estimate = result.estimate.get("intrinsics") or {}
    values.update({k: estimate.get(k) for k in ("fx", "fy", "cx", "cy")})
    values.update(elapsed_s=round(time.perf_counter() - started, 3), peak_rss_mb=round(_peak_rss_mb(), 1))
    return _row(outcome.recording, **values)


def check_task(recording: str, spec: Any) -> dict:
    """Check one recording (a Dask task): its summary row, never an exception."""
    from .commands.check import check_recording

    started = time.perf_counter()
    try:
        with local_copy(recording) as path:
            outcome = check_recording(path, spec)
        outcome = type(outcome)(recording, outcome.camera, outcome.result, outcome.frames)
        return check_row(outcome, started)
    except Exception as exc:  # the row reports it; the other recordings go on
        return _error_row(recording, exc, started)


# ----------------------------------------------------------------------------- calibrate


@dataclass(frozen=True)
class CalibrateSpec:
    """What ``camcal calibrate`` needs per recording in fleet mode (picklable).

    ``output_dir`` receives ``NAME.yaml`` (and ``NAME.json`` with ``report``).
    """

    output_dir: str
    report: bool = False
    params: str | None = None
    node_name: str = "camcal"
    overrides: dict = field(default_factory=dict)


def calibrate_recording(recording: str, name: str, spec: CalibrateSpec) -> dict:
    """Calibrate one local recording as ``camcal calibrate`` does; the summary row.

    Uses calibrate_bag's public steps (parameters, topics, feeding, report);
    raises what they raise. A failed quality gate is the verdict
    ``"rejected"`` with nothing written.
    """

    from .bag.reader import BagReader, RecordingError
    from .commands.calibrate_bag import (
        build_report,
        compare_with_truth,
        default_params_path,
        feed_recording,
        load_parameters,
        open_session,
        resolve_topics,
    )
    from .core.camera_yaml import CameraCalibration, write_camera_yaml
    from .core.errors import InsufficientDataError
    from .core.fileio import atomic_write
    from .report.schema import dumps

    params_path = Path(spec.params) if spec.params else default_params_path()
    config, node_params = load_parameters(params_path, dict(spec.overrides), spec.node_name)
    reader = BagReader(recording)
    transport, pose_type = str(node_params.get("image_transport", "raw")), str(node_params.get("pose_type", ""))
    image_topic, pose_topic = resolve_topics(reader.topics(), config, transport, pose_type)
    session = open_session(config, node_params)
    summary = feed_recording(session, reader, image_topic, pose_topic)
    if summary.images == 0:
        raise InsufficientDataError(f"no images on {image_topic}")
    solved = session.solve()
    result = solved.result
    values: dict[str, Any] = {
        "camera": config.camera_name,
        "n_views": len(result.views_used),
        "rms_px": result.rms_px,
        **{k: getattr(result.intrinsics, k) for k in ("fx", "fy", "cx", "cy")},
    }
    failed = session.check_gates(result)
    if failed:
        return _row(recording, verdict="rejected", exit_code=1, message="; ".join(failed), **values)
    out_dir = Path(spec.output_dir)
    yaml_path = out_dir / f"{name}.yaml"
    calibration = CameraCalibration.from_result(
        result, camera_name=config.camera_name, alpha=float(node_params.get("rectify_alpha", 0.0))
    )
    if spec.report:
        try:
            truth = reader.ground_truth()
        except RecordingError:
            truth = None
        comparison = compare_with_truth(result, truth) if truth is not None else None
        report = build_report(
            result,
            solved.views,
            summary,
            reader,
            config,
            truth,
            comparison,
            session.status(),
            solved.rejected_views,
        )
        atomic_write(out_dir / f"{name}.json", dumps(report))
    write_camera_yaml(yaml_path, calibration)
    return _row(
        recording,
        verdict="calibrated",
        exit_code=0,
        message=f"RMS {result.rms_px:.3f} px, {len(result.views_used)} views",
        output=str(yaml_path),
        **values,
    )


def calibrate_task(recording: str, name: str, spec: CalibrateSpec) -> dict:
    """Calibrate one recording (a Dask task): its summary row, never an exception."""
    started = time.perf_counter()
    try:
        with local_copy(recording) as path:
            row = calibrate_recording(path, name, spec)
        row.update(
            recording=recording, elapsed_s=round(time.perf_counter() - started, 3), peak_rss_mb=round(_peak_rss_mb(), 1)
        )
        return row
    except Exception as exc:  # the row reports it; the other recordings go on
        return _error_row(recording, exc, started)


def output_names(recordings: Sequence[str]) -> list[str]:
    """A distinct file stem per recording: its name, with parent folders prefixed
    where names repeat (``robot-1_night``, ``robot-2_night``)."""
    parts = [[p for p in r.split("://", 1)[-1].replace("\\", "/").split("/") if p] for r in recordings]
    stems = [[*p[:-1], Path(p[-1]).stem] if p else ["recording"] for p in parts]
    depth = 1
    while True:
        names = ["_".join(s[-depth:]) for s in stems]
        if len(set(names)) == len(names) or depth >= max(len(s) for s in stems):
            break
        depth += 1
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


# ----------------------------------------------------------------------------- running


def dask_available() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def run_tasks(
    task: Callable[..., dict],
    argument_lists: Sequence[tuple],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    on_row: Callable[[dict, int, int], None] | None = None,
    on_note: Callable[[str], None] | None = None,
) -> list[dict]:
    """Run ``task(*arguments)`` for every tuple, on Dask if installed; rows in input order.

    Parameters
    ----------
    task : callable
        Returns a summary row and never raises (:func:`check_task`, :func:`calibrate_task`).
    argument_lists : sequence of tuples
        One per recording; the first item is the recording.
    workers : int, optional
        Worker processes of the local cluster (default: the machine's cores).
    scheduler : str, optional
        Address of an existing Dask scheduler; ``workers`` is then ignored.
    on_row : callable, optional
        ``on_row(row, done, total)`` as each recording finishes (progress).
    on_note : callable, optional
        Receives one-line notes (no Dask, the cluster used).

    Raises
    ------
    ConfigurationError
        ``scheduler`` given without Dask installed, or not reachable.
    """
    total = len(argument_lists)
    rows: list[dict | None] = [None] * total
    if not dask_available():
        if scheduler:
            raise ConfigurationError(f"--scheduler {scheduler} needs Dask: `pip install camcal_ros[fleet]`")
        if on_note is not None:
            on_note(_NO_DASK)
        for i, arguments in enumerate(argument_lists):
            row = rows[i] = task(*arguments)
            if on_row is not None:
                on_row(row, i + 1, total)
        return [r for r in rows if r is not None]

    import logging

    from distributed import Client, LocalCluster, as_completed

    with contextlib.ExitStack() as stack:
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout="10s"))
            except (OSError, TimeoutError) as exc:
                raise ConfigurationError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
        else:
            n = max(1, int(workers or os.cpu_count() or 1))
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,  # the solver is single-threaded numpy; processes scale it
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(Client(cluster))
        if on_note is not None:
            n_workers = len(client.scheduler_info().get("workers", {}))
            on_note(f"Dask: {n_workers} workers at {client.scheduler.address}")
        futures = [client.submit(task, *arguments, pure=False) for arguments in argument_lists]
        index = {f.key: i for i, f in enumerate(futures)}
        done = 0
        for future in as_completed(futures):
            i = index[future.key]
            try:
                row = future.result()
            except Exception as exc:  # a worker died under it (memory, a crash): its row says so
                row = _error_row(str(argument_lists[i][0]), exc, time.perf_counter())
            rows[i] = row
            done += 1
            if on_row is not None:
                on_row(row, done, total)
            future.release()
    return [r for r in rows if r is not None]


def write_summary(rows: Sequence[dict], path: str | os.PathLike) -> Path:
    """Write the summary table: ``.csv``, or ``.parquet`` (pyarrow, else pandas).

    Raises
    ------
    ConfigurationError
        Another extension, or parquet without pyarrow/pandas.
    """
    path = Path(path)
    check_summary_path(path)
    columns = list(SUMMARY_COLUMNS)
    if path.suffix.lower() == ".csv":
        import io

        from .core.fileio import atomic_write

        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
        atomic_write(path, buffer.getvalue())
        return path
    table = {k: [row.get(k) for row in rows] for k in columns}
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table(table), path)
    except ImportError:
        import pandas as pd

        pd.DataFrame(table, columns=columns).to_parquet(path)
    return path


def check_summary_path(path: str | os.PathLike | None) -> None:
    """Refuse an unusable ``--summary`` before any recording runs."""
    if path is None:
        return
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return
    if suffix != ".parquet":
        raise ConfigurationError(f"--summary {path}: use a .csv or .parquet file name")
    for module in ("pyarrow", "pandas"):
        try:
            __import__(module)
            return
        except ImportError:
            continue
    raise ConfigurationError(f"--summary {path}: writing parquet needs pyarrow (`pip install pyarrow`); or write .csv")


# ----------------------------------------------------------------------------- commands


def add_fleet_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--scheduler`` and ``--summary`` on a subcommand's parser."""
    g = parser.add_argument_group("several recordings (Dask: pip install camcal_ros[fleet])")
    g.add_argument("--workers", type=int, help="worker processes of the local Dask cluster (default: cores)")
    g.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    g.add_argument("--summary", type=Path, help="one row per recording: results.csv or results.parquet")


def wants_fleet(args: argparse.Namespace) -> bool:
    """Whether the fleet options were given (fleet mode even for one recording)."""
    return any(getattr(args, k, None) for k in ("workers", "scheduler", "summary"))


def _printer(label: str):
    def on_row(row: dict, done: int, total: int) -> None:
        text = row.get("message") or row.get("error") or ""
        if not text.startswith(("consistent", "recalibrate", "cannot tell")):  # check messages say it already
            text = f"{row['verdict']}: {text}"
        print(f"{label}: [{done}/{total}] {row['recording']}: {text}", file=sys.stderr, flush=True)

    def on_note(text: str) -> None:
        print(f"{label}: {text}", file=sys.stderr, flush=True)

    return on_row, on_note


def _table(rows: Sequence[dict], columns: Sequence[str]) -> str:
    from .commands._console import format_table

    def cell(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return "-" if not math.isfinite(v) else f"{v:.3g}"
        return str(v)

    return format_table([[cell(r.get(c)) for c in columns] for r in rows], list(columns))


def run_check_many(recordings: Sequence[str], spec: Any, args: argparse.Namespace) -> int:
    """``camcal check`` over several recordings; exit 3 if any drifted, else 1 if any
    could not tell or failed, else 0."""
    check_summary_path(args.summary)
    on_row, on_note = _printer("camcal check")
    rows = run_tasks(
        check_task,
        [(r, spec) for r in recordings],
        workers=args.workers,
        scheduler=args.scheduler,
        on_row=on_row,
        on_note=on_note,
    )
    print(_table(rows, ("recording", "verdict", "n_views", "rms_px", "position_sigma", "focal_sigma", "message")))
    if args.summary:
        print(f"wrote {write_summary(rows, args.summary)}")
    codes = {r["exit_code"] for r in rows}
    return 3 if 3 in codes else (1 if codes - {0} else 0)


def calibrate_spec_from_args(args: argparse.Namespace) -> CalibrateSpec:
    """The fleet spec of ``camcal calibrate``'s arguments."""
    from .commands.calibrate_bag import overrides_from_args

    overrides = overrides_from_args(args)
    return CalibrateSpec(
        output_dir=str(args.output),
        report=bool(getattr(args, "report", None)),
        params=str(args.params) if getattr(args, "params", None) else None,
        node_name=getattr(args, "node_name", "camcal"),
        overrides=overrides,
    )


def run_calibrate_many(recordings: Sequence[str], args: argparse.Namespace) -> int:
    """``camcal calibrate`` over several recordings into the directory ``--output``;
    exit 1 if any failed or was rejected by a gate, else 0."""
    check_summary_path(getattr(args, "summary", None))
    spec = calibrate_spec_from_args(args)
    Path(spec.output_dir).mkdir(parents=True, exist_ok=True)
    on_row, on_note = _printer("camcal calibrate")
    names = output_names(recordings)
    rows = run_tasks(
        calibrate_task,
        [(r, n, spec) for r, n in zip(recordings, names)],
        workers=getattr(args, "workers", None),
        scheduler=getattr(args, "scheduler", None),
        on_row=on_row,
        on_note=on_note,
    )
    print(_table(rows, ("recording", "verdict", "n_views", "rms_px", "fx", "fy", "output", "error")))
    if getattr(args, "summary", None):
        print(f"wrote {write_summary(rows, args.summary)}")
    return 0 if all(r["exit_code"] == 0 for r in rows) else 1
