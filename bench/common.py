"""Shared plumbing for the benchmarks: run levels, the result record, timing, paths.

A benchmark module exposes ``run(config: BenchConfig) -> dict`` returning a
*result record* built with :class:`Result`; :mod:`bench.report` renders any
record generically, and the smoke test checks the record's shape.

Run levels
----------
``full``   the numbers that go into BENCHMARKS.md (``make bench``)
``quick``  CI-sized (``--quick``): same code paths, fewer trials, minutes not tens
``smoke``  what ``test/test_bench_smoke.py`` runs: a few seconds per benchmark, the
           output is checked for shape only (never for timings)
"""

from __future__ import annotations

import importlib
import json
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

REPO_ROOT = Path(__file__).resolve().parents[1]
LEVELS = ("smoke", "quick", "full")


def shared_data_dir() -> Path:
    """``../shared/data`` beside the repository, or ``$CAMCAL_SHARED_DATA`` (as test/conftest.py)."""
    env = os.environ.get("CAMCAL_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@dataclass(frozen=True)
class BenchConfig:
    """What one benchmark run may do.

    Attributes
    ----------
    level : str
        ``"smoke"``, ``"quick"`` or ``"full"``.
    out_dir : Path
        Where figures go (``out_dir / "figures"``) and scratch files (``out_dir / "work"``).
    seed : int
        Base seed; every random stream is derived from it, so a run is reproducible.
    install_peers : bool
        Allow installing mrcal from Debian if it is missing (needs root and apt).
    """

    level: str = "full"
    out_dir: Path = REPO_ROOT / "bench"
    seed: int = 20240611
    install_peers: bool = True

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {self.level!r}")
        object.__setattr__(self, "out_dir", Path(self.out_dir))

    @property
    def figures_dir(self) -> Path:
        path = self.out_dir / "figures"
        path.mkdir(parents=True, exist_ok=True)
        return path

    @property
    def work_dir(self) -> Path:
        """Scratch files (mrcal inputs, missed frames): kept out of the committed bench/ tree."""
        if self.out_dir.resolve() == (REPO_ROOT / "bench").resolve():
            path = REPO_ROOT / "out" / "bench-work"
        else:
            path = self.out_dir / "work"
        path.mkdir(parents=True, exist_ok=True)
        return path

    def pick(self, smoke, quick, full):
        """The value for this run level."""
        return {"smoke": smoke, "quick": quick, "full": full}[self.level]

    def command(self, name: str) -> str:
        """The command line that reproduces benchmark ``name`` at this level."""
        flag = {"smoke": " --smoke", "quick": " --quick", "full": ""}[self.level]
        return f"python -m bench.run_all{flag} --only {name}"


# --------------------------------------------------------------------------- result record


@dataclass
class Result:
    """Builder for one benchmark's result record (a JSON-able dict).

    Keys of the record: ``name``, ``title``, ``status`` (``ok``, ``partial`` when a
    part was skipped, ``skipped`` when nothing could run), ``level``, ``command``,
    ``elapsed_s``, ``notes`` (list of str), ``goals`` (list of dicts with ``goal``,
    ``target``, ``measured``, ``met``: True/False/None for not measured),
    ``tables`` (``title``, ``columns``, ``rows``, ``note``, ``command``),
    ``figures`` (``file`` relative to the figures dir, ``caption``, ``command``)
    and ``data`` (raw numbers).
    """

    name: str
    title: str
    config: BenchConfig
    notes: list = field(default_factory=list)
    goals: list = field(default_factory=list)
    tables: list = field(default_factory=list)
    figures: list = field(default_factory=list)
    data: dict = field(default_factory=dict)
    skipped_parts: list = field(default_factory=list)
    _t0: float = field(default_factory=time.perf_counter)

    def note(self, text: str) -> None:
        self.notes.append(str(text))

    def skip(self, part: str, reason: str) -> None:
        """Record that ``part`` did not run, and why (shown in the report)."""
        self.skipped_parts.append(part)
        self.note(f"**{part} skipped:** {reason}")

    def goal(self, goal: str, target: str, measured, met) -> None:
        self.goals.append({"goal": goal, "target": target, "measured": measured,
                           "met": None if met is None else bool(met)})

    def table(self, title: str, columns: list, rows: list, note: str = "") -> None:
        rows = [[_jsonable(v) for v in row] for row in rows]
        for row in rows:
            if len(row) != len(columns):
                raise ValueError(f"table {title!r}: row {row} has {len(row)} cells, expected {len(columns)}")
        self.tables.append({"title": title, "columns": list(columns), "rows": rows,
                            "note": note, "command": self.config.command(self.name)})

    def figure(self, file: str, caption: str) -> None:
        self.figures.append({"file": file, "caption": caption, "command": self.config.command(self.name)})

    def finish(self, ran_anything: bool = True) -> dict:
        if not ran_anything:
            status = "skipped"
        elif self.skipped_parts:
            status = "partial"
        else:
            status = "ok"
        return {
            "name": self.name,
            "title": self.title,
            "status": status,
            "level": self.config.level,
            "command": self.config.command(self.name),
            "elapsed_s": round(time.perf_counter() - self._t0, 2),
            "notes": self.notes,
            "goals": self.goals,
            "tables": self.tables,
            "figures": self.figures,
            "data": _jsonable(self.data),
        }


def _jsonable(value):
    """Numpy scalars/arrays to plain Python, non-finite floats to None (valid JSON)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        return _jsonable(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    return str(value)


def save_json(path: Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_jsonable(record), indent=1, sort_keys=False) + "\n", encoding="utf-8")
    tmp.replace(path)


# --------------------------------------------------------------------------- timing


def time_calls(fn: Callable[[], Any], reps: int) -> tuple[list[float], Any]:
    """Wall time (s) of ``reps`` calls of ``fn()``, and the last return value."""
    times = []
    out = None
    for _ in range(max(1, int(reps))):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def median(values) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(values) if values else float("nan")


def ratio(a, b) -> float:
    """``a / b``, NaN when either is missing or ``b`` is zero."""
    try:
        a = float(a)
        b = float(b)
    except (TypeError, ValueError):
        return float("nan")
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0.0:
        return float("nan")
    return a / b


# --------------------------------------------------------------------------- library probing


def optional_import(module: str):
    """Import ``module`` or return ``(None, reason)``; the library is being written
    concurrently, so a benchmark reports a missing part instead of failing."""
    try:
        return importlib.import_module(module), ""
    except Exception as exc:  # ImportError, or a half-written module raising anything
        return None, f"`{module}` is not importable yet ({type(exc).__name__}: {exc})"


def fmt(value, digits: int = 3) -> str:
    """Compact number formatting for tables (``—`` for missing)."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(v):
        return "—"
    if v == 0.0:
        return "0"
    mag = abs(v)
    if mag >= 10 ** digits or mag < 10 ** -(digits + 1):
        return f"{v:.{digits}g}" if mag < 1e6 else f"{v:.3e}"
    decimals = max(0, digits - 1 - int(math.floor(math.log10(mag))))
    return f"{v:.{decimals}f}"


# --------------------------------------------------------------------------- isolation


def _vm_size_bytes() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def run_isolated(fn: Callable[[], Any], timeout_s: float, extra_memory_gb: float = 6.0) -> tuple[str, Any]:
    """Run ``fn()`` in a forked child with a time and address-space limit.

    A solver that blows up (a dense SVD of a 40 000-row matrix, say) must cost one
    table cell, not the whole run: the child gets ``extra_memory_gb`` of address
    space beyond the parent's, so numpy raises MemoryError instead of waking the
    OOM killer, and it is killed after ``timeout_s``.

    Returns
    -------
    (status, value)
        ``("ok", fn())``, ``("error", message)``, ``("timeout", message)`` or
        ``("crashed", message)``. ``fn()``'s value must be picklable.
    """
    import multiprocessing
    import resource

    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    limit = _vm_size_bytes() + int(extra_memory_gb * 1024**3)

    def target():
        try:
            if limit > int(extra_memory_gb * 1024**3):
                resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            out = ("ok", fn())
        except BaseException as exc:  # report anything, including MemoryError, to the parent
            out = ("error", f"{type(exc).__name__}: {exc}"[:300])
        try:
            send.send(out)
        except Exception as exc:
            send.send(("error", f"result not picklable: {exc}"))

    proc = ctx.Process(target=target, daemon=True)
    proc.start()
    send.close()
    try:
        if receive.poll(timeout_s):
            try:
                status, value = receive.recv()
            except EOFError:
                status, value = "crashed", "the child process died without a result"
        else:
            status, value = "timeout", f"did not finish within {timeout_s:g} s"
    finally:
        proc.join(2.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
        receive.close()
    return status, value


def timed_reps(fn: Callable[[], Any], max_reps: int, budget_s: float, cpu: list | None = None) -> list[float]:
    """Wall times of up to ``max_reps`` calls, fewer when one call eats the budget
    (at least one call always runs). With ``cpu`` (a list), the process CPU time of
    each call is appended to it: less sensitive than wall time to other load on the machine."""
    times = []
    while len(times) < max(1, max_reps):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if cpu is not None:
            cpu.append(time.process_time() - c0)
        if sum(times) + times[-1] > budget_s:
            break
    return times
