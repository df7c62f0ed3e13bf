"""``camcal synth --output demo.mcap``: a synthetic robot-camera recording with ground truth.

Eye-to-hand (``--camera-mount static``, default): a fixed camera watches a board
carried by a robot. Eye-in-hand (``--camera-mount tracked``): the camera rides on
the robot's flange and the board lies on a table. The robot moves between key
poses chosen for calibration coverage, stops at each for a few frames, and
publishes its (noisy) flange pose. The recording holds, as rosbag2 would:

* ``/camera/image_raw`` (sensor_msgs/msg/Image, mono8 or, with ``--encoding``,
  a YUV encoding whose luma is that mono8 image), rendered exactly through
  the true lens (:mod:`camcal_ros.sim.render`) from the *true* board pose;
* ``/camera/camera_info`` (sensor_msgs/msg/CameraInfo) with nominal,
  uncalibrated values (fx = fy = 0.8 * width, principal point at the centre, no
  distortion), as a driver without a calibration file publishes;
* the tracked frame's pose as the robot reports it, with the pose noise
  applied: ``--pose-type PoseStamped`` (default) or ``TransformStamped`` on
  ``/target_pose`` (frame ``world``); or ``--pose-type tf``: a simulated 6-joint
  arm (:mod:`camcal_ros.sim.arm`) publishing ``/tf`` (tf2_msgs/msg/TFMessage,
  six dynamic joint edges ``base_link -> ... -> wrist_3_link`` at ``--tf-rate``)
  and ``/tf_static`` (``world -> base_link``, ``wrist_3_link -> tool0``;
  TRANSIENT_LOCAL in the offered QoS, as robot_state_publisher's), its joint
  angles off by ``--joint-noise-deg`` per key pose;
* the ground truth as an MCAP metadata record ``camcal.ground_truth`` (key
  ``json``), see :meth:`camcal_ros.sim.scene.Scene.ground_truth` (eye-in-hand:
  ``T_tracked_camera``, ``T_camera_tracked`` and ``T_world_target``).

``--rig stereo|three|three-nonoverlapping|pair-nonoverlapping`` renders a camera
rig instead: one ``/<name>/image_raw`` per camera with same-instant stamps
(``--rig-stamp-jitter-ms`` to exercise pairing), the poses, and the rig's truth
(:mod:`camcal_ros.commands.synth_rig`).

Topic names and the default target are those of ``config/camcal.yaml``
(:class:`camcal_ros.core.config.SessionConfig`), so ``camcal calibrate`` reads
the file with no options.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

#: Frame ids written to the messages.
WORLD_FRAME = "world"
OPTICAL_FRAME = "camera_optical_frame"
#: Topics of ``--pose-type tf``.
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
#: ``--encoding`` choices: mono8, and the YUV encodings UVC cameras publish.
IMAGE_ENCODINGS = ("mono8", "yuv422", "yuv422_yuy2", "nv12", "nv21")


def _resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution must be WIDTHxHEIGHT, e.g. 640x480, got {text!r}") from None
    if width < 64 or height < 64 or width > 8192 or height > 8192:
        raise argparse.ArgumentTypeError(f"resolution must be between 64x64 and 8192x8192, got {text!r}")
    return width, height


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"values must be finite, got {text!r}")
    return values


def _camera_info_topic(image_topic: str) -> str:
    """``/camera/image_raw`` -> ``/camera/camera_info`` (image_transport's convention)."""
    namespace = image_topic.rsplit("/", 1)[0]
    return f"{namespace}/camera_info"


def register(subparsers) -> None:
    from ..core.config import PATTERNS, SessionConfig
    from .synth_rig import RIG_KINDS

    defaults = SessionConfig()
    p = subparsers.add_parser(
        "synth",
        help="write a synthetic recording (MCAP) with known ground truth",
        description=(
            "Render a board carried by a robot in front of a fixed camera and write images, "
            "nominal camera_info and noisy tracked poses to a rosbag2-compatible MCAP file, "
            "with the ground truth in the metadata record camcal.ground_truth."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--output", "-o", type=Path, required=True, help="MCAP file to write")
    p.add_argument("--views", type=int, default=40, help="key poses with the whole board in view")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same file content)")
    p.add_argument("--resolution", type=_resolution, default=(640, 480), help="image size WIDTHxHEIGHT")

    g = p.add_argument_group("camera rig (camcal_ros.commands.synth_rig)")
    g.add_argument(
        "--rig",
        choices=list(RIG_KINDS),
        default=None,
        help="render a rig instead of one camera: one /<name>/image_raw per camera, same-instant stamps",
    )
    g.add_argument(
        "--rig-stamp-jitter-ms",
        type=float,
        default=0.0,
        help="--rig: uniform jitter of the other cameras' stamps around camera 0's, ms (0: hardware-triggered)",
    )

    g = p.add_argument_group("camera (truth)")
    g.add_argument(
        "--model",
        default="plumb_bob",
        choices=["none", "plumb_bob", "rational_polynomial", "equidistant"],
        help="distortion model",
    )
    g.add_argument(
        "--distortion",
        type=_floats,
        default=None,
        help="coefficients k1,k2,... in CameraInfo D order (default: a typical lens for the model)",
    )
    g.add_argument("--fx", type=float, help="focal length x, px (default 0.9375 * width)")
    g.add_argument("--fy", type=float, help="focal length y, px (default 1.003 * fx)")
    g.add_argument("--cx", type=float, help="principal point x, px (default slightly off centre)")
    g.add_argument("--cy", type=float, help="principal point y, px (default slightly off centre)")
    g.add_argument("--skew", type=float, default=0.0, help="K[0,1], px")

    g = p.add_argument_group("target")
    g.add_argument("--pattern", default=defaults.target.pattern, choices=list(PATTERNS), help="target type")
    g.add_argument(
        "--cols",
        type=int,
        default=defaults.target.cols,
        help="inner corners (chessboard), circles or squares (charuco) per row",
    )
    g.add_argument("--rows", type=int, default=defaults.target.rows, help="the same per column")
    g.add_argument(
        "--square-size", type=float, default=defaults.target.square_size, help="square size (circle spacing), metres"
    )
    g.add_argument("--marker-size", type=float, help="ChArUco marker side, metres (default 0.75 * square)")
    g.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco dictionary")
    g.add_argument(
        "--target-offset",
        type=_floats,
        default=(0.0, 0.0, 0.0),
        help="T_tracked_target as x,y,z[,roll,pitch,yaw] in metres and degrees",
    )

    g = p.add_argument_group("robot")
    g.add_argument(
        "--camera-mount",
        default="static",
        choices=["static", "tracked"],
        help="static: camera fixed, board on the robot; tracked: camera on the robot (eye-in-hand), board fixed",
    )
    g.add_argument(
        "--pose-type",
        default="PoseStamped",
        choices=["PoseStamped", "TransformStamped", "tf"],
        help="how the robot pose is recorded: a pose topic, or /tf + /tf_static from a simulated 6-joint arm",
    )
    g.add_argument("--tf-rate", type=float, default=250.0, help="--pose-type tf: /tf rate, Hz")
    g.add_argument(
        "--joint-noise-deg",
        type=float,
        default=0.01,
        help="--pose-type tf: 1-sigma error of each published joint angle (per key pose), degrees",
    )

    g = p.add_argument_group("motion and timing")
    g.add_argument("--fps", type=float, default=10.0, help="camera frame rate, Hz")
    g.add_argument("--pose-rate", type=float, default=50.0, help="pose topic rate, Hz")
    g.add_argument("--dwell-frames", type=int, default=2, help="frames the robot holds each key pose")
    g.add_argument("--motion-frames", type=int, default=1, help="frames taken while moving between key poses")
    g.add_argument("--max-tilt-deg", type=float, default=45.0, help="largest board tilt from facing the camera")
    g.add_argument(
        "--out-of-view-every",
        type=int,
        default=8,
        help="after this many views, one with the board leaving the image (0: never)",
    )
    g.add_argument("--pose-noise-mm", type=float, default=0.2, help="1-sigma position error of the published pose")
    g.add_argument("--pose-noise-deg", type=float, default=0.02, help="1-sigma angle error of the published pose")

    g = p.add_argument_group("rendering")
    g.add_argument(
        "--image-noise",
        type=float,
        default=0.0,
        help="Gaussian image noise, grey levels (noise makes recordings much larger)",
    )
    g.add_argument("--blur", type=float, default=0.8, help="Gaussian defocus blur sigma, px")
    g.add_argument("--supersample", type=int, default=3, help="anti-aliasing samples per pixel side")
    g.add_argument("--background", default="clutter", choices=["clutter", "gray"], help="what is behind the board")

    g = p.add_argument_group("recording")
    g.add_argument("--image-topic", default=defaults.image_topic, help="sensor_msgs/Image topic")
    g.add_argument("--camera-info-topic", default=None, help="CameraInfo topic (default: beside the image topic)")
    g.add_argument("--pose-topic", default=defaults.pose_topic, help="geometry_msgs/PoseStamped topic")
    g.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"], help="MCAP chunk compression")
    g.add_argument(
        "--encoding",
        default="mono8",
        choices=list(IMAGE_ENCODINGS),
        help="image encoding; the YUV ones carry the mono8 image as their luma (a colour camera's twin)",
    )
    p.set_defaults(func=run)


def _target_from_args(args):
    from ..core.errors import ConfigurationError
    from ..core.targets import target_from_config

    config = {"pattern": args.pattern, "cols": args.cols, "rows": args.rows, "square_size": args.square_size}
    if args.pattern == "charuco":
        config["marker_size"] = args.marker_size if args.marker_size is not None else 0.75 * args.square_size
        config["dictionary"] = args.dictionary
    elif args.marker_size is not None:
        raise ConfigurationError("--marker-size applies only to --pattern charuco")
    return target_from_config(config)


def _target_offset(values):
    """``T_tracked_target`` (4, 4) from x,y,z[,roll,pitch,yaw] (metres, degrees)."""
    import numpy as np

    from ..core.errors import ConfigurationError
    from ..core.transforms import make_transform, rodrigues_to_matrix

    if len(values) not in (3, 6):
        raise ConfigurationError(f"--target-offset takes x,y,z or x,y,z,roll,pitch,yaw, got {len(values)} values")
    roll, pitch, yaw = (math.radians(v) for v in (values[3:] if len(values) == 6 else (0.0, 0.0, 0.0)))
    # REP 103 fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)
    R = rodrigues_to_matrix([0, 0, yaw]) @ rodrigues_to_matrix([0, pitch, 0]) @ rodrigues_to_matrix([roll, 0, 0])
    return make_transform(R, np.asarray(values[:3], dtype=float))


def build_scene(args):
    """The :class:`~camcal_ros.sim.scene.Scene` the arguments describe."""
    from ..core.intrinsics import Intrinsics
    from ..sim.scene import Scene, default_intrinsics, distortion_for

    width, height = args.resolution
    base = default_intrinsics((width, height), skew=args.skew)
    fx = args.fx if args.fx is not None else base.fx
    intrinsics = Intrinsics(
        fx=fx,
        fy=args.fy if args.fy is not None else (base.fy / base.fx) * fx,
        cx=args.cx if args.cx is not None else base.cx,
        cy=args.cy if args.cy is not None else base.cy,
        skew=args.skew,
    )
    return Scene(
        target=_target_from_args(args),
        intrinsics=intrinsics,
        distortion=distortion_for(args.model, args.distortion),
        image_size=(width, height),
        T_tracked_target=_target_offset(args.target_offset),
        world_frame=WORLD_FRAME,
        optical_frame=OPTICAL_FRAME,
        camera_mount=getattr(args, "camera_mount", "static"),
    )


def _check_args(args) -> None:
    from ..core.errors import ConfigurationError

    problems = []
    if args.views < 3:
        problems.append(f"--views must be >= 3, got {args.views}")
    for name in ("pose_noise_mm", "pose_noise_deg", "image_noise", "blur"):
        if not (getattr(args, name) >= 0 and math.isfinite(getattr(args, name))):
            problems.append(f"--{name.replace('_', '-')} must be >= 0")
    if not (args.fps > 0 and args.pose_rate >= args.fps):
        problems.append(f"need --fps > 0 and --pose-rate >= --fps, got {args.fps} and {args.pose_rate}")
    if args.pose_type == "tf":
        if not (math.isfinite(args.tf_rate) and args.fps <= args.tf_rate <= 2000):
            problems.append(f"need --fps <= --tf-rate <= 2000 Hz, got {args.tf_rate}")
        if not (math.isfinite(args.joint_noise_deg) and args.joint_noise_deg >= 0):
            problems.append("--joint-noise-deg must be >= 0")
    if args.camera_mount == "tracked" and any(args.target_offset):
        problems.append(
            "--target-offset is the board on the tracked frame; with --camera-mount tracked the board is fixed"
        )
    if args.encoding != "mono8" and args.resolution[0] % 2 + (args.resolution[1] % 2 if "nv" in args.encoding else 0):
        problems.append(f"--encoding {args.encoding} needs an even image width (and height for nv12/nv21)")
    if args.dwell_frames < 1 or args.motion_frames < 0:
        problems.append("need --dwell-frames >= 1 and --motion-frames >= 0")
    for topic in (args.image_topic, args.pose_topic, args.camera_info_topic or "/"):
        if not topic.startswith("/"):
            problems.append(f"topic {topic!r} must be absolute (start with '/')")
    if args.output.is_dir():
        problems.append(f"--output {args.output} is a directory; give a file name such as demo.mcap")
    elif not args.output.parent.exists() and str(args.output.parent):
        problems.append(f"--output directory {args.output.parent} does not exist")
    if problems:
        raise ConfigurationError("; ".join(problems))


def _plan(args, scene, rng):
    """(trajectory, arm motion or None, arm or None, published-pose sigmas (m, rad)) for the arguments."""
    from ..sim.trajectory import build_arm_trajectory, build_trajectory, plan_reachable_views, plan_views

    if args.pose_type != "tf":
        key_poses = plan_views(
            scene, args.views, rng, max_tilt_deg=args.max_tilt_deg, out_of_view_every=args.out_of_view_every
        )
        noise_position_m = args.pose_noise_mm * 1e-3
        noise_angle_rad = math.radians(args.pose_noise_deg)
        trajectory = build_trajectory(
            scene,
            key_poses,
            rng,
            fps=args.fps,
            dwell_frames=args.dwell_frames,
            motion_frames=args.motion_frames,
            pose_rate_hz=args.pose_rate,
            pose_noise_position_m=noise_position_m,
            pose_noise_angle_rad=noise_angle_rad,
        )
        return trajectory, None, None, (noise_position_m, noise_angle_rad)
    import numpy as np

    from ..sim.arm import placement

    arm = placement(scene.camera_mount)
    key_poses, key_joints = plan_reachable_views(
        scene, arm, args.views, rng, max_tilt_deg=args.max_tilt_deg, out_of_view_every=args.out_of_view_every
    )
    trajectory, motion = build_arm_trajectory(
        scene,
        arm,
        key_poses,
        key_joints,
        rng,
        fps=args.fps,
        dwell_frames=args.dwell_frames,
        motion_frames=args.motion_frames,
        tf_rate_hz=args.tf_rate,
        joint_noise_rad=math.radians(args.joint_noise_deg),
    )
    # the flange error the joint errors make, as 1-sigma per axis (what the fixed keys state)
    errors = trajectory.key_pose_errors
    sigmas = (float(np.sqrt(np.mean(errors[:, :3] ** 2))), float(np.sqrt(np.mean(errors[:, 3:] ** 2))))
    return trajectory, motion, arm, sigmas


def _tf_messages(arm, sample, frames):
    """The ``/tf`` message of one joint sample: six joint edges, the published (erroneous) joints."""
    from ..bag.messages import tf_message, transform_stamped_message

    edges = arm.joint_transforms(sample.q_published)
    return tf_message(
        [transform_stamped_message(T, sample.stamp_ns, frames[k], frames[k + 1]) for k, T in enumerate(edges)]
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..bag.messages import (
        camera_info_message,
        image_message,
        pose_stamped_message,
        tf_message,
        transform_stamped_message,
    )
    from ..bag.reader import GROUND_TRUTH_METADATA
    from ..bag.writer import BagWriter, QosProfile
    from ..core.fileio import replaced_on_success
    from ..core.image_encoding import yuv_from_gray
    from ..core.intrinsics import Distortion, Intrinsics
    from ..sim.arm import LINK_FRAMES, TOOL_FRAME
    from ..sim.render import clutter_background, render_target
    from ._console import Progress

    _check_args(args)
    if getattr(args, "rig", None):
        from .synth_rig import run_rig

        return run_rig(args)
    scene = build_scene(args)
    if args.pose_type == "tf":
        # the tracked frame is the arm's flange frame
        from dataclasses import replace

        scene = replace(scene, tracked_frame=TOOL_FRAME)
    rng = np.random.default_rng(args.seed)
    trajectory, motion, arm, (noise_position_m, noise_angle_rad) = _plan(args, scene, rng)
    width, height = scene.image_size
    image_topic, pose_topic = args.image_topic, args.pose_topic
    if args.pose_type == "tf":
        pose_topic = TF_TOPIC
    info_topic = args.camera_info_topic or _camera_info_topic(image_topic)
    # what a driver without a calibration file publishes
    nominal = Intrinsics(fx=0.8 * width, fy=0.8 * width, cx=(width - 1) / 2, cy=(height - 1) / 2)
    background = (
        clutter_background(scene.image_size, rng) if args.background == "clutter" else np.full((height, width), 0.5)
    )

    views = []
    for index, key in enumerate(trajectory.key_poses):
        start_ns, end_ns = trajectory.dwell_intervals_ns[index]
        view = {
            "in_view": key.in_view,
            "dwell_start_ns": start_ns,
            "dwell_end_ns": end_ns,
            "T_camera_target": np.asarray(key.T_camera_target).tolist(),
            "T_world_tracked": np.asarray(scene.T_world_tracked(key.T_camera_target)).tolist(),
            "pose_error": trajectory.key_pose_errors[index].tolist(),
        }
        if motion is not None:
            view["joints_rad"] = motion.key_joints[index].tolist()
            view["joint_error_rad"] = motion.key_joint_errors[index].tolist()
        views.append(view)
    extra = {
        "generator": "camcal synth",
        "seed": args.seed,
        "pose_noise_model": (
            "one error per key pose, held while dwelling, blended while moving; translation added in "
            "world, rotation vector applied in the tracked frame (R_published = R_true @ exp(dr))"
        ),
        "image_topic": image_topic,
        "camera_info_topic": info_topic,
        "pose_topic": pose_topic,
        "pose_type": args.pose_type,
        "image_encoding": args.encoding,
        "fps": args.fps,
        "pose_rate_hz": args.pose_rate if motion is None else args.tf_rate,
        "dwell_frames": args.dwell_frames,
        "motion_frames": args.motion_frames,
        "image_noise_sigma": args.image_noise,
        "blur_sigma_px": args.blur,
        "supersample": args.supersample,
        "num_frames": len(trajectory.frames),
        "num_frames_in_view": sum(f.in_view for f in trajectory.frames),
        "nominal_camera_info": {"fx": nominal.fx, "fy": nominal.fy, "cx": nominal.cx, "cy": nominal.cy},
        "key_poses": views,
    }
    if motion is not None:
        extra.update(
            {
                "pose_noise_model": (
                    "joint-angle error per key pose (held while dwelling, blended while moving); "
                    "pose_noise_position_m / pose_noise_angle_rad are the RMS per axis of the flange error it makes"
                ),
                "tf_topic": TF_TOPIC,
                "tf_static_topic": TF_STATIC_TOPIC,
                "tf_rate_hz": args.tf_rate,
                "joint_noise_rad": math.radians(args.joint_noise_deg),
                "arm_frames": [WORLD_FRAME, *LINK_FRAMES, TOOL_FRAME],
                "T_world_base": np.asarray(arm.T_world_base).tolist(),
                "T_flange_tool": np.asarray(arm.T_flange_tool).tolist(),
                "dh": [[link.d, link.a, link.alpha] for link in arm.links],
            }
        )
    ground_truth = scene.ground_truth(
        pose_noise_position_m=noise_position_m, pose_noise_angle_rad=noise_angle_rad, extra=extra
    )

    def pose_message(pose):
        if args.pose_type == "TransformStamped":
            return transform_stamped_message(
                pose.T_world_tracked_published, pose.stamp_ns, WORLD_FRAME, scene.tracked_frame
            )
        return pose_stamped_message(pose.T_world_tracked_published, pose.stamp_ns, WORLD_FRAME)

    if motion is not None:
        samples = list(motion.samples)
        stamps = [sample.stamp_ns for sample in samples]
        frames = LINK_FRAMES

        def message_at(k):
            return _tf_messages(arm, samples[k], frames)
    else:
        poses = list(trajectory.poses)
        stamps = [pose.stamp_ns for pose in poses]

        def message_at(k):
            return pose_message(poses[k])

    pose_type_name = {
        "PoseStamped": "geometry_msgs/msg/PoseStamped",
        "TransformStamped": "geometry_msgs/msg/TransformStamped",
        "tf": "tf2_msgs/msg/TFMessage",
    }[args.pose_type]

    # Write beside the target and rename at the end: an interrupted run never
    # leaves a half-written file under the requested name.
    output = args.output
    with replaced_on_success(output) as tmp_name:
        with BagWriter(tmp_name, compression=args.compression) as bag:
            # offered QoS as rosbag2 records a reliable, volatile publisher
            bag.add_topic(image_topic, "sensor_msgs/msg/Image", qos=[QosProfile()])
            bag.add_topic(info_topic, "sensor_msgs/msg/CameraInfo", qos=[QosProfile()])
            bag.add_topic(pose_topic, pose_type_name, qos=[QosProfile()])
            if motion is not None:
                # robot_state_publisher's static publisher: reliable, transient local (latched)
                bag.add_topic(TF_STATIC_TOPIC, pose_type_name, qos=[QosProfile(durability="transient_local")])
            bag.add_metadata(GROUND_TRUTH_METADATA, {"json": json.dumps(ground_truth)})
            if motion is not None:
                first = trajectory.frames[0].stamp_ns if not stamps else min(stamps[0], trajectory.frames[0].stamp_ns)
                bag.write(
                    TF_STATIC_TOPIC,
                    tf_message(
                        [
                            transform_stamped_message(arm.T_world_base, first, WORLD_FRAME, LINK_FRAMES[0]),
                            transform_stamped_message(arm.T_flange_tool, first, LINK_FRAMES[-1], TOOL_FRAME),
                        ]
                    ),
                    log_time_ns=first,
                )

            next_pose = 0
            with Progress(len(trajectory.frames), "camcal synth: rendering") as progress:
                for frame in trajectory.frames:
                    while next_pose < len(stamps) and stamps[next_pose] <= frame.stamp_ns:
                        bag.write(pose_topic, message_at(next_pose), log_time_ns=stamps[next_pose])
                        next_pose += 1
                    image = render_target(
                        scene.target,
                        scene.intrinsics,
                        scene.distortion,
                        scene.T_camera_target(frame.T_world_tracked),
                        scene.image_size,
                        supersample=args.supersample,
                        blur_sigma_px=args.blur,
                        noise_sigma=args.image_noise,
                        background=background,
                        rng=rng,
                    )
                    if args.encoding != "mono8":
                        image = yuv_from_gray(image, args.encoding)
                    bag.write(image_topic, image_message(image, frame.stamp_ns, OPTICAL_FRAME, args.encoding))
                    bag.write(
                        info_topic,
                        camera_info_message(
                            nominal, Distortion("none"), scene.image_size, frame.stamp_ns, OPTICAL_FRAME
                        ),
                    )
                    progress.update()
            for k in range(next_pose, len(stamps)):
                bag.write(pose_topic, message_at(k), log_time_ns=stamps[k])
    in_view = ground_truth["num_frames_in_view"]
    what = (
        f"{len(stamps)} /tf messages (6 joints, {args.tf_rate:g} Hz)" if motion is not None else f"{len(stamps)} poses"
    )
    print(
        f"camcal synth: wrote {output} ({output.stat().st_size / 1e6:.1f} MB): {len(trajectory.frames)} images "
        f"({in_view} with the board in view at rest), {what}, {scene.camera_mount} camera, "
        f"{scene.target.description}, {scene.distortion.model} lens",
        file=sys.stderr,
    )
    return 0
