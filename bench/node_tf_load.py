"""What a robot's ``/tf`` costs the running node: a 6-joint arm at 500 Hz beside a 30 Hz camera.

Set-up: the node (``python -m camcal_ros.ros.node``) runs in its own process with
``pose_type: tf``, ``world_frame: world``, ``tracked_frame: tool0`` (reliable
subscriptions, so nothing waits for the ``auto`` QoS choice). A publisher
process (this module with ``--publish``, one DDS participant, as the drivers
are) publishes for ``seconds``:

* ``/camera/image_raw``: 640x480 mono8 at 30 Hz, a chessboard rendered by
  :mod:`camcal_ros.sim.render` at one pose (detected in every frame, so every
  image also costs a TF lookup), stamped 20 ms before the publish time so the
  ``/tf`` around it has arrived;
* with the arm on: ``/tf`` at 500 Hz, one ``TFMessage`` of the six joint edges
  of :class:`camcal_ros.sim.arm.Arm` (``base_link -> ... -> wrist_3_link``, joint
  angles swinging sinusoidally, transforms precomputed for a 1 s loop and
  stamped with the publish time), and latched on ``/tf_static`` ``world ->
  base_link`` and ``wrist_3_link -> tool0``, as robot_state_publisher does.

Measured: the node process's user+system CPU time (``/proc/PID/stat``) over
the streaming window, divided by its wall time: cores. The same node process
serves every repetition; "camera only" and "camera + arm" alternate, each
repetition in the opposite order to the last (the machine is shared and
loaded: interleaving spreads its drift over both), and the cost of ``/tf`` is
the median over repetitions of (camera + arm) - (camera only) from adjacent
runs. Without the arm the images wait for ``/tf`` (``pending_timeout_s``) and
are rejected; with it they are looked up and decided (duplicates of the one
board pose after the first few). What the node received is read back from
``~/status`` (``received``), so a run whose stream did not reach it is seen.

Usage: ``python -m bench.run_all --only node_tf_load`` writes
``bench/results/node_tf_load.json``; ``run(config)`` follows ``bench.common``.
"""

from __future__ import annotations

import json
import math
import os
import random
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from .common import REPO_ROOT, BenchConfig, Result, fmt

NAME = "node_tf_load"
IMAGE_TOPIC = "/camera/image_raw"
TF_HZ = 500.0
IMAGE_HZ = 30.0
IMAGE_LEAD_S = 0.02
#: The issue's budget for the /tf stream, cores.
BUDGET_CORES = 0.1


def _isolation_env(domain_id: int) -> dict:
    return {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(domain_id),
        "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
        "AMENT_PREFIX_PATH": os.environ.get("AMENT_PREFIX_PATH") or sys.prefix,
        "PYTHONUNBUFFERED": "1",
        "OPENBLAS_NUM_THREADS": "1",
    }


# --------------------------------------------------------------------------- the publisher process


def _board_image() -> np.ndarray:
    """(480, 640) uint8: the node's default 9x6 board (25 mm) 0.5 m in front of a 640x480 camera."""
    from camcal_ros.core.intrinsics import Distortion, Intrinsics
    from camcal_ros.core.targets import Chessboard
    from camcal_ros.core.transforms import make_transform, rodrigues_to_matrix
    from camcal_ros.sim.render import render_target

    board = Chessboard(cols=9, rows=6, square_size_m=0.025)
    centre = np.array([4.0, 2.5, 0.0]) * 0.025
    R = rodrigues_to_matrix([0.3, -0.2, 0.05])
    T_camera_target = make_transform(R, np.array([0.0, 0.0, 0.5]) - R @ centre)
    return render_target(
        board,
        Intrinsics(520.0, 520.0, 319.5, 239.5),
        Distortion("plumb_bob", (-0.1, 0.05, 0.0, 0.0, 0.0)),
        T_camera_target,
        (640, 480),
        blur_sigma_px=0.6,
        noise_sigma=1.0,
        rng=np.random.default_rng(1),
    )


def _arm_loop(n: int) -> np.ndarray:
    """(n, 6, 4, 4): the six joint transforms over one 1 s swing of every joint."""
    from camcal_ros.sim.arm import Arm

    arm = Arm()
    q0 = np.array([0.0, -1.2, 1.4, -1.7, -1.57, 0.0])
    phases = np.arange(6) * 0.7
    return np.stack([arm.joint_transforms(q0 + 0.3 * np.sin(2 * math.pi * k / n + phases)) for k in range(n)])


