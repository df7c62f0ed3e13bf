"""``camcal synth --rig KIND``: a synthetic multi-camera recording with the rig's ground truth.

Rigs (:mod:`camcal_ros.sim.rig`, every camera 640x480, its own lens):

* ``stereo``: two cameras 0.1 m apart looking the same way (``left``, ``right``);
* ``three``: three overlapping cameras on a bar (``mid``, ``left``, ``right``);
* ``three-nonoverlapping``: the outer two turned 40 degrees outwards, never
  seeing a board whole together (the middle one links them);
* ``pair-nonoverlapping``: two cameras back to back (``front``, ``back``),
  never seeing the board at the same time: only known-pose mode relates them.

Frames: the world is the rig's base, camera 0's optical frame (``T_world_cam0 = I``).
The board rides on the tracked frame (``T_tracked_target``, ``--target-offset``);
the robot holds each board pose ("instant") for ``--dwell-frames`` frames at
``--fps`` and moves for one frame interval between instants (no image then).

The recording holds, per camera ``<name>``, ``/<name>/image_raw``
(sensor_msgs/Image mono8, the board rendered exactly through that camera's
true lens, or the bare background when it is out of view) and
``/<name>/camera_info`` (nominal values); camera 0's stamps are the instants'
frame times, the other cameras' the same plus a uniform jitter of
``--rig-stamp-jitter-ms`` (0: hardware-triggered; a free-running pair is a
few ms). The tracked pose (``--pose-topic``, PoseStamped or TransformStamped,
frame ``world``) is published at ``--pose-rate`` while the robot dwells and 10 ms
before and after every frame (so every frame is bracketed), with ``--pose-noise-mm`` /
``--pose-noise-deg`` held per instant. The ground truth is the metadata record
``camcal.ground_truth`` (key ``json``), see :func:`rig_ground_truth`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

#: ``--rig`` choices.
RIG_KINDS = ("stereo", "three", "three-nonoverlapping", "pair-nonoverlapping")
#: Frame id of the poses (the rig's base, camera 0's optical frame).
WORLD_FRAME = "world"
#: Poses bracket the first and last frame of an instant by this much, seconds.
POSE_MARGIN_S = 0.010


def rig_scene(kind: str, target):
    """The :class:`~camcal_ros.sim.rig.RigScene` of ``--rig KIND``."""
    from ..sim import rig as simrig

    if kind == "stereo":
        return simrig.stereo_rig(target=target)
    if kind == "three":
        return simrig.three_camera_rig(overlapping=True, target=target)
    if kind == "three-nonoverlapping":
        return simrig.three_camera_rig(overlapping=False, target=target)
    return simrig.non_overlapping_pair(target=target)


def optical_frame(name: str) -> str:
    """``left`` -> ``left_optical_frame``: the image header frame of each camera."""
    return f"{name}_optical_frame"


def check_rig_args(args) -> list[str]:
    """Problems of the options with ``--rig`` (empty: none)."""
    problems = []
    if args.pose_type == "tf":
        problems.append("--rig records a pose topic: use --pose-type PoseStamped or TransformStamped")
    if args.camera_mount != "static":
        problems.append("--rig simulates static cameras (--camera-mount static)")
    if args.encoding != "mono8":
        problems.append("--rig writes mono8 images (--encoding mono8)")
    if args.dwell_frames < 2:
        problems.append("--rig needs --dwell-frames >= 2 (the first frame of an instant follows a move)")
    jitter = args.rig_stamp_jitter_ms
    if not (math.isfinite(jitter) and 0 <= jitter <= 1e3 * POSE_MARGIN_S):
        problems.append(
            f"--rig-stamp-jitter-ms must be in [0, {1e3 * POSE_MARGIN_S:g}] (poses bracket each frame by that), "
            f"got {jitter}"
        )
    if tuple(args.resolution) != (640, 480):
        problems.append("--rig cameras are 640x480 (camcal_ros.sim.rig); leave --resolution at its default")
    return problems


def _instants(scene, kind: str, n: int, rng: np.random.Generator, T_tracked_target: np.ndarray, max_tilt_deg: float):
    """``T_world_target`` (4, 4) of each board pose: planar rig views (seen by two cameras at least,
    by all of an overlapping rig) or, for the back-to-back pair, one camera's at a time."""
    from ..sim import rig as simrig

    if kind == "pair-nonoverlapping":
        per_camera = max(1, math.ceil(n / len(scene.cameras)))
        views = simrig.known_pose_observations(
            scene, per_camera, rng, noise_px=0.0, T_offset=T_tracked_target, max_tilt_deg=max_tilt_deg
        )
        seen: dict[bytes, np.ndarray] = {}
        for k in range(len(scene.cameras)):
            for T_world_tracked in views.T_world_tracked[k]:
                seen.setdefault(np.asarray(T_world_tracked).tobytes(), T_world_tracked @ T_tracked_target)
        return list(seen.values())[:n] if len(seen) > n else list(seen.values())
    planar = simrig.planar_observations(
        scene, n, rng, noise_px=0.0, require_all=kind != "three-nonoverlapping", max_tilt_deg=max_tilt_deg
    )
    T_world_cam0 = scene.cameras[0].T_base_camera
    return [T_world_cam0 @ T for T in planar.T_cam0_target]


