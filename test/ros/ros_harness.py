"""Real rclpy + Fast DDS on loopback for the ROS tests, isolated and hang-free.

Importing this module (``conftest.py`` does, before any test module) isolates
DDS for this test process:

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: discovery never leaves the machine;
* a random ``ROS_DOMAIN_ID`` in 1..100 (Fast DDS breaks above 232), so parallel
  test runs and a developer's live robot never see each other;
* ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: no shared-memory segments in /dev/shm
  that a killed run would leave behind;
* ``AMENT_PREFIX_PATH`` defaults to ``sys.prefix`` (the venv), without which
  ``ament_index_python`` raises.

Whether rclpy works is probed once in a child process (an uninstalled
``RMW_IMPLEMENTATION`` makes ``import rclpy`` exit the process, which would
take pytest down with it); :data:`ROS_UNAVAILABLE` holds the reason if not,
and :func:`require_ros` skips a test module with it.

Every wait has a timeout. Executors spin with ``spin_once`` under a stop flag
in a thread that is joined before the executor is shut down, because rclpy
9.1.2's ``Executor.shutdown()`` does not wait for callbacks in flight. The
executor is the node's own :class:`~camcal_ros.ros.executor.NodeExecutor` (as
``camcal_node`` spins it: input callbacks inline, the rest in a pool), whose
``shutdown`` waits for the pool before rclpy destroys its guard condition.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

#: Seconds a test waits for discovery, a message or a service before failing.
DEFAULT_TIMEOUT_S = 10.0


def _isolate_dds() -> None:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # Isolation, not test data: OS entropy so that two runs started in the same
    # second (CI retries, two developers) still get different domains.
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 100))
    os.environ["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)


def _probe_rclpy() -> str | None:
    """``None`` if ``import rclpy`` and a context init work in a child process, else why not."""
    code = "import rclpy; c = rclpy.Context(); rclpy.init(context=c); rclpy.shutdown(context=c)"
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    except subprocess.TimeoutExpired:
        return "rclpy probe timed out after 60 s"
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        return f"rclpy is not usable here (exit {proc.returncode}): {last}"
    return None


_isolate_dds()
ROS_UNAVAILABLE: str | None = _probe_rclpy()


def _rclpy_major() -> int:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return int(version("ros-rclpy").split(".")[0])
    except PackageNotFoundError:  # a source install of ROS: assume a current one
        return 99


#: The rclpy under test: 7 on Jazzy (LTS), 9 on Kilted.
RCLPY_MAJOR = _rclpy_major()
#: Whether a subscription's MessageInfo names the publisher (``publisher_gid``):
#: Kilted's does, Jazzy's (rclpy 7.1) carries only the sequence numbers.
MESSAGE_INFO_HAS_PUBLISHER_GID = RCLPY_MAJOR >= 8


def require_ros() -> None:
    """Skip the calling test module unless rclpy works (call at module level); fail under CAMCAL_REQUIRE_ROS."""
    if ROS_UNAVAILABLE:
        from availability import REQUIRE_ROS, skip_or_fail

        skip_or_fail(ROS_UNAVAILABLE, REQUIRE_ROS, module_level=True)  # a failure under CAMCAL_REQUIRE_ROS=1


def wait_for(
    predicate: Callable[[], Any],
    timeout_s: float = DEFAULT_TIMEOUT_S,
    what: str = "condition",
    interval_s: float = 0.01,
) -> Any:
    """Poll ``predicate`` until it returns a truthy value; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:.1f} s waiting for {what}")
        time.sleep(interval_s)


def wait_until_taken(node: Any, n_images: int, n_poses: int, timeout_s: float, poses: str = "poses") -> dict:
    """Wait until ``node``'s session has seen ``n_images`` frames and ``n_poses`` pose messages
    with nothing queued or pending (every message replayed reached the session); its status."""

    def done() -> bool:
        status = node.status()
        session = status["session"]
        return (
            session["frames_seen"] >= n_images
            and session["poses_received"] >= n_poses
            and status["queued_frames"] == 0
            and session["frames_pending"] == 0
        )

    wait_for(done, timeout_s=timeout_s, what=f"the node to take {n_images} images and {n_poses} {poses}")
    return node.status()


class RosHarness:
    """A fresh ``rclpy.Context`` with nodes spun by one multi-threaded executor in a thread.

    Use through the ``ros`` fixture; :meth:`close` runs at teardown.
    """

    def __init__(self, num_threads: int = 6) -> None:
        import rclpy

        from camcal_ros.ros.executor import NodeExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = NodeExecutor(num_threads=num_threads, context=self.context)
        self._nodes: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="ros-harness-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:
                if self._stop.is_set():
                    return
                raise

    def node(self, name: str, **kwargs):
        """A plain ``rclpy.node.Node`` in this context, spun by the harness."""
        from rclpy.node import Node

        return self.add(Node(name, context=self.context, **kwargs))

    def add(self, node):
        """Spin ``node`` (created with ``context=harness.context``) and destroy it at teardown."""
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node) -> None:
        """Stop spinning ``node`` and destroy it now (e.g. to restart a node mid-test)."""
        self.executor.remove_node(node)
        self._nodes.remove(node)
        node.destroy_node()

    def call(self, client, request, timeout_s: float = DEFAULT_TIMEOUT_S):
        """Call a service and return its response; fail the test on timeout."""
        if not client.wait_for_service(timeout_sec=timeout_s):
            pytest.fail(f"service {client.srv_name} not available after {timeout_s:.1f} s")
        return self.result(client.call_async(request), timeout_s, f"response of {client.srv_name}")

    def result(self, future, timeout_s: float = DEFAULT_TIMEOUT_S, what: str = "future"):
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout_s):
            pytest.fail(f"timed out after {timeout_s:.1f} s waiting for {what}")
        return future.result()

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(timeout=10.0)
        # The spin thread is gone; the pool threads finish what they run.
        self.executor.shutdown(timeout_sec=10.0)
        for node in reversed(self._nodes):
            node.destroy_node()
        self._nodes.clear()
        rclpy.try_shutdown(context=self.context)


class MessageCollector:
    """Subscription callback that stores messages and lets a test wait for them."""

    def __init__(self) -> None:
        self.messages: list = []
        self._lock = threading.Lock()

    def __call__(self, msg) -> None:
        with self._lock:
            self.messages.append(msg)

    @property
    def last(self):
        with self._lock:
            return self.messages[-1] if self.messages else None

    def count(self) -> int:
        with self._lock:
            return len(self.messages)

    def wait(self, count: int = 1, timeout_s: float = DEFAULT_TIMEOUT_S, what: str = "messages"):
        wait_for(lambda: self.count() >= count, timeout_s, f"{count} {what}")
        return self.last