def publish_main(seconds: float, tf_hz: float) -> int:
    """``--publish``: wait for the node's subscriptions, print ``start``, stream, print ``end`` and the counts."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from camcal_ros.ros import conversions as conv
    from camcal_ros.ros.qos import STATIC_TF_QOS
    from camcal_ros.ros.tf_publisher import tf_message_type

    TFMessage = tf_message_type()
    rclpy.init()
    node = rclpy.create_node("bench_arm_camera")
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    images = node.create_publisher(Image, IMAGE_TOPIC, reliable)
    tf = node.create_publisher(TFMessage, "/tf", QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    tf_static = node.create_publisher(TFMessage, "/tf_static", STATIC_TF_QOS)
    image = _board_image()
    n_loop = int(TF_HZ)
    loop = _arm_loop(n_loop)
    from camcal_ros.sim.arm import LINK_FRAMES, TOOL_FRAME

    stamp0 = conv.ns_to_stamp(0)
    tf_static.publish(
        TFMessage(
            transforms=[
                conv.matrix_to_transform_stamped(np.eye(4), "world", LINK_FRAMES[0], stamp0),
                conv.matrix_to_transform_stamped(np.eye(4), LINK_FRAMES[-1], TOOL_FRAME, stamp0),
            ]
        )
    )
    # the node's /tf and image subscriptions are there before anything is timed
    deadline = time.monotonic() + 60.0
    while images.get_subscription_count() < 1 or (tf_hz > 0 and tf.get_subscription_count() < 1):
        if time.monotonic() > deadline:
            print("no subscriber", flush=True)
            return 1
        time.sleep(0.05)
    time.sleep(1.0)  # discovery settles both ways
    print("start", flush=True)
    t0 = time.monotonic()
    sent_images = sent_tf = 0
    next_image, next_tf = t0, t0
    end = t0 + seconds
    while True:
        now = time.monotonic()
        if now >= end:
            break
        if tf_hz > 0 and now >= next_tf:
            stamp = conv.ns_to_stamp(time.time_ns())
            joints = loop[sent_tf % n_loop]
            tf.publish(
                TFMessage(
                    transforms=[
                        conv.matrix_to_transform_stamped(joints[j], LINK_FRAMES[j], LINK_FRAMES[j + 1], stamp)
                        for j in range(6)
                    ]
                )
            )
            sent_tf += 1
            next_tf += 1.0 / tf_hz
        if now >= next_image:
            stamp = conv.ns_to_stamp(time.time_ns() - int(IMAGE_LEAD_S * 1e9))
            images.publish(conv.numpy_to_image(image, "mono8", "camera_optical_frame", stamp))
            sent_images += 1
            next_image += 1.0 / IMAGE_HZ
        wake = min(next_image, next_tf if tf_hz > 0 else next_image, end)
        delay = wake - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    wall = time.monotonic() - t0
    print("end", flush=True)
    print(json.dumps({"wall_s": wall, "images": sent_images, "tf": sent_tf}), flush=True)
    time.sleep(0.5)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def listen_main(raw: bool) -> int:
    """``--listen [raw]``: a do-nothing rclpy subscriber of ``/tf`` (the floor any Python consumer pays), until
    stdin closes; ``raw``: it takes the serialized bytes (``raw=True``), so no message object is built."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from camcal_ros.ros.tf_publisher import tf_message_type

    rclpy.init()
    node = rclpy.create_node("bench_bare_tf_listener" + ("_raw" if raw else ""))
    count = [0]

    def on_tf(_msg) -> None:
        count[0] += 1

    node.create_subscription(
        tf_message_type(), "/tf", on_tf, QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE), raw=raw
    )
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def wait_stdin() -> None:
        for _line in sys.stdin:
            print(count[0], flush=True)
        stop.set()

    threading.Thread(target=wait_stdin, daemon=True).start()
    print("ready", flush=True)
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _process_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


# --------------------------------------------------------------------------- the harness


