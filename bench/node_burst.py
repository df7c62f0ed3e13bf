"""A long frame burst at the node: queue bound, drops and memory over a minute (not a test).

``test/ros/test_ros_faults.py::test_a_burst_at_ten_times_the_frame_rate_is_bounded``
runs 10 s of this with loose bounds; this runs it as long as asked and prints
the numbers: the node (``python -m camcal_ros.ros.node``, planar mode, its own
process) receives 640x480 mono8 images at ``--rate`` Hz, best effort, over Fast
DDS on loopback, isolated as the tests are (localhost discovery, a random domain).

    AMENT_PREFIX_PATH=.venv .venv/bin/python -m bench.node_burst --seconds 60 --rate 300
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

_TEST_ROS = Path(__file__).resolve().parents[1] / "test" / "ros"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="burst duration (default 60)")
    parser.add_argument("--rate", type=float, default=300.0, help="images per second (default 300)")
    parser.add_argument("--queue-size", type=int, default=5)
    args = parser.parse_args(argv)

    sys.path.insert(0, str(_TEST_ROS))
    import ros_harness  # noqa: F401 - isolates DDS before rclpy starts

    if ros_harness.ROS_UNAVAILABLE:
        print(f"skipped: {ros_harness.ROS_UNAVAILABLE}")
        return 1
    import cv2
    import fault_harness
    import scene

    harness = ros_harness.RosHarness()
    with tempfile.TemporaryDirectory(prefix="camcal-burst-") as tmp:
        tmp_path = Path(tmp)
        params = fault_harness.write_params(tmp_path / "burst.yaml", {
            "mode": "planar", "image_topic": "/burst/image_raw", "queue_size": args.queue_size, "journal": False})
        status = fault_harness.StatusListener(harness, "burst_status")
        camera = fault_harness.Camera(harness, "/burst/image_raw", name="burst_camera", reliable=False)
        pool = [camera.serialized_image(cv2.resize(f.image, (640, 480))) for f in scene.make_frames()]
        node = fault_harness.NodeProcess(params, {"output_dir": tmp_path / "out"}, tmp_path / "node.log")
        try:
            camera.wait_for_node()
            for data in pool:
                camera.publish_serialized(data, camera.next_stamp())
                time.sleep(0.05)
            status.wait(lambda s: s["queued_frames"] == 0 and s["session"]["frames_seen"] > 0, "warm-up", 30.0)
            baseline = node.rss_bytes()
            samples: list[tuple[float, int]] = []
            stop = threading.Event()
            start = time.monotonic()

            def sample():
                while not stop.wait(1.0):
                    samples.append((time.monotonic() - start, node.rss_bytes()))

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            sent, period = 0, 1.0 / args.rate
            while time.monotonic() - start < args.seconds:
                camera.publish_serialized(pool[sent % len(pool)], camera.next_stamp(period))
                sent += 1
                delay = start + sent * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            elapsed = time.monotonic() - start
            stop.set()
            sampler.join()
            final = status.wait(lambda s: s["queued_frames"] == 0, "the queue to drain", 30.0, since=status.count())
            peak_queue = max(s["queued_frames"] for s in status.history)
        finally:
            node.close()
            harness.close()

    seen = final["session"]["frames_seen"] - len(pool)
    print(f"published {sent} images in {elapsed:.1f} s ({sent / elapsed:.0f} Hz, 640x480 mono8)")
    print(f"node: {seen} processed ({seen / elapsed:.0f} Hz), {final['dropped_frames']} dropped by its queue, "
          f"{sent - seen - final['dropped_frames']} lost before it (best effort; the node counted "
          f"{final.get('lost', {}).get('image')} from sequence gaps); peak queue {peak_queue} "
          f"(queue_size {args.queue_size})")
    print(f"RSS: {baseline / 2**20:.0f} MB before, peak {max(r for _, r in samples) / 2**20:.0f} MB, "
          f"last {samples[-1][1] / 2**20:.0f} MB")
    for t, rss in samples[:: max(1, len(samples) // 10)]:
        print(f"  t={t:5.1f} s  RSS {rss / 2**20:6.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