def _in_front(camera, T_camera_target: np.ndarray, points: np.ndarray) -> bool:
    P = points @ T_camera_target[:3, :3].T + T_camera_target[:3, 3]
    facing = T_camera_target[:3, :3][:, 2] @ T_camera_target[:3, 3] > 0  # the printed side (sim.rig's rule)
    return bool(np.all(P[:, 2] > 0.05) and facing)


def _noisy(T: np.ndarray, rng: np.random.Generator, sigma_m: float, sigma_rad: float) -> np.ndarray:
    """Translation error added in the world, rotation vector applied in the tracked frame (as synth)."""
    from ..core.transforms import rodrigues_to_matrix

    out = np.array(T, dtype=float)
    out[:3, 3] += rng.normal(0.0, sigma_m, 3)
    out[:3, :3] = out[:3, :3] @ rodrigues_to_matrix(rng.normal(0.0, sigma_rad, 3))
    return out


def rig_ground_truth(scene, kind: str, T_tracked_target: np.ndarray, instants: list, extra: dict) -> dict:
    """The ``camcal.ground_truth`` record of a rig recording.

    Keys: ``rig`` (kind), ``camera_names``, ``target``, ``cameras`` (per camera
    name, ``fx fy cx cy``, ``distortion_model``, ``D``, ``width``, ``height``,
    ``T_cam0_camk`` (camera k in camera 0's optical frame), ``T_world_camera``
    and ``T_camera_world`` (world -> camera), ``image_topic``,
    ``camera_info_topic``, ``optical_frame``), ``T_tracked_target``,
    ``world_frame``, ``instants`` (stamp, ``T_world_target``, cameras that see
    the board whole), plus ``extra`` (recording settings).
    """
    from ..core.transforms import invert_transform

    truth = scene.ground_truth()
    for camera, entry in zip(scene.cameras, truth["cameras"]):
        T_world_camera = np.asarray(camera.T_base_camera)
        entry["T_world_camera"] = T_world_camera.tolist()
        entry["T_camera_world"] = invert_transform(T_world_camera).tolist()
        entry["image_topic"] = f"/{camera.name}/image_raw"
        entry["camera_info_topic"] = f"/{camera.name}/camera_info"
        entry["optical_frame"] = optical_frame(camera.name)
    truth.update(
        {
            "rig": kind,
            "camera_names": list(scene.names),
            "world_frame": WORLD_FRAME,
            "T_tracked_target": np.asarray(T_tracked_target).tolist(),
            "instants": instants,
            **extra,
        }
    )
    return truth


