"""A camera or a tracker as a process of its own, for ``bench.node_throughput``.

On a robot the camera driver and the motion-capture driver are separate
processes, hence separate DDS participants, each with its own Fast DDS
shared-memory segment; publishing both from the benchmark's process would make
the poses share the images' segment, which a 0.9 MB image fills (see the
``node_throughput`` docstring). This process publishes pre-built messages on
command, so the benchmark keeps the clock:

    python -m bench.stream_publisher camera|tracker TOPIC POOL.npz RELIABILITY [DEPTH]

reads lines on stdin: ``K SEC NANOSEC`` publishes item ``K`` of the pool with
that stamp; ``?`` prints the number of matched subscriptions. It exits at the
end of stdin. ``POOL.npz`` holds ``images`` (N, H, W) uint8 for a camera, or
``poses`` (N, 7) ``x y z qx qy qz qw`` and ``frame_id`` for a tracker.
"""

from __future__ import annotations

import sys

import numpy as np


def main(argv: list[str]) -> int:
    role, topic, pool_path, reliability = argv[:4]
    # KEEP_LAST depth of the writer: what a reliable writer can still resend (a camera
    # driver's is typically 1-10; a tracker's deeper)
    depth = int(argv[4]) if len(argv) > 4 else (100 if role == "tracker" else 5)
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    pool = np.load(pool_path)
    rclpy.init()
    node = rclpy.create_node(f"camcal_bench_{role}")
    qos = QoSProfile(depth=depth,
                     reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT)
    messages = []
    if role == "camera":
        publisher = node.create_publisher(Image, topic, qos)
        for gray in pool["images"]:
            m = Image(height=gray.shape[0], width=gray.shape[1], encoding="mono8", is_bigendian=0, step=gray.shape[1])
            m.header.frame_id = "camera_optical_frame"
            m.data = gray.tobytes()
            messages.append(m)
    else:
        publisher = node.create_publisher(PoseStamped, topic, qos)
        for x, y, z, qx, qy, qz, qw in pool["poses"]:
            p = PoseStamped()
            p.header.frame_id = str(pool["frame_id"])
            p.pose.position.x, p.pose.position.y, p.pose.position.z = float(x), float(y), float(z)
            o = p.pose.orientation
            o.x, o.y, o.z, o.w = float(qx), float(qy), float(qz), float(qw)
            messages.append(p)
    print("ready", flush=True)
    for line in sys.stdin:
        if line.startswith("?"):
            print(publisher.get_subscription_count(), flush=True)
            continue
        k, sec, nanosec = (int(v) for v in line.split())
        m = messages[k]
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
        publisher.publish(m)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
