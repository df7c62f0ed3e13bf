"""A fleet of recordings (camcal_ros.fleet): a local Dask cluster gives the serial verdicts, row by row.

52 tiny recordings (320x240, 3 key poses, one sample per pixel) made once per
module from 4 distinct ``camcal synth`` recordings -- the same camera twice, a
refocused one (fx +1 %), one of another board (nothing detected) -- copied 12
times each, plus 2 corrupt files and 2 missing paths: every verdict of the
check and the error rows. The serial reference runs each distinct recording in
this process; the copies are byte-identical, so their verdicts must be too.
"""

from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

import pytest

from camcal_ros import fleet
from camcal_ros.cli import main
from camcal_ros.commands.check import CheckSpec
from camcal_ros.core.errors import ConfigurationError, FileFormatError

SMALL = ["--resolution", "320x240", "--supersample", "1", "--motion-frames", "0"]
COPIES = 12


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    source = d / "source"
    source.mkdir()

    def synth(name, *extra):
        assert main(["synth", "--output", str(source / name), *SMALL, *extra]) == 0
        return source / name

    cal = synth("cal.mcap", "--views", "20", "--seed", "1")
    assert main(["calibrate", str(cal), "--output", str(d / "camera.yaml"), "--report", str(d / "report.json")]) == 0
    distinct = {
        "same_a": synth("same_a.mcap", "--views", "3", "--seed", "10"),
        "same_b": synth("same_b.mcap", "--views", "3", "--seed", "11"),
        "refocused": synth("refocused.mcap", "--views", "3", "--seed", "12", "--fx", "303"),
        "other_board": synth("other.mcap", "--views", "3", "--seed", "13", "--cols", "7", "--rows", "5"),
    }
    corrupt = source / "corrupt.mcap"
    corrupt.write_bytes(b"this is not an MCAP file" * 10)
    distinct["corrupt"] = corrupt
    robots = d / "robots"
    robots.mkdir()
    recordings, origin = [], {}
    for k in range(COPIES):
        for name, path in distinct.items():
            if name == "corrupt" and k >= 2:
                continue
            target = robots / f"robot-{k:02d}-{name}.mcap"
            shutil.copyfile(path, target)
            recordings.append(str(target))
            origin[str(target)] = name
    for k in range(2):
        missing = str(robots / f"robot-missing-{k}.mcap")
        recordings.append(missing)
        origin[missing] = "missing"
    distinct["missing"] = robots / "robot-missing-0.mcap"
    spec = CheckSpec(str(d / "camera.yaml"), str(d / "report.json"), min_views=3)
    return {"dir": d, "recordings": recordings, "origin": origin, "distinct": distinct, "spec": spec}


@pytest.fixture(scope="module")
def serial_verdicts(fleet_dir):
    """Verdict and message of each distinct recording, checked in this process."""
    out = {}
    for name, path in fleet_dir["distinct"].items():
        row = fleet.check_task(str(path), fleet_dir["spec"])
        out[name] = (row["verdict"], row["message"].replace(str(path), "<recording>"))
    assert {v for v, _ in out.values()} == {"consistent", "drift", "cannot_tell", "error"}
    return out


def _same_as_serial(rows, fleet_dir, serial_verdicts):
    for row in rows:
        verdict, message = serial_verdicts[fleet_dir["origin"][row["recording"]]]
        assert row["verdict"] == verdict, row
        if verdict != "error":  # error texts name the file
            assert row["message"] == message


