"""Helpers of the node fault tests: the node in its own process, its ``~/status``, a camera.

* :class:`NodeProcess` runs ``python -m camcal_ros.ros.node`` with a params file,
  so a test can ``SIGKILL`` it (a crash, a power cut of the process) and start
  it again, and read its memory from ``/proc``. The child inherits this test
  process's DDS isolation (``ros_harness``: localhost discovery, a random domain).
* :class:`StatusListener` keeps the ``~/status`` JSON a node publishes, the only
  view a test has of a node in another process.
* :class:`Camera` publishes images and tracked poses as a camera driver and a
  motion-capture system would, and pre-serialized images for bursts.

Every wait has a timeout (``ros_harness.wait_for``).
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import pytest
import yaml

import ros_harness

REPO_ROOT = Path(__file__).resolve().parents[2]
NODE_NAME = "camcal"
STATUS_TOPIC = "/camcal/status"
#: A node process needs this long to import, start DDS and be discovered (measured: 2-4 s).
START_TIMEOUT_S = 60.0


def write_params(path: Path, params: dict[str, Any]) -> Path:
    """A ROS 2 params file for the node (``camcal: ros__parameters: ...``).

    :class:`Camera` publishes isolated stills (1 s apart by default), so unless the
    test says otherwise the stillness check (``selection.motion_window_s``) is off.
    """
    params = dict(params)
    params["selection"] = {"motion_window_s": 0.0, **params.get("selection", {})}
    path.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": params}}, sort_keys=False))
    return path


class NodeProcess:
    """``camcal_node`` as a separate process; always ended by :meth:`close` (use as a context manager).

    Parameters
    ----------
    params_file : Path
        ``--params-file``.
    overrides : dict
        ``-p name:=value`` after the file (they win).
    log_path : Path
        The process's stdout and stderr (rclpy logs to stderr).
    """

    def __init__(self, params_file: Path, overrides: dict[str, Any], log_path: Path) -> None:
        command = [sys.executable, "-m", "camcal_ros.ros.node", "--ros-args", "--params-file", str(params_file)]
        for name, value in overrides.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            command += ["-p", f"{name}:={text}"]
        self.log_path = log_path
        self._log = open(log_path, "w", encoding="utf-8")
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        self.proc = subprocess.Popen(command, cwd=REPO_ROOT, stdout=self._log, stderr=subprocess.STDOUT, env=env)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def rss_bytes(self) -> int:
        """Resident memory of the process (``VmRSS``), bytes."""
        for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
        raise AssertionError("no VmRSS in /proc/<pid>/status")

    def kill(self) -> None:
        """SIGKILL: no handler, no flush, no destructor runs (a crash)."""
        self.proc.kill()
        self.proc.wait(timeout=ros_harness.DEFAULT_TIMEOUT_S)

    def interrupt(self, timeout_s: float = 20.0) -> int:
        """SIGINT (Ctrl-C, what a launch system sends first); the exit code."""
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=ros_harness.DEFAULT_TIMEOUT_S)
            pytest.fail(f"the node did not stop within {timeout_s:g} s of SIGINT:\n{self.output()[-3000:]}")

    def close(self) -> None:
        if self.alive():
            self.kill()
        self._log.close()

    def __enter__(self) -> "NodeProcess":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class StatusListener:
    """The latest ``~/status`` (parsed JSON) of the node, and every one received."""

    def __init__(self, ros, name: str, topic: str = STATUS_TOPIC) -> None:
        from std_msgs.msg import String

        from camcal_ros.ros.qos import STATUS_QOS

        self._lock = threading.Lock()
        self.history: list[dict] = []
        ros.node(name).create_subscription(String, topic, self._on_status, STATUS_QOS)

    def _on_status(self, msg) -> None:
        status = json.loads(msg.data)
        with self._lock:
            self.history.append(status)

    @property
    def last(self) -> Optional[dict]:
        with self._lock:
            return self.history[-1] if self.history else None

    def wait(self, predicate: Callable[[dict], Any], what: str, timeout_s: float = ros_harness.DEFAULT_TIMEOUT_S,
             since: int = 0) -> dict:
        """The first status from index ``since`` on for which ``predicate`` is true (fail after ``timeout_s``)."""
        def found():
            with self._lock:
                for status in self.history[since:]:
                    if predicate(status):
                        return status
            return None

        return ros_harness.wait_for(found, timeout_s, what)

    def count(self) -> int:
        with self._lock:
            return len(self.history)


class Camera:
    """Publishes images (mono8) and tracked poses with stamps that increase, as a live rig does.

    Parameters
    ----------
    ros : RosHarness
    image_topic, pose_topic : str
        ``pose_topic`` "" for planar mode.
    name : str
        Node name (unique per test).
    reliable : bool
        Publisher reliability (a best-effort subscriber matches either).
    """

    def __init__(self, ros, image_topic: str, pose_topic: str = "", name: str = "camera",
                 reliable: bool = True) -> None:
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT)
        self.node = ros.node(name)
        self.image_pub = self.node.create_publisher(Image, image_topic, qos)
        self.pose_pub = self.node.create_publisher(PoseStamped, pose_topic, qos) if pose_topic else None
        self.image_topic, self.pose_topic = image_topic, pose_topic
        self.stamp_ns = 1_000 * 10**9
        self.handled: Optional[Callable[[], int]] = None

    def pace_with(self, handled: Callable[[], int]) -> "Camera":
        """Publish each :meth:`view` only once the node has handled the one before (``handled``
        counts the frames it saw, dropped or refused): its latest-frame queue drops a frame that
        arrives while detection is busy (by design, and counted), so a test that counts views must
        not depend on how loaded the machine is."""
        self.handled = handled
        return self

    def wait_for_node(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Until the node subscribes to the image (and pose) topic."""
        ros_harness.wait_for(lambda: self.image_pub.get_subscription_count() > 0, timeout_s,
                             f"a subscriber on {self.image_topic}")
        if self.pose_pub is not None:
            ros_harness.wait_for(lambda: self.pose_pub.get_subscription_count() > 0, timeout_s,
                                 f"a subscriber on {self.pose_topic}")

    def next_stamp(self, step_s: float = 1.0) -> int:
        # 1 s apart by default: beyond selection.motion_window_s, so no frame counts as "moving"
        self.stamp_ns += int(step_s * 1e9)
        return self.stamp_ns

    def image(self, image: np.ndarray, stamp_ns: int, frame_id: str = "cam_optical") -> None:
        from camcal_ros.ros import conversions as conv

        self.image_pub.publish(conv.numpy_to_image(image, "mono8", frame_id, conv.ns_to_stamp(stamp_ns)))

    def pose(self, T_world_tracked: np.ndarray, stamp_ns: int, frame: str = "world") -> None:
        from geometry_msgs.msg import PoseStamped

        from camcal_ros.core.transforms import matrix_to_quaternion
        from camcal_ros.ros import conversions as conv

        msg = PoseStamped()
        msg.header.frame_id, msg.header.stamp = frame, conv.ns_to_stamp(stamp_ns)
        p, q = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = (float(v) for v in T_world_tracked[:3, 3])
        q.x, q.y, q.z, q.w = (float(v) for v in matrix_to_quaternion(T_world_tracked[:3, :3]))
        self.pose_pub.publish(msg)

    def view(self, image: np.ndarray, T_world_tracked: Optional[np.ndarray] = None,
             stamp_ns: Optional[int] = None, pause_s: float = 0.03) -> int:
        """One frame: the pose 10 ms before, the image, the pose 10 ms after (mocap brackets it)."""
        stamp = self.next_stamp() if stamp_ns is None else stamp_ns
        before = self.handled() if self.handled is not None else 0
        if T_world_tracked is not None:
            self.pose(T_world_tracked, stamp - 10_000_000)
        self.image(image, stamp)
        if T_world_tracked is not None:
            self.pose(T_world_tracked, stamp + 10_000_000)
        time.sleep(pause_s)  # a camera's pace
        if self.handled is not None:
            handled = self.handled
            ros_harness.wait_for(lambda: handled() > before, START_TIMEOUT_S, "the node to handle the frame")
        return stamp

    def serialized_image(self, image: np.ndarray) -> bytearray:
        """CDR bytes of a mono8 Image, for :meth:`publish_serialized` (stamp patched per message)."""
        from rclpy.serialization import serialize_message

        from camcal_ros.ros import conversions as conv

        return bytearray(serialize_message(conv.numpy_to_image(image, "mono8", "cam_optical", conv.ns_to_stamp(0))))

    def publish_serialized(self, data: bytearray, stamp_ns: int) -> None:
        # CDR: a 4-byte encapsulation header, then std_msgs/Header's stamp (int32 sec, uint32 nanosec)
        struct.pack_into("<iI", data, 4, stamp_ns // 10**9, stamp_ns % 10**9)
        self.image_pub.publish(bytes(data))
