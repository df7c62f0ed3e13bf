"""Soak: the node for minutes on a looped recording, calibrating periodically (not a test).

The node (``python -m camcal_ros.ros.node``, its own process, the shipped
``config/camcal.yaml``: known_pose mode, 9x6 chessboard) receives
``data/demo.mcap`` replayed in a loop by :class:`camcal_ros.commands.replay.BagPlayer`
(recorded CDR bytes, recorded header stamps), sped up so images arrive at
``--rate`` Hz; poses are sped up alike. At every restart of the loop the stamps
jump back: the node counts a ``time_jump``, clears its pose buffer and waiting
frames and keeps its views, as for ``ros2 bag play --loop``. The same images
come again, so view selection rejects them as duplicates: after the first pass
the accepted view set stops growing and every later calibration must give the
same K and D. ``/camcal/calibrate`` is called every ``--calibrate-every`` s.

Measured: the node stays alive; its RSS (``/proc/<pid>/status`` VmRSS) every
``--sample-every`` s; every calibration (Trigger response, latched
``/camcal/camera_info`` K and D); the ``~/status`` counters. DDS is isolated as
the tests are (``test/ros/ros_harness.py``: localhost discovery, a random domain
1..100, UDPv4 only). Prints a summary and writes ``bench/results/soak.json``.

    AMENT_PREFIX_PATH=.venv .venv/bin/python -m bench.soak --minutes 10 --rate 30 --calibrate-every 30
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
_TEST_ROS = REPO_ROOT / "test" / "ros"
BAG = REPO_ROOT / "data" / "demo.mcap"
PARAMS = REPO_ROOT / "config" / "camcal.yaml"
RESULTS = REPO_ROOT / "bench" / "results" / "soak.json"
IMAGE_TOPIC = "/camera/image_raw"
#: Bounded waits (seconds).
START_TIMEOUT_S = 60.0
CALIBRATE_TIMEOUT_S = 120.0
DRAIN_TIMEOUT_S = 30.0


def _wait(predicate, timeout_s: float, interval_s: float = 0.05):
    """``predicate()``'s first truthy value, or None after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(interval_s)


def _rss_bytes(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _image_fps(path: Path) -> float:
    from camcal_ros.bag.reader import BagReader

    stamps = [m.log_time_ns for m in BagReader(path, decoder="raw").messages([IMAGE_TOPIC])]
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)