def test_local_cluster_gives_the_serial_verdicts_streaming_rows(fleet_dir, serial_verdicts):
    pytest.importorskip("distributed", reason="the fleet extra (Dask) is installed by requirements/test.txt in .venv")
    recordings = fleet_dir["recordings"]
    assert len(recordings) >= 50
    seen, notes = [], []
    rows = fleet.run_tasks(
        fleet.check_task,
        [(r, fleet_dir["spec"]) for r in recordings],
        workers=2,
        on_row=lambda row, done, total: seen.append((done, total)),
        on_note=notes.append,
    )
    assert [r["recording"] for r in rows] == recordings  # the table keeps the input order
    assert seen == [(k, len(recordings)) for k in range(1, len(recordings) + 1)]  # one progress call per row
    assert any("2 workers" in n for n in notes)
    _same_as_serial(rows, fleet_dir, serial_verdicts)
    failed = [r for r in rows if r["verdict"] == "error"]
    assert len(failed) == 4 and all(r["error"] for r in failed)  # reported in their rows, the rest ran

    summary = fleet.write_summary(rows, fleet_dir["dir"] / "results.csv")
    with open(summary, newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(recordings)
    assert list(table[0]) == list(fleet.SUMMARY_COLUMNS)
    drift = next(t for t in table if t["verdict"] == "drift")
    assert max(float(drift["residuals_sigma"]), float(drift["focal_sigma"])) > 3 and "focal" in drift["message"]


def test_existing_scheduler_and_the_cli(fleet_dir, serial_verdicts, capsys):
    distributed = pytest.importorskip("distributed", reason="the fleet extra (Dask) is installed in .venv")
    subset = fleet_dir["dir"] / "subset"
    subset.mkdir(exist_ok=True)
    for r in fleet_dir["recordings"][:5]:
        shutil.copyfile(r, subset / Path(r).name)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        code = main(
            [
                "check",
                str(subset / "*.mcap"),
                "--calibration",
                fleet_dir["spec"].calibration,
                "--extrinsic",
                fleet_dir["spec"].extrinsic,
                "--min-views",
                "3",
                "--scheduler",
                cluster.scheduler_address,
                "--summary",
                str(subset / "summary.csv"),
            ]
        )
    assert code == 3  # the refocused camera drifted: the worst verdict wins
    err = capsys.readouterr().err
    assert "[5/5]" in err and "Dask: 2 workers" in err
    with open(subset / "summary.csv", newline="") as f:
        table = list(csv.DictReader(f))
    by_origin = {fleet_dir["origin"][str(subset.parent / "robots" / Path(t["recording"]).name)]: t for t in table}
    for name, row in by_origin.items():
        assert row["verdict"] == serial_verdicts[name][0]


def test_without_dask_runs_serially_and_says_how_to_parallelise(fleet_dir, serial_verdicts, monkeypatch):
    fsspec = pytest.importorskip("fsspec", reason="fsspec comes with the fleet extra")
    monkeypatch.setattr(fleet, "dask_available", lambda: False)
    memory = fsspec.filesystem("memory")
    for name in ("same_a", "refocused", "other_board"):
        memory.pipe(f"/fleet-test/{name}.mcap", Path(fleet_dir["distinct"][name]).read_bytes())
    recordings = fleet.expand_recordings(["memory://fleet-test/*.mcap"])
    assert len(recordings) == 3 and all(r.startswith("memory://") for r in recordings)
    notes = []
    rows = fleet.run_tasks(fleet.check_task, [(r, fleet_dir["spec"]) for r in recordings], on_note=notes.append)
    assert notes and "pip install camcal_ros[fleet]" in notes[0]
    for row in rows:
        name = Path(row["recording"]).stem
        assert row["verdict"] == serial_verdicts[name][0]
    with pytest.raises(ConfigurationError, match="needs Dask"):
        fleet.run_tasks(fleet.check_task, [], scheduler="tcp://127.0.0.1:1")
    memory.rm("/fleet-test", recursive=True)


def test_recordings_by_glob(fleet_dir):
    robots = fleet_dir["dir"] / "robots"
    by_glob = fleet.expand_recordings([str(robots / "robot-00-*.mcap"), str(robots / "robot-00-same_a.mcap")])
    assert [Path(p).name for p in by_glob] == sorted(p.name for p in robots.glob("robot-00-*.mcap"))
    with pytest.raises(FileFormatError, match="no recording matches"):
        fleet.expand_recordings([str(robots / "nothing-*.mcap")])


def test_a_folder_stands_for_the_recordings_in_it(fleet_dir, tmp_path):
    robots = fleet_dir["dir"] / "robots"
    assert fleet.expand_recordings([robots]) == sorted(str(p) for p in robots.glob("*.mcap"))
    bag = tmp_path / "nightly" / "robot-7" / "bag_0"  # a rosbag2 folder counts as one recording
    bag.mkdir(parents=True)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    shutil.copyfile(fleet_dir["distinct"]["same_a"], bag / "bag_0_0.mcap")
    shutil.copyfile(fleet_dir["distinct"]["same_a"], tmp_path / "nightly" / "robot-8.mcap")
    assert fleet.expand_recordings([tmp_path / "nightly"]) == [str(bag), str(tmp_path / "nightly" / "robot-8.mcap")]
    assert fleet.expand_recordings([bag]) == [str(bag)]
    missing = tmp_path / "nightly" / "robot-9.mcap"
    assert fleet.expand_recordings([missing]) == [str(missing)]  # kept: it fails in its own row
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileFormatError, match="no recording .* in"):
        fleet.expand_recordings([tmp_path / "empty"])