def run_rig(args: argparse.Namespace) -> int:
    """``camcal synth --rig KIND``: write the recording (atomically: a temporary file renamed at the end)."""
    from ..bag.messages import camera_info_message, image_message, pose_stamped_message, transform_stamped_message
    from ..bag.reader import GROUND_TRUTH_METADATA
    from ..bag.writer import BagWriter, QosProfile
    from ..core.errors import ConfigurationError
    from ..core.fileio import replaced_on_success
    from ..core.intrinsics import Distortion, Intrinsics
    from ..core.transforms import invert_transform
    from ..sim.render import clutter_background, render_target
    from ._console import Progress
    from .synth import _target_from_args, _target_offset

    problems = check_rig_args(args)
    if problems:
        raise ConfigurationError("; ".join(problems))
    rng = np.random.default_rng(args.seed)
    T_tracked_target = _target_offset(args.target_offset)
    scene = rig_scene(args.rig, _target_from_args(args))
    T_world_targets = _instants(scene, args.rig, args.views, rng, T_tracked_target, args.max_tilt_deg)
    period_ns = int(round(1e9 / args.fps))
    pose_period_ns = int(round(1e9 / args.pose_rate))
    margin_ns = int(round(POSE_MARGIN_S * 1e9))
    jitter_ns = args.rig_stamp_jitter_ms * 1e6
    sigma_m, sigma_rad = args.pose_noise_mm * 1e-3, math.radians(args.pose_noise_deg)
    start_ns = 1_000_000_000
    points = scene.target.object_points
    names = scene.names
    backgrounds = [
        clutter_background(c.image_size, rng) if args.background == "clutter" else np.full(c.image_size[::-1], 0.5)
        for c in scene.cameras
    ]

    events: list[tuple[int, int, str, object]] = []  # (log time, order, topic, message)
    instants = []
    with Progress(len(T_world_targets), "camcal synth --rig: rendering") as progress:
        for i, T_world_target in enumerate(T_world_targets):
            t0 = start_ns + i * (args.dwell_frames + 1) * period_ns
            T_world_tracked = T_world_target @ invert_transform(T_tracked_target)
            published = _noisy(T_world_tracked, rng, sigma_m, sigma_rad)
            frame_times = [t0 + j * period_ns for j in range(args.dwell_frames)]
            # the pose rate while dwelling, plus a pose just before and after every frame: each
            # frame of every camera (jittered by at most the margin) is bracketed within 2 margins
            pose_times = set(range(t0 - margin_ns, frame_times[-1] + margin_ns, pose_period_ns))
            pose_times.update(t + d for t in frame_times for d in (-margin_ns, margin_ns))
            for t_pose in sorted(pose_times):
                if args.pose_type == "TransformStamped":
                    msg = transform_stamped_message(published, t_pose, WORLD_FRAME, "tracked")
                else:
                    msg = pose_stamped_message(published, t_pose, WORLD_FRAME)
                events.append((t_pose, 0, args.pose_topic, msg))
            seen_by = []
            for k, camera in enumerate(scene.cameras):
                T_camera_target = invert_transform(camera.T_base_camera) @ T_world_target
                if _in_front(camera, T_camera_target, points):
                    image = render_target(
                        scene.target, camera.intrinsics, camera.distortion, T_camera_target, camera.image_size,
                        supersample=args.supersample, blur_sigma_px=args.blur, noise_sigma=args.image_noise,
                        background=backgrounds[k], rng=rng,
                    )  # fmt: skip
                    seen_by.append(camera.name)
                else:
                    image = np.clip(np.round(backgrounds[k] * 255), 0, 255).astype(np.uint8)
                nominal = Intrinsics(0.8 * 640, 0.8 * 640, 319.5, 239.5)
                for t_frame in frame_times:
                    stamp = t_frame
                    if k > 0 and jitter_ns > 0:
                        stamp += int(round(rng.uniform(-jitter_ns, jitter_ns)))
                    frame = optical_frame(camera.name)
                    events.append((stamp, 1 + k, f"/{camera.name}/image_raw", image_message(image, stamp, frame)))
                    info = camera_info_message(nominal, Distortion("none"), camera.image_size, stamp, frame)
                    events.append((stamp, 1 + k, f"/{camera.name}/camera_info", info))
            instants.append({"stamp_ns": t0, "T_world_target": T_world_target.tolist(), "seen_by": seen_by})
            progress.update()
    events.sort(key=lambda e: (e[0], e[1]))
    extra = {
        "generator": "camcal synth --rig",
        "seed": args.seed,
        "image_topics": [f"/{n}/image_raw" for n in names],
        "pose_topic": args.pose_topic,
        "pose_type": args.pose_type,
        "fps": args.fps,
        "pose_rate_hz": args.pose_rate,
        "dwell_frames": args.dwell_frames,
        "stamp_jitter_s": args.rig_stamp_jitter_ms * 1e-3,
        "pose_noise_position_m": sigma_m,
        "pose_noise_angle_rad": sigma_rad,
        "pose_noise_model": "one error per instant; translation added in world, rotation vector in the tracked frame",
        "image_noise_sigma": args.image_noise,
        "blur_sigma_px": args.blur,
    }
    truth = rig_ground_truth(scene, args.rig, T_tracked_target, instants, extra)
    pose_type_name = (
        "geometry_msgs/msg/TransformStamped"
        if args.pose_type == "TransformStamped"
        else "geometry_msgs/msg/PoseStamped"
    )

    output: Path = args.output
    with replaced_on_success(output) as tmp_name:
        with BagWriter(tmp_name, compression=args.compression) as bag:
            for name in names:
                bag.add_topic(f"/{name}/image_raw", "sensor_msgs/msg/Image", qos=[QosProfile()])
                bag.add_topic(f"/{name}/camera_info", "sensor_msgs/msg/CameraInfo", qos=[QosProfile()])
            bag.add_topic(args.pose_topic, pose_type_name, qos=[QosProfile()])
            bag.add_metadata(GROUND_TRUTH_METADATA, {"json": json.dumps(truth)})
            for log_time, _order, topic, message in events:
                bag.write(topic, message, log_time_ns=log_time)
    n_images = sum(1 for e in events if e[2].endswith("/image_raw"))
    print(
        f"camcal synth: wrote {output} ({output.stat().st_size / 1e6:.1f} MB): {args.rig} rig "
        f"({', '.join(names)}), {len(T_world_targets)} board poses, {n_images} images on "
        f"{', '.join(extra['image_topics'])}, stamp jitter {args.rig_stamp_jitter_ms:g} ms",
        file=sys.stderr,
    )
    return 0