def counter_identity(status: dict) -> dict:
    """The frame accounting the soak checks, from one ``~/status``.

    Every image the node took (session ``frames_seen``) ends as exactly one of:
    an accepted view, a rejection (session ``rejected`` reasons) or still
    waiting for a pose (``frames_pending``); the accepted views are
    ``views_by_size`` summed (views are never removed without ``/reset``).
    Frames the node's queue dropped (``dropped_frames``, which must equal the
    session's ``frames_dropped``) never reach the session, so the images the
    node received are ``frames_seen + frames_dropped`` plus those it refused
    before decoding (node ``rejected`` ``image.*``).
    """
    session = status["session"]
    views = int(sum(session["views_by_size"].values()))
    rejected = int(sum(session["rejected"].values()))
    accounted = views + rejected + session["frames_pending"]
    image_refused = int(sum(n for k, n in status["rejected"].items() if k.startswith("image.")))
    return {
        "frames_seen": session["frames_seen"],
        "views": views,
        "rejected": rejected,
        "rejected_by_reason": session["rejected"],
        "frames_dropped": session["frames_dropped"],
        "frames_pending": session["frames_pending"],
        "frames_seen_equals_views_plus_rejected_plus_pending": session["frames_seen"] == accounted,
        "images_received": session["frames_seen"] + session["frames_dropped"] + image_refused,
        "node_dropped_equals_session_dropped": status["dropped_frames"] == session["frames_dropped"],
        "node_rejected": status["rejected"],
        "time_jumps": status["time_jumps"],
        "lost": status["lost"],
        "qos": status["qos"],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="soak duration (default 10)")
    parser.add_argument("--rate", type=float, default=30.0, help="images per second (default 30)")
    parser.add_argument("--calibrate-every", type=float, default=30.0, help="seconds between /calibrate calls")
    parser.add_argument("--sample-every", type=float, default=2.0, help="seconds between RSS samples")
    parser.add_argument("--warm-up", type=float, default=60.0,
                        help="seconds excluded from the RSS drift figure (default 60, capped at a third of the run)")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    sys.path.insert(0, str(_TEST_ROS))
    import ros_harness  # isolates DDS before rclpy starts

    if ros_harness.ROS_UNAVAILABLE:
        print(f"skipped: {ros_harness.ROS_UNAVAILABLE}")
        return 1
    import fault_harness
    from sensor_msgs.msg import CameraInfo
    from std_srvs.srv import Trigger

    from camcal_ros.commands.replay import BagPlayer
    from camcal_ros.ros.qos import LATCHED_QOS

    duration_s = 60.0 * args.minutes
    fps = _image_fps(BAG)
    speed = args.rate / fps
    harness = ros_harness.RosHarness()
    status = fault_harness.StatusListener(harness, "soak_status")
    client_node = harness.node("soak_client")
    infos = ros_harness.MessageCollector()
    client_node.create_subscription(CameraInfo, "/camcal/camera_info", infos, LATCHED_QOS)
    calibrate = client_node.create_client(Trigger, "/camcal/calibrate")
    player = BagPlayer(harness.node("soak_player"), BAG)
    published = {"images": 0, "messages": 0, "loops": 0}

    def on_publish(p) -> None:
        published["messages"] += 1
        published["loops"] = p.loop + 1
        if p.topic == IMAGE_TOPIC:
            published["images"] += 1

    result: dict = {"config": {"minutes": args.minutes, "rate_hz": args.rate, "calibrate_every_s": args.calibrate_every,
                               "bag": str(BAG.relative_to(REPO_ROOT)), "bag_image_fps": round(fps, 3),
                               "replay_speed": round(speed, 3), "params": str(PARAMS.relative_to(REPO_ROOT)),
                               "domain_id": int(__import__("os").environ["ROS_DOMAIN_ID"])}}
    calibrations: list[dict] = []
    samples: list[tuple[float, int]] = []
    crash = None
    with tempfile.TemporaryDirectory(prefix="camcal-soak-") as tmp:
        tmp_path = Path(tmp)
        node = fault_harness.NodeProcess(PARAMS, {"output_dir": tmp_path / "out", "journal": False},
                                         tmp_path / "node.log")
        stop = threading.Event()
        replay_thread = None
        try:
            if not _wait(lambda: player.publishers[IMAGE_TOPIC].get_subscription_count() > 0 and status.last,
                         START_TIMEOUT_S):
                raise RuntimeError(f"the node did not subscribe within {START_TIMEOUT_S:g} s:\n{node.output()[-3000:]}")
            if not calibrate.wait_for_service(timeout_sec=START_TIMEOUT_S):
                raise RuntimeError("/camcal/calibrate not available")
            time.sleep(1.0)  # pose subscription discovery too
            start = time.monotonic()
            replay_stats: dict = {}

            def replay() -> None:
                replay_stats["stats"] = player.play(rate=speed, loop=True, stop_event=stop, on_publish=on_publish)

            replay_thread = threading.Thread(target=replay, name="soak-replay", daemon=True)
            replay_thread.start()
            next_sample, next_calibration = start, start + args.calibrate_every
            while True:
                now = time.monotonic()
                if now - start >= duration_s:
                    break
                if not node.alive():
                    crash = f"node exited with code {node.proc.returncode} at t={now - start:.1f} s"
                    break
                if now >= next_sample:
                    rss = _rss_bytes(node.pid)
                    if rss is not None:
                        last = status.last
                        samples.append((now - start, rss, last["session"]["views_accepted"] if last else None))
                    next_sample += args.sample_every
                if now >= next_calibration:
                    next_calibration += args.calibrate_every
                    calibrations.append(_calibrate(calibrate, infos, status, now - start))
                    c = calibrations[-1]
                    print(f"t={c['t_s']:6.1f} s  calibrate: {c['success']} views={c['views']} "
                          f"rss={samples[-1][1] / 2**20:.0f} MB  {c['message'][:110]}", flush=True)
                time.sleep(0.1)
            elapsed = time.monotonic() - start
            stop.set()
            replay_thread.join(timeout=10.0)
            since = status.count()
            final = _wait(lambda: next((s for s in status.history[since:]
                                        if s["queued_frames"] == 0 and s["session"]["frames_pending"] == 0), None),
                          DRAIN_TIMEOUT_S) or status.last
            alive_at_end = node.alive()
            if alive_at_end:
                samples.append((time.monotonic() - start, _rss_bytes(node.pid) or 0,
                                final["session"]["views_accepted"] if final else None))
                exit_code = node.interrupt(timeout_s=20.0)
            else:
                exit_code = node.proc.returncode
                crash = crash or f"node exited with code {exit_code}"
        finally:
            stop.set()
            if replay_thread is not None:
                replay_thread.join(timeout=10.0)
            node_log = node.output()
            node.close()
            player.close()
            harness.close()

    result.update(_summarise(args, elapsed, published, replay_stats.get("stats"), final, calibrations, samples,
                             crash, alive_at_end, exit_code, duration_s))
    result["node_log_tail"] = node_log[-2000:].splitlines()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    _print(result)
    print(f"written {args.output}")
    return 0 if crash is None and result["calibrations"]["identical_after_stable"] is not False else 1


