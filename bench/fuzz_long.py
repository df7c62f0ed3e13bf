"""Long fuzzing runs: the CI fuzz properties with 50x the examples, then coverage-guided atheris.

Usage::

    python -m bench.fuzz_long                          # hypothesis (long profile, 50x) + 60 s of atheris per target
    python -m bench.fuzz_long --factor 10 --no-atheris # a shorter random run
    python -m bench.fuzz_long --atheris-seconds 600    # longer coverage-guided runs
    python -m bench.fuzz_long --no-hypothesis --targets yaml journal
    python -m bench.fuzz_long --no-atheris

Hypothesis part: runs ``test/test_journal.py`` and ``test/test_fuzz_*.py`` with
``CAMCAL_FUZZ_PROFILE=long`` (random, ``--factor`` x the CI examples, shrinking),
so a failure comes with a minimal counterexample. With known bugs open, the
shrinking dominates: about 20 minutes at 50x on two cores.

Atheris part (only if ``import atheris`` works; it is not a dependency): one
libFuzzer process per target, our modules instrumented for coverage. An
exception outside the documented family does not stop the run: each distinct
one (type + raising line) is recorded with its input, so one run lists every
bug. Targets:

``image``    ``core.image_encoding.image_from_buffer`` + ``to_gray`` (CalibrationError only)
``yaml``     ``core.camera_yaml.parse_camera_yaml`` (FileFormatError only)
``journal``  ``bag.journal.parse_journal`` of a damaged valid journal (FileFormatError only; an
             exact prefix of the written views)
``mcap``     ``bag.reader.BagReader`` on a damaged valid recording (FileFormatError only)

Results: ``out/fuzz-long/report.json`` and, per target, ``out/fuzz-long/<target>/``
(corpus and crash inputs). Exit status 1 if anything failed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = REPO_ROOT / "out" / "fuzz-long"
TARGETS = ("image", "yaml", "journal", "mcap")
FUZZ_TESTS = ["test/test_journal.py", "test/test_fuzz_image_encoding.py", "test/test_fuzz_pose.py",
              "test/test_fuzz_camera_yaml.py", "test/test_fuzz_mcap_reader.py"]


# ----------------------------------------------------------------------------- hypothesis, long profile


def run_hypothesis(factor: int) -> dict:
    env = dict(os.environ, CAMCAL_FUZZ_PROFILE="long", CAMCAL_FUZZ_LONG_FACTOR=str(factor))
    start = time.monotonic()
    process = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *FUZZ_TESTS],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True,
    )
    lines = [line for line in process.stdout.splitlines() if line.strip()]
    summary = lines[-1] if lines else process.stderr.strip()[-200:]
    failed = [line.split(" - ")[0].removeprefix("FAILED ") for line in lines if line.startswith("FAILED ")]
    result = {"seconds": round(time.monotonic() - start, 1), "summary": summary, "failed": failed,
              "returncode": process.returncode}
    if process.returncode not in (0, 1):  # 1 = tests failed; anything else: pytest itself had a problem
        result["output_tail"] = (process.stdout[-3000:] + process.stderr[-3000:]).splitlines()
    return result


# ----------------------------------------------------------------------------- atheris targets (child process)


class _Findings:
    """Distinct undocumented exceptions of one target, written out as they are found."""

    def __init__(self, directory: Path):
        self.directory = directory
        self.path = directory / "findings.json"
        self.found: dict[str, dict] = {}

    def record(self, exc: BaseException, data: bytes) -> None:
        frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f"{Path(frame.filename).name}:{frame.lineno}" if frame else "?"
        signature = f"{type(exc).__name__} at {where}"
        if signature in self.found:
            self.found[signature]["count"] += 1
            return
        crash = self.directory / f"crash-{len(self.found):03d}.bin"
        crash.write_bytes(data)
        self.found[signature] = {"signature": signature, "message": str(exc)[:300], "input": crash.name, "count": 1}
        self.path.write_text(json.dumps(list(self.found.values()), indent=2))


def _image_target(findings: _Findings):
    import atheris

    with atheris.instrument_imports():
        from camcal_ros.core import image_encoding
        from camcal_ros.core.errors import CalibrationError
    names = sorted(image_encoding.ENCODINGS)

    def one_input(data: bytes) -> None:
        fdp = atheris.FuzzedDataProvider(data)
        encoding = names[fdp.ConsumeIntInRange(0, len(names) - 1)] if fdp.ConsumeBool() else fdp.ConsumeUnicode(12)
        width, height = fdp.ConsumeIntInRange(-2, 64), fdp.ConsumeIntInRange(-2, 64)
        step = fdp.ConsumeIntInRange(-2, 600) if fdp.ConsumeBool() else fdp.ConsumeInt(8)
        big = fdp.ConsumeBool()
        payload = fdp.ConsumeBytes(fdp.remaining_bytes())
        try:
            image = image_encoding.image_from_buffer(encoding, width, height, step, payload, big)
            image_encoding.to_gray(image, encoding)
            image_encoding.to_bgr(image, encoding)
        except CalibrationError:
            pass
        except Exception as exc:  # noqa: BLE001 - record, keep fuzzing
            findings.record(exc, data)

    return one_input


def _yaml_target(findings: _Findings):
    import atheris

    with atheris.instrument_imports():
        import yaml  # noqa: F401 - instrumented too: coverage of the parser guides the fuzzer

        from camcal_ros.core import camera_yaml
        from camcal_ros.core.errors import FileFormatError
    # seed the corpus with a valid file: mutations of it reach every check
    from camcal_ros.core.intrinsics import Distortion, Intrinsics

    seed = camera_yaml.format_camera_yaml(camera_yaml.CameraCalibration.from_intrinsics(
        Intrinsics(600.0, 601.0, 320.0, 240.0, 0.0), Distortion("plumb_bob", (-0.2, 0.05, 0.001, 0.0, 0.01)),
        (640, 480)))
    (findings.directory / "corpus" / "valid.yaml").write_text(seed)

    def one_input(data: bytes) -> None:
        text = data.decode("utf-8", errors="replace")
        try:
            camera_yaml.parse_camera_yaml(text)
        except FileFormatError as exc:
            if len(str(exc)) > 2000:
                findings.record(ValueError(f"{len(str(exc))}-character error message"), data)
        except Exception as exc:  # noqa: BLE001
            findings.record(exc, data)

    return one_input


def _seed_journal() -> tuple[bytes, list]:
    import tempfile

    import numpy as np

    from camcal_ros.bag.journal import JournalWriter, parse_journal
    from camcal_ros.core.observations import View

    rng = np.random.default_rng(0)
    views = [View(rng.normal(size=(5, 3)), rng.uniform(0, 640, (5, 2)), np.arange(5), (640, 480), i,
                  np.eye(4) if i % 2 else None, float(rng.uniform())) for i in range(6)]
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "seed.mcap"
        with JournalWriter(path, {"mode": "planar"}) as writer:
            for view in views:
                writer.append(view)
        data = path.read_bytes()
    return data, list(parse_journal(data).views)


def _journal_target(findings: _Findings):
    import atheris

    with atheris.instrument_imports():
        from camcal_ros.bag import journal
        from camcal_ros.core.errors import FileFormatError
    seed, written = _seed_journal()

    def same(a, b) -> bool:
        return (a.object_points.tobytes() == b.object_points.tobytes()
                and a.image_points.tobytes() == b.image_points.tobytes() and a.stamp_ns == b.stamp_ns)

    def one_input(data: bytes) -> None:
        fdp = atheris.FuzzedDataProvider(data)
        buffer = bytearray(seed)
        for _ in range(fdp.ConsumeIntInRange(1, 4)):
            offset = fdp.ConsumeIntInRange(0, len(buffer) - 1) if buffer else 0
            kind = fdp.ConsumeIntInRange(0, 3)
            if not buffer:
                break
            if kind == 0:
                buffer[offset] ^= 1 << fdp.ConsumeIntInRange(0, 7)
            elif kind == 1:
                del buffer[offset:]
            elif kind == 2:
                buffer[offset:offset] = fdp.ConsumeBytes(fdp.ConsumeIntInRange(1, 16))
            else:
                del buffer[offset : offset + fdp.ConsumeIntInRange(1, 16)]
        try:
            contents = journal.parse_journal(bytes(buffer))
        except FileFormatError:
            return
        except Exception as exc:  # noqa: BLE001
            findings.record(exc, bytes(buffer))
            return
        if len(contents.views) > len(written) or not all(same(a, b) for a, b in zip(contents.views, written)):
            findings.record(AssertionError("recovered views are not a prefix of the written ones"), bytes(buffer))

    return one_input


def _mcap_target(findings: _Findings):
    import atheris
    import tempfile

    import numpy as np

    with atheris.instrument_imports():
        from camcal_ros.bag.reader import BagReader
        from camcal_ros.core.errors import FileFormatError
    from camcal_ros.bag.messages import image_message, pose_stamped_message
    from camcal_ros.bag.writer import BagWriter

    directory = Path(tempfile.mkdtemp(prefix="camcal-fuzz-long-"))
    seed_path = directory / "seed.mcap"
    rng = np.random.default_rng(0)
    with BagWriter(seed_path, compression="zstd", chunk_size=700) as writer:
        writer.add_metadata("camcal.ground_truth", {"json": "{}"})
        writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        writer.add_topic("/target_pose", "geometry_msgs/msg/PoseStamped")
        for i in range(8):
            writer.write("/camera/image_raw", image_message(rng.integers(0, 256, (6, 8), dtype=np.uint8), 10**9 + i, "c"))
            writer.write("/target_pose", pose_stamped_message(np.eye(4), 10**9 + i, "world"))
    seed = seed_path.read_bytes()
    path = directory / "input.mcap"

    def one_input(data: bytes) -> None:
        fdp = atheris.FuzzedDataProvider(data)
        buffer = bytearray(seed)
        for _ in range(fdp.ConsumeIntInRange(1, 3)):
            offset = fdp.ConsumeIntInRange(0, len(buffer) - 1) if buffer else 0
            if not buffer:
                break
            if fdp.ConsumeBool():
                buffer[offset] = fdp.ConsumeIntInRange(0, 255)
            else:
                del buffer[offset:]
        path.write_bytes(bytes(buffer))
        try:
            for decoder in ("raw", "mcap_ros2"):
                reader = BagReader(path, decoder=decoder)
                reader.topics()
                reader.metadata()
                for _ in reader.messages():
                    pass
        except FileFormatError:
            pass
        except Exception as exc:  # noqa: BLE001
            findings.record(exc, bytes(buffer))

    return one_input


def atheris_child(target: str, seconds: int) -> None:
    """Entry point of one libFuzzer process (never returns: libFuzzer exits)."""
    import atheris

    directory = OUT_DIR / target
    (directory / "corpus").mkdir(parents=True, exist_ok=True)
    findings = _Findings(directory)
    findings.path.write_text("[]")
    one_input = {"image": _image_target, "yaml": _yaml_target, "journal": _journal_target,
                 "mcap": _mcap_target}[target](findings)
    atheris.Setup([sys.argv[0], f"-max_total_time={seconds}", "-rss_limit_mb=4096", "-timeout=20",
                   str(directory / "corpus")], one_input)
    atheris.Fuzz()


def run_atheris(targets, seconds: int) -> dict:
    results = {}
    for target in targets:
        start = time.monotonic()
        process = subprocess.run(
            [sys.executable, "-m", "bench.fuzz_long", "--atheris-child", target, "--atheris-seconds", str(seconds)],
            cwd=REPO_ROOT, capture_output=True, text=True,
        )
        findings_path = OUT_DIR / target / "findings.json"
        findings = json.loads(findings_path.read_text()) if findings_path.exists() else []
        tail = [line for line in process.stderr.splitlines() if line.startswith(("#", "Done", "=="))][-2:]
        results[target] = {"seconds": round(time.monotonic() - start, 1), "returncode": process.returncode,
                           "findings": findings, "libfuzzer": tail}
        if process.returncode not in (0,) and not findings:
            results[target]["stderr"] = process.stderr[-2000:]  # a crash libFuzzer caught itself (timeout, OOM)
    return results


# ----------------------------------------------------------------------------- main


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--no-hypothesis", action="store_true", help="skip the long hypothesis run")
    parser.add_argument("--no-atheris", action="store_true", help="skip atheris")
    parser.add_argument("--targets", nargs="+", choices=TARGETS, default=list(TARGETS))
    parser.add_argument("--factor", type=int, default=50, help="hypothesis examples per CI example")
    parser.add_argument("--atheris-seconds", type=int, default=60, help="per target")
    parser.add_argument("--atheris-child", choices=TARGETS, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.atheris_child:
        atheris_child(args.atheris_child, args.atheris_seconds)
        return 0

    OUT_DIR.mkdir(parents=True, exist_ok=True)
    report: dict = {}
    failed = False
    if not args.no_hypothesis:
        print("hypothesis, long profile ...", flush=True)
        report["hypothesis"] = run_hypothesis(args.factor)
        print(f"  {report['hypothesis']['summary']} ({report['hypothesis']['seconds']} s)")
        for name in report["hypothesis"]["failed"]:
            print(f"  FAILED {name}")
        failed |= report["hypothesis"]["returncode"] != 0
    if not args.no_atheris:
        try:
            import atheris  # noqa: F401
        except ImportError:
            report["atheris"] = "not installed (pip install atheris); skipped"
            print("atheris not installed; skipped")
        else:
            print(f"atheris, {args.atheris_seconds} s per target ...", flush=True)
            report["atheris"] = run_atheris(args.targets, args.atheris_seconds)
            for target, result in report["atheris"].items():
                status = f"{len(result['findings'])} distinct findings" if result["findings"] else "no findings"
                print(f"  {target}: {status} ({result['seconds']} s) {' | '.join(result['libfuzzer'])}")
                for finding in result["findings"]:
                    print(f"    {finding['signature']} x{finding['count']}: {finding['message'][:120]}")
                failed |= bool(result["findings"]) or result["returncode"] != 0
    (OUT_DIR / "report.json").write_text(json.dumps(report, indent=2))
    print(f"report: {OUT_DIR / 'report.json'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