class _StatusListener:
    """``/camcal/status`` in this process (the node's ``received`` counts)."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench_tf_status", context=self.context)
        self.last: dict = {}
        self._lock = threading.Lock()
        self.node.create_subscription(String, "/camcal/status", self._on_status, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_status(self, msg) -> None:
        with self._lock:
            self.last = json.loads(msg.data)

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.1)

    def received(self) -> dict:
        with self._lock:
            return dict(self.last.get("received") or {})

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _one_run(node, listener: _StatusListener, bares: list, seconds: float, tf_hz: float, env: dict) -> dict:
    """Stream once; the node's (and the bare /tf listener's) CPU over the window, and what the node received."""
    before = listener.received()
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.node_tf_load", "--publish", str(seconds), str(tf_hz)],
        env=env,
        cwd=str(REPO_ROOT),
        stdout=subprocess.PIPE,
        text=True,
        bufsize=1,
    )
    assert proc.stdout is not None
    try:
        line = proc.stdout.readline().strip()
        if line != "start":
            raise RuntimeError(f"the publisher did not start: {line!r}")
        cpu0, bare0, t0 = node.cpu_s(), [_process_cpu_s(b.pid) for b in bares], time.monotonic()
        line = proc.stdout.readline().strip()
        cpu1, bare1, t1 = node.cpu_s(), [_process_cpu_s(b.pid) for b in bares], time.monotonic()
        if line != "end":
            raise RuntimeError(f"the publisher ended early: {line!r}")
        sent = json.loads(proc.stdout.readline())
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
    time.sleep(2.0)  # the next ~/status (1 Hz) counts what arrived
    after = listener.received()
    return {
        "tf_hz": tf_hz,
        "cores": (cpu1 - cpu0) / (t1 - t0),
        "bare_listener_cores": (bare1[0] - bare0[0]) / (t1 - t0),
        "raw_listener_cores": (bare1[1] - bare0[1]) / (t1 - t0),
        "wall_s": t1 - t0,
        "sent": sent,
        "received_images": int(after.get("image", 0) or 0) - int(before.get("image", 0) or 0),
        "received_tf": int(after.get("tf", 0) or 0) - int(before.get("tf", 0) or 0),
    }


def run(config: BenchConfig) -> dict:
    res = Result(NAME, "Node CPU with a 6-joint arm's /tf at 500 Hz beside a 30 Hz camera (pose_type tf)", config)
    from camcal_ros.ros.tf_publisher import tf_message_type

    try:
        has_tf = tf_message_type() is not None
    except Exception as exc:  # rclpy itself missing
        res.skip("everything", f"rclpy is not importable: {exc}")
        return res.finish(ran_anything=False)
    if not has_tf:
        res.skip("everything", "tf2_msgs is not installed (scripts/build_tf2_msgs.sh VENV_DIR)")
        return res.finish(ran_anything=False)
    from .node_throughput import NodeProcess

    seconds = config.pick(4.0, 10.0, 20.0)
    reps = config.pick(1, 3, 5)
    domain_id = random.SystemRandom().randint(1, 100)  # isolation, not data: never seeded
    env = dict(os.environ, **_isolation_env(domain_id))
    saved = {k: os.environ.get(k) for k in _isolation_env(domain_id)}
    os.environ.update(_isolation_env(domain_id))  # this process's status listener joins the same domain
    work = Path(config.work_dir) / NAME
    work.mkdir(parents=True, exist_ok=True)
    params = {
        "mode": "known_pose",
        "pose_type": "tf",
        "world_frame": "world",
        "tracked_frame": "tool0",
        "image_topic": IMAGE_TOPIC,
        "image_reliability": "reliable",
        "pose_reliability": "reliable",
        "output_dir": str(work / "node"),
        "journal": False,
    }
    node = NodeProcess(params, env, work / "node.log")
    bares = [
        subprocess.Popen(
            [sys.executable, "-m", "bench.node_tf_load", "--listen", *extra],
            env=env,
            cwd=str(REPO_ROOT),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        for extra in ([], ["raw"])
    ]
    listener = None
    runs: list[dict] = []
    try:
        for bare in bares:
            assert bare.stdout is not None
            if bare.stdout.readline().strip() != "ready":
                raise RuntimeError("a bare /tf listener did not start")
        listener = _StatusListener()
        deadline = time.monotonic() + 60.0
        while not listener.last and time.monotonic() < deadline:
            time.sleep(0.1)
        if not listener.last:
            raise RuntimeError(f"the node published no ~/status: {node.log_tail()}")
        for rep in range(reps):
            order = (0.0, TF_HZ) if rep % 2 == 0 else (TF_HZ, 0.0)
            for tf_hz in order:
                runs.append({"rep": rep, **_one_run(node, listener, bares, seconds, tf_hz, env)})
    finally:
        if listener is not None:
            listener.close()
        node.stop()
        for bare in bares:
            if bare.stdin is not None:
                bare.stdin.close()
            try:
                bare.wait(timeout=10)
            except subprocess.TimeoutExpired:
                bare.kill()
                bare.wait(timeout=10)
            if bare.stdout is not None:
                bare.stdout.close()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

    camera = [r for r in runs if r["tf_hz"] == 0]
    arm = [r for r in runs if r["tf_hz"] > 0]
    costs = [a["cores"] - c["cores"] for a, c in zip(arm, camera)]  # same repetition: adjacent runs
    cost = statistics.median(costs)
    floors = [a["bare_listener_cores"] - c["bare_listener_cores"] for a, c in zip(arm, camera)]
    floor = statistics.median(floors)
    raw_floors = [a["raw_listener_cores"] - c["raw_listener_cores"] for a, c in zip(arm, camera)]
    raw_floor = statistics.median(raw_floors)
    res.data.update(
        {
            "runs": runs,
            "tf_cost_cores": costs,
            "bare_listener_tf_cost_cores": floors,
            "raw_listener_tf_cost_cores": raw_floors,
            "seconds_per_run": seconds,
            "repetitions": reps,
        }
    )
    res.goal(
        "the 500 Hz /tf stream of a 6-joint arm costs the node at most 0.1 core",
        f"<= {BUDGET_CORES} core",
        f"{cost:.3f} core (median of {reps} paired runs)",
        cost <= BUDGET_CORES,
    )
    rows = [
        [
            r["rep"],
            "camera + arm /tf" if r["tf_hz"] else "camera only",
            fmt(r["cores"], 3),
            fmt(r["bare_listener_cores"], 3),
            fmt(r["raw_listener_cores"], 3),
            r["sent"]["images"],
            r["received_images"],
            r["sent"]["tf"],
            r["received_tf"],
        ]
        for r in runs
    ]
    res.table(
        "Node process CPU (cores) per run, in the order run",
        [
            "rep",
            "stream",
            "node CPU, cores",
            "bare /tf listener CPU, cores",
            "raw /tf listener CPU, cores",
            "images sent",
            "images received",
            "/tf sent",
            "/tf received",
        ],
        rows,
    )
    res.note(
        f"The real node over Fast DDS on loopback in pose_type tf (world -> tool0 through the simulated UR10e's six "
        f"dynamic joint edges and two static ones), a 640x480 mono8 camera at {IMAGE_HZ:g} Hz showing a board "
        f"(detected in every frame, so each image also costs a TF lookup), and with the arm on, /tf at {TF_HZ:g} Hz "
        f"(one TFMessage of six transforms each). Node CPU is its user+system time over each {seconds:g} s "
        "streaming window (/proc), in cores."
    )
    res.note(
        f"The /tf stream costs the node {cost:.3f} core (median over {reps} repetitions of camera+arm minus camera "
        f"only; per repetition: {', '.join(f'{c:.3f}' for c in costs)}). The two runs of a repetition are adjacent "
        "and their order alternates between repetitions, because the machine is shared with other jobs and its load "
        "drifts; the integrator re-runs this on a quiet machine."
    )
    res.note(
        f"Reference in the same runs: a do-nothing rclpy subscriber of the same /tf (SingleThreadedExecutor, a "
        f"callback that counts) pays {floor:.3f} core for it (median of the same differences): what deserialising "
        "and dispatching 500 TFMessages a second costs any Python node, before the node stores or looks up anything. "
        f"The node's cost above that floor is {cost - floor:.3f} core. A second reference subscribes the same /tf "
        f"raw (serialized bytes, raw=True: no message object built) and still pays {raw_floor:.3f} core: that much "
        "is rclpy's executor and DDS delivering 500 messages a second, which no Python subscription avoids; "
        f"building the message objects adds {floor - raw_floor:.3f}. Taking /tf raw and decoding only what the "
        "buffer needs could save at most that; the 0.1-core goal needs /tf out of the Python executor (a C++ "
        "listener component, or a throttled /tf relay). Three subscribers (node, two references) share the "
        "publisher: on this loaded machine it sends somewhat fewer than 500 /tf a second (table)."
    )
    res.note(
        "Without the arm the node's images wait for /tf (pending_timeout_s) and are rejected; with it each is looked "
        "up, interpolated on all six edges, and decided. The ~/status 'received' counts show what reached the node."
    )
    return res.finish()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "--publish":
        return publish_main(float(argv[1]), float(argv[2]))
    if argv and argv[0] == "--listen":
        return listen_main(argv[1:] == ["raw"])
    from .common import save_json

    record = run(BenchConfig(level="quick" if "--quick" in argv else "full"))
    save_json(REPO_ROOT / "bench" / "results" / f"{NAME}.json", record)
    print(json.dumps(record["goals"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