def _calibrate(client, infos, status, t_s: float) -> dict:
    from std_srvs.srv import Trigger

    before_status = status.last
    n_info = infos.count()
    start = time.monotonic()
    future = client.call_async(Trigger.Request())
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(CALIBRATE_TIMEOUT_S):
        return {"t_s": round(t_s, 1), "success": False, "message": f"no response within {CALIBRATE_TIMEOUT_S:g} s",
                "views": before_status["session"]["views_accepted"] if before_status else None, "timeout": True}
    response = future.result()
    seconds = time.monotonic() - start
    entry = {"t_s": round(t_s, 1), "success": bool(response.success), "message": response.message,
             "seconds": round(seconds, 2),
             "views": before_status["session"]["views_accepted"] if before_status else None}
    used = re.search(r"(\d+) views? used", response.message)
    entry["views_used"] = int(used.group(1)) if used else None
    if response.success:
        # the new calibration is published latched before the response; give DDS a moment
        info = _wait(lambda: infos.last if infos.count() > n_info else None, 5.0)
        if info is not None:
            entry["K"] = [float(v) for v in info.k]
            entry["D"] = [float(v) for v in info.d]
        # the status after the call says how many views the solver used
        last = _wait(lambda: status.last if status.last and status.last.get("last_calibration")
                     and not status.last["calibrating"] else None, 5.0)
        if last is not None:
            entry["views"] = last["session"]["views_accepted"]
            entry["rms_px"] = last["last_calibration"]["rms_px"]
    return entry


