"""A bare rclpy image subscriber, the reference for what DDS delivers, for ``bench.node_throughput``.

Best-effort images can be lost between the camera and *any* subscriber (the
transport drops samples it cannot carry), so the node's throughput on such a
stream is only meaningful beside what a subscriber that does nothing receives
from the same stream. This process is that subscriber, a participant of its own
as the node is:

    python -m bench.bare_listener TOPIC RELIABILITY [DEPTH]

prints ``ready`` once subscribed; on a line ``?`` on stdin it prints how many
``sensor_msgs/Image`` it has received so far. It exits at the end of stdin.
"""

from __future__ import annotations

import sys
import threading


def main(argv: list[str]) -> int:
    topic, reliability = argv[:2]
    depth = int(argv[2]) if len(argv) > 2 else 10  # the node's image subscription depth
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node("camcal_bench_bare_listener")
    received = [0]

    def on_image(_msg: Image) -> None:
        received[0] += 1  # the GIL makes this safe against the reader below

    qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(Image, topic, on_image, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)

    spinner = threading.Thread(target=spin)
    spinner.start()
    print("ready", flush=True)
    for line in sys.stdin:
        if line.startswith("?"):
            print(received[0], flush=True)
    stop.set()
    spinner.join(timeout=5.0)  # before anything is destroyed under it
    executor.shutdown(timeout_sec=5.0)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
