"""What the TF buffer costs the node: a 6-joint arm at 500 Hz ``/tf`` and a lookup per 30 Hz image.

The stream: ``robot_state_publisher``'s shape, one ``TFMessage`` of six
``TransformStamped`` (``base_link -> shoulder_link -> ... -> wrist_3_link``)
per stamp at ``TF_HZ``, plus a static ``world -> base_link``; an image every
``1 / IMAGE_HZ`` s looks up ``world -> wrist_3_link`` at its stamp with
``pose_sync_tolerance_s = 0.01`` (every lookup interpolates all six edges).

Measured: process CPU time (``time.process_time``, one thread) to insert the
messages with :meth:`TfBuffer.add_tf_message` (dict messages, the shape the
recording reader decodes and rclpy's attribute access is read the same way)
and to do the lookups, divided by the seconds of stream they cover: the
fraction of one core the node pays. The issue's budget is 0.1 core.

Same-run reference: the cost of merely *reading* every field of the same
messages in pure Python (what any consumer of ``/tf`` pays before storing
anything), so the ratio says how much the buffer adds on top of the floor; and,
when rclpy and tf2_msgs are installed, the cost of deserialising the same
messages from CDR (what the node's subscription pays anyway).

Usage: ``python -m bench.tf_buffer_cost [--seconds 20]`` writes
``bench/results/tf_buffer_cost.json``; ``run(config)`` follows the
``bench.common`` interface.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from .common import REPO_ROOT, BenchConfig, Result, save_json  # noqa: E402

NAME = "tf_buffer_cost"
TF_HZ = 500
IMAGE_HZ = 30
TOLERANCE_S = 0.01
JOINTS = [
    "base_link",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
]


def make_stream(seconds: float, seed: int):
    """(static message, [TFMessage dicts], image stamps in ns) for ``seconds`` of a moving arm."""
    from camcal_ros.bag.messages import tf_message, transform_stamped_message
    from camcal_ros.core.transforms import rodrigues_to_matrix

    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    offsets = rng.uniform(-0.4, 0.4, size=(6, 3))
    rates = rng.uniform(-1.0, 1.0, size=6)
    messages = []
    period_ns = 1_000_000_000 // TF_HZ
    for k in range(int(seconds * TF_HZ)):
        stamp = k * period_ns
        transforms = []
        for j in range(6):
            T = np.eye(4)
            T[:3, :3] = rodrigues_to_matrix(axes[j] * (0.3 + rates[j] * stamp * 1e-9))
            T[:3, 3] = offsets[j]
            transforms.append(transform_stamped_message(T, stamp, JOINTS[j], JOINTS[j + 1]))
        messages.append(tf_message(transforms))
    static = tf_message([transform_stamped_message(np.eye(4), 0, "world", "base_link")])
    image_period = 1_000_000_000 // IMAGE_HZ
    # offset so images fall between tf samples (the interpolating path, never an exact hit)
    images = list(range(image_period + 777_777, int(seconds * 1e9) - image_period, image_period))
    return static, messages, images


def _read_fields(messages) -> float:
    """The floor: touch every field of every message, store nothing."""
    total = 0.0
    for message in messages:
        for item in message["transforms"]:
            stamp = item["header"]["stamp"]
            t = item["transform"]["translation"]
            r = item["transform"]["rotation"]
            total += stamp["sec"] + stamp["nanosec"] + t["x"] + t["y"] + t["z"] + r["x"] + r["y"] + r["z"] + r["w"]
            total += len(item["header"]["frame_id"]) + len(item["child_frame_id"])
    return total


def measure(seconds: float, seed: int) -> dict:
    """CPU seconds per second of stream for the buffer and the references."""
    from camcal_ros.core.tf_buffer import TfBuffer

    static, messages, images = make_stream(seconds, seed)
    buffer = TfBuffer()
    buffer.add_tf_message(static, static=True)
    # interleave as the node sees it: lookups once the tf past the image has arrived
    lookups_due = iter(images)
    next_image = next(lookups_due)
    insert_s = lookup_s = 0.0
    failures = 0
    for message in messages:
        t0 = time.process_time()
        problems = buffer.add_tf_message(message, static=False)
        insert_s += time.process_time() - t0
        failures += len(problems)
        stamp = message["transforms"][0]["header"]["stamp"]
        newest = stamp["sec"] * 1_000_000_000 + stamp["nanosec"]
        while next_image is not None and next_image + 5_000_000 <= newest:
            t0 = time.process_time()
            found = buffer.lookup("world", "wrist_3_link", next_image, TOLERANCE_S)
            lookup_s += time.process_time() - t0
            failures += not found.ok
            next_image = next(lookups_due, None)
    t0 = time.process_time()
    _read_fields(messages)
    read_s = time.process_time() - t0
    out = {
        "stream_s": seconds,
        "tf_messages": len(messages),
        "transforms": 6 * len(messages),
        "lookups": len(images),
        "failed_inserts_or_lookups": failures,
        "insert_cpu_s": insert_s,
        "lookup_cpu_s": lookup_s,
        "read_fields_cpu_s": read_s,
        "us_per_transform": 1e6 * insert_s / (6 * len(messages)),
        "us_per_lookup": 1e6 * lookup_s / max(1, len(images)),
        "core_fraction": (insert_s + lookup_s) / seconds,
        "ratio_to_reading_fields": (insert_s + lookup_s) / read_s if read_s > 0 else float("nan"),
    }
    out.update(_deserialize_reference(messages[: min(len(messages), 2000)], seconds * 2000 / max(1, len(messages))))
    return out


def _deserialize_reference(messages, seconds_covered: float) -> dict:
    """CPU time rclpy spends deserialising the same TFMessages (the subscription's own cost)."""
    try:
        from geometry_msgs.msg import TransformStamped
        from rclpy.serialization import deserialize_message, serialize_message
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return {"deserialize_core_fraction": None}
    blobs = []
    for message in messages:
        msg = TFMessage()
        for item in message["transforms"]:
            ts = TransformStamped()
            ts.header.frame_id = item["header"]["frame_id"]
            ts.header.stamp.sec = item["header"]["stamp"]["sec"]
            ts.header.stamp.nanosec = item["header"]["stamp"]["nanosec"]
            ts.child_frame_id = item["child_frame_id"]
            for axis in "xyz":
                setattr(ts.transform.translation, axis, item["transform"]["translation"][axis])
            for axis in "xyzw":
                setattr(ts.transform.rotation, axis, item["transform"]["rotation"][axis])
            msg.transforms.append(ts)
        blobs.append(serialize_message(msg))
    t0 = time.process_time()
    for blob in blobs:
        deserialize_message(blob, TFMessage)
    return {"deserialize_core_fraction": (time.process_time() - t0) / seconds_covered}


def run(config: BenchConfig) -> dict:
    seconds = config.pick(2.0, 10.0, 20.0)
    res = Result(NAME, "TF buffer cost: 6-joint arm at 500 Hz /tf, a lookup per 30 Hz image", config)
    m = measure(seconds, config.seed)
    res.data.update(m)
    res.goal(
        "CPU of insertion + lookups, fraction of one core",
        "≪ 0.1",
        f"{m['core_fraction']:.4f}",
        m["core_fraction"] < 0.1,
    )
    rows = [
        ["TfBuffer insert + lookup", f"{m['core_fraction']:.4f}", f"{m['ratio_to_reading_fields']:.2f}"],
        ["reading every field (floor)", f"{m['read_fields_cpu_s'] / seconds:.4f}", "1.00"],
    ]
    if m.get("deserialize_core_fraction") is not None:
        rows.append(
            [
                "rclpy deserialize_message (subscription)",
                f"{m['deserialize_core_fraction']:.4f}",
                f"{m['deserialize_core_fraction'] / (m['read_fields_cpu_s'] / seconds):.2f}",
            ]
        )
    res.table(
        "CPU per second of stream",
        ["what", "fraction of a core", "ratio to reading fields"],
        rows,
        note=f"{m['us_per_transform']:.2f} µs per transform inserted, {m['us_per_lookup']:.0f} µs per lookup",
    )
    return res.finish()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.tf_buffer_cost", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="seconds of stream to simulate")
    parser.add_argument("--seed", type=int, default=BenchConfig.seed)
    args = parser.parse_args(argv)
    config = BenchConfig(level="full", seed=args.seed)
    record = run(config) if args.seconds == 20.0 else {"data": measure(args.seconds, args.seed)}
    from .sysinfo import git_commit

    record["measured_at"] = time.strftime("%Y-%m-%d %H:%M %Z")
    record["load_average"] = [round(v, 2) for v in os.getloadavg()]
    record["git_commit"] = git_commit()
    save_json(REPO_ROOT / "bench" / "results" / f"{NAME}.json", record)
    data = record["data"]
    print(
        f"core fraction {data['core_fraction']:.4f}; {data['us_per_transform']:.2f} µs/transform, "
        f"{data['us_per_lookup']:.0f} µs/lookup; ratio to reading fields {data['ratio_to_reading_fields']:.2f}; "
        f"deserialize {data.get('deserialize_core_fraction')}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