def _summarise(args, elapsed, published, stats, final, calibrations, samples, crash, alive_at_end, exit_code,
               duration_s) -> dict:
    warm = min(args.warm_up, duration_s / 3.0)
    after = [r for t, r, _ in samples if t >= warm] or [r for _, r, _ in samples]
    mb = 1.0 / 2**20
    identity = counter_identity(final) if final else None
    # calibrations with the final view count (the view set stopped growing): their K, D must agree
    good = [c for c in calibrations if c.get("success") and "K" in c]
    # views only grow (no /reset), so an equal count of views used is the same view set
    stable = [c for c in good if c["views_used"] == good[-1]["views_used"]] if good else []
    if len(stable) >= 2:
        K = np.array([c["K"] for c in stable])
        D = np.array([c["D"] for c in stable])
        dK, dD = float(np.max(np.abs(K - K[0]))), float(np.max(np.abs(D - D[0])))
        identical = dK == 0.0 and dD == 0.0
    else:
        dK = dD = None
        identical = None
    seen = final["session"]["frames_seen"] if final else None
    return {
        "duration_s": round(elapsed, 1),
        "crash": crash or "none",
        "alive_at_end": alive_at_end,
        "sigint_exit_code": exit_code,
        "published": {"images": published["images"], "messages": published["messages"], "loops": published["loops"],
                      "image_rate_hz": round(published["images"] / elapsed, 2) if elapsed else None,
                      "max_lag_behind_schedule_ms": round(1e3 * stats.max_lag_s, 1) if stats else None},
        "node": {"frames_seen": seen,
                 "frames_detected": final["session"]["frames_detected"] if final else None,
                 "views": identity["views"] if identity else None,
                 "dropped_frames": final["dropped_frames"] if final else None,
                 "not_received": published["images"] - identity["images_received"] if identity else None,
                 "counters": identity},
        "calibrations": {"count": len(calibrations), "succeeded": len(good),
                         "views_per_calibration": [c["views"] for c in calibrations],
                         "stable_view_count": stable[0]["views_used"] if stable else None,
                         "views_used_per_calibration": [c.get("views_used") for c in calibrations],
                         "stable_calibrations": len(stable),
                         "max_abs_diff_K_after_stable": dK, "max_abs_diff_D_after_stable": dD,
                         "identical_after_stable": identical,
                         "max_seconds": max((c.get("seconds", 0.0) for c in calibrations), default=None),
                         "all": calibrations},
        "rss_mb": {"first": round(samples[0][1] * mb, 1) if samples else None,
                   "last": round(samples[-1][1] * mb, 1) if samples else None,
                   "max": round(max(r for _, r, _ in samples) * mb, 1) if samples else None,
                   "warm_up_s": warm,
                   "after_warm_up_first": round(after[0] * mb, 1) if after else None,
                   "after_warm_up_last": round(after[-1] * mb, 1) if after else None,
                   "after_warm_up_max_minus_min": round((max(after) - min(after)) * mb, 1) if after else None,
                   "samples_t_s_rss_mb_views": [[round(t, 1), round(r * mb, 1), v] for t, r, v in samples]},
    }


def _print(r: dict) -> None:
    p, n, c, m = r["published"], r["node"], r["calibrations"], r["rss_mb"]
    print(f"soak: {r['duration_s']:.0f} s, crash: {r['crash']}, SIGINT exit {r['sigint_exit_code']}")
    print(f"published {p['images']} images ({p['image_rate_hz']} Hz) in {p['loops']} passes of the bag, "
          f"{p['messages']} messages; largest lag {p['max_lag_behind_schedule_ms']} ms")
    print(f"node: {n['frames_seen']} frames seen, {n['frames_detected']} detected, {n['views']} views, "
          f"{n['dropped_frames']} dropped by its queue, {n['not_received']} not received")
    if n["counters"]:
        k = n["counters"]
        print(f"  frames_seen {k['frames_seen']} = views {k['views']} + rejected {k['rejected']} + pending "
              f"{k['frames_pending']}: {k['frames_seen_equals_views_plus_rejected_plus_pending']}; "
              f"received {k['images_received']} = seen + dropped {k['frames_dropped']} + refused; node dropped = session "
              f"dropped: {k['node_dropped_equals_session_dropped']}; time_jumps {k['time_jumps']}")
        print(f"  rejected by reason {k['rejected_by_reason']}; node-level {k['node_rejected']}")
    print(f"calibrations: {c['count']} ({c['succeeded']} succeeded, longest {c['max_seconds']} s), views "
          f"{c['views_per_calibration']} (used {c['views_used_per_calibration']}); {c['stable_calibrations']} at the stable count {c['stable_view_count']}: "
          f"max |dK| {c['max_abs_diff_K_after_stable']}, max |dD| {c['max_abs_diff_D_after_stable']}, "
          f"identical: {c['identical_after_stable']}")
    print(f"RSS: first {m['first']} MB, last {m['last']} MB, max {m['max']} MB; after {m['warm_up_s']:g} s warm-up "
          f"{m['after_warm_up_first']} -> {m['after_warm_up_last']} MB, max-min {m['after_warm_up_max_minus_min']} MB")


if __name__ == "__main__":
    sys.exit(main())