def test_recordings_by_file_url(fleet_dir):
    pytest.importorskip("fsspec", reason="fsspec comes with the fleet extra, installed in .venv")
    robots = fleet_dir["dir"] / "robots"
    by_url = fleet.expand_recordings([f"file://{robots}/robot-01-*.mcap"])
    assert len(by_url) == 5 and all(u.startswith("file://") for u in by_url)
    with pytest.raises(FileFormatError, match="no recording matches"):
        fleet.expand_recordings([f"file://{robots}/nothing-*.mcap"])


def test_summary_format_is_checked_before_any_work(fleet_dir):
    with pytest.raises(ConfigurationError, match=".csv or .parquet"):
        fleet.check_summary_path("results.xlsx")
    rows = [fleet.check_task(str(fleet_dir["distinct"]["same_a"]), fleet_dir["spec"])]
    try:
        import pyarrow.parquet as pq
    except ImportError:
        try:
            import pandas  # noqa: F401
        except ImportError:
            with pytest.raises(ConfigurationError, match="pyarrow"):
                fleet.write_summary(rows, fleet_dir["dir"] / "results.parquet")
            return
        pq = None
    path = fleet.write_summary(rows, fleet_dir["dir"] / "results.parquet")
    if pq is not None:
        assert pq.read_table(path).column("verdict").to_pylist() == ["consistent"]


def test_calibrate_many_writes_one_calibration_per_recording(fleet_dir, monkeypatch):
    monkeypatch.setattr(fleet, "dask_available", lambda: False)  # calibrations are slow; the cluster is tested above
    d = fleet_dir["dir"] / "calibrate"
    for robot in ("robot-1", "robot-2"):
        (d / robot).mkdir(parents=True)
        shutil.copyfile(fleet_dir["dir"] / "source" / "cal.mcap", d / robot / "night.mcap")
    recordings = [
        str(d / "robot-1" / "night.mcap"),
        str(d / "robot-2" / "night.mcap"),
        str(fleet_dir["distinct"]["corrupt"]),
    ]
    args = argparse.Namespace(
        output=d / "out", report=True, summary=d / "calibrations.csv", workers=None, scheduler=None
    )
    assert fleet.run_calibrate_many(recordings, args) == 1  # one recording failed
    assert (d / "out" / "robot-1_night.yaml").is_file() and (d / "out" / "robot-2_night.json").is_file()
    with open(d / "calibrations.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [t["verdict"] for t in table] == ["calibrated", "calibrated", "error"]
    assert table[0]["fx"] == table[1]["fx"]  # identical recordings, identical calibrations
    assert "corrupt" in table[2]["recording"] and table[2]["error"]


def test_camcal_calibrate_takes_several_recordings(fleet_dir, monkeypatch, capsys):
    """``camcal calibrate A B --output DIR``: one calibration per recording, as one would run them one by one."""
    monkeypatch.setattr(fleet, "dask_available", lambda: False)  # the cluster path is tested above
    d = fleet_dir["dir"] / "calibrate-cli"
    recordings = []
    for robot in ("robot-a", "robot-b"):
        (d / robot).mkdir(parents=True)
        recordings.append(d / robot / "night.mcap")
        shutil.copyfile(fleet_dir["dir"] / "source" / "cal.mcap", recordings[-1])
    out = d / "out"
    assert main(["calibrate", *map(str, recordings), "--output", str(out)]) == 0
    single = d / "single.yaml"
    assert main(["calibrate", str(recordings[0]), "--output", str(single)]) == 0  # one recording: a file, as before
    written = sorted(p.name for p in out.glob("*.yaml"))
    assert written == ["robot-a_night.yaml", "robot-b_night.yaml"]
    assert (out / "robot-a_night.yaml").read_text() == single.read_text()
