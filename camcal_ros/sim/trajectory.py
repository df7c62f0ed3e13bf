"""Robot-like motion of a board in front of a fixed camera, with noisy reported poses.

:func:`plan_views` chooses key poses the way a calibration wants them: the
board (with its white margin) fully in view, its centre spread over a 3x3 grid of
image regions, near and far (distances scaled so the board spans about 60 % to
20 % of the image width, but never so small that a detector loses its features), tilted up to ``max_tilt_deg`` about a random in-plane
axis; plus a few poses where the board leaves the view, which a calibration must
reject. :func:`build_trajectory` moves the tracked frame between key poses
(minimum-jerk profile, slerp), lets it dwell at each for a few frames so that a
moving-target check passes, and samples

* image times at ``fps`` (mid-frame-period, so they never coincide with a pose
  stamp and pose interpolation is exercised), and
* pose-topic times at ``pose_rate_hz``, with the *published* pose noisy: the
  rendering uses the true pose.

Pose noise model: one error per key pose, held while the robot dwells there
and blended (same profile as the motion) while it moves, as a robot's
repeatability error behaves. The error is a translation ``N(0, sigma_p^2 I)``
added in the world frame and a rotation ``exp([N(0, sigma_a^2 I)]x)`` applied in
the tracked frame: ``T_published = T_true`` with ``t += dt`` and ``R = R @ dR``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigurationError
from ..core.projection import project, undistort_points
from ..core.transforms import interpolate_transform, make_transform, rodrigues_to_matrix
from .scene import Scene

__all__ = [
    "KeyPose",
    "FrameTime",
    "PoseSample",
    "Trajectory",
    "plan_views",
    "build_trajectory",
    "schedule",
    "plan_reachable_views",
    "build_arm_trajectory",
]

#: Reference board framing: at the nearest distance the board spans this fraction
#: of the image width, at the farthest this one (0.4-1.2 m for a 9x6 board of
#: 25 mm squares at 640x480 with fx = 600).
_NEAR_FRACTION = 0.6
_FAR_FRACTION = 0.2
#: Smallest imaged feature a view may have at 640 px image width, foreshortening
#: included (scaled with the image width, so views look alike at every
#: resolution): chessboard squares (OpenCV's detection, its checkChessboard
#: pre-check in particular, stops finding boards with ~12 px squares), circle
#: diameters (blob detection), ChArUco marker bits (ArUco decoding).
_MIN_SQUARE_PX = 13.0
_MIN_CIRCLE_PX = 7.0
_MIN_MARKER_BIT_PX = 3.0


@dataclass(frozen=True)
class KeyPose:
    """A pose where the robot stops.

    Attributes
    ----------
    T_camera_target : (4, 4)
        True board pose in the camera frame.
    in_view : bool
        Whether the whole board (with its white margin) is in the image.
    """

    T_camera_target: np.ndarray
    in_view: bool


@dataclass(frozen=True)
class FrameTime:
    """One image: when it is taken and what the camera sees.

    Attributes
    ----------
    stamp_ns : int
    T_world_tracked : (4, 4)
        True tracked-frame pose at ``stamp_ns``.
    key_index : int
        Key pose being approached (motion) or held (dwell).
    dwelling : bool
        True while the robot stands still at ``key_index``.
    in_view : bool
        ``dwelling`` and the key pose has the whole board in view.
    """

    stamp_ns: int
    T_world_tracked: np.ndarray
    key_index: int
    dwelling: bool
    in_view: bool


@dataclass(frozen=True)
class PoseSample:
    """One message of the pose topic: the true and the published (noisy) pose."""

    stamp_ns: int
    T_world_tracked: np.ndarray
    T_world_tracked_published: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """Key poses, image times and pose-topic samples of one recording.

    Attributes
    ----------
    key_poses : tuple of KeyPose
    frames : tuple of FrameTime
    poses : tuple of PoseSample
    dwell_intervals_ns : tuple of (int, int)
        ``[start, end)`` of each key pose's dwell.
    key_pose_errors : (K, 6)
        Published-pose error per key pose: translation (m, world) then rotation
        vector (rad, tracked frame).
    """

    key_poses: tuple[KeyPose, ...]
    frames: tuple[FrameTime, ...]
    poses: tuple[PoseSample, ...]
    dwell_intervals_ns: tuple[tuple[int, int], ...]
    key_pose_errors: np.ndarray


# ----------------------------------------------------------------------------- views


def _outline(target, n_per_side: int = 12) -> np.ndarray:
    """Points on the border of the printed sheet (target frame, (M, 3))."""
    x0, y0, x1, y1 = target.extent_m
    s = np.linspace(0.0, 1.0, n_per_side, endpoint=False)
    sides = [
        np.stack([x0 + (x1 - x0) * s, np.full_like(s, y0)], 1),
        np.stack([np.full_like(s, x1), y0 + (y1 - y0) * s], 1),
        np.stack([x1 - (x1 - x0) * s, np.full_like(s, y1)], 1),
        np.stack([np.full_like(s, x0), y1 - (y1 - y0) * s], 1),
    ]
    xy = np.concatenate(sides)
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)


class _Visibility:
    """Is the whole sheet in the image? Robust to lens models that fold back."""

    def __init__(self, scene: Scene, margin_px: float):
        self.scene = scene
        self.margin = margin_px
        self.outline = _outline(scene.target)
        # neighbouring feature points: pairs one feature spacing apart
        self.features = np.asarray(scene.target.object_points, dtype=float)
        spacing = _feature_spacing_m(scene.target)
        distances = np.linalg.norm(self.features[:, None, :] - self.features[None, :, :], axis=2)
        i, j = np.nonzero(np.triu(np.abs(distances - spacing) < 0.01 * spacing, k=1))
        self.pairs = np.stack([i, j], axis=1)
        width, height = scene.image_size
        # Largest normalised radius the image reaches (rays through its border);
        # a point beyond it is outside even if the polynomial maps it back inside.
        border = np.concatenate(
            [
                np.stack([np.linspace(0, width - 1, 50), np.zeros(50)], 1),
                np.stack([np.linspace(0, width - 1, 50), np.full(50, height - 1.0)], 1),
                np.stack([np.zeros(50), np.linspace(0, height - 1, 50)], 1),
                np.stack([np.full(50, width - 1.0), np.linspace(0, height - 1, 50)], 1),
            ]
        )
        xy = undistort_points(border, scene.intrinsics, scene.distortion)
        r = np.hypot(xy[:, 0], xy[:, 1])
        self.max_radius = float(np.nanmax(r)) if np.isfinite(r).any() else np.inf

    def min_feature_px(self, T_camera_target: np.ndarray) -> float:
        """Smallest imaged distance between neighbouring feature points, px."""
        points = self.features @ T_camera_target[:3, :3].T + T_camera_target[:3, 3]
        if np.any(points[:, 2] <= 0.05):
            return 0.0
        uv = project(points, self.scene.intrinsics, self.scene.distortion)
        return float(np.min(np.linalg.norm(uv[self.pairs[:, 0]] - uv[self.pairs[:, 1]], axis=1)))

    def fraction_inside(self, T_camera_target: np.ndarray) -> float:
        points = self.outline @ T_camera_target[:3, :3].T + T_camera_target[:3, 3]
        front = points[:, 2] > 0.05
        inside = np.zeros(len(points), dtype=bool)
        if front.any():
            p = points[front]
            radius = np.hypot(p[:, 0], p[:, 1]) / p[:, 2]
            uv = project(p, self.scene.intrinsics, self.scene.distortion)
            width, height = self.scene.image_size
            m = self.margin
            ok = (radius < self.max_radius) & (uv[:, 0] >= m) & (uv[:, 0] <= width - 1 - m)
            ok &= (uv[:, 1] >= m) & (uv[:, 1] <= height - 1 - m)
            inside[np.nonzero(front)[0]] = ok
        return float(inside.mean())


def _feature_spacing_m(target) -> float:
    """Distance between neighbouring feature points (square size, circle spacing)."""
    points = np.asarray(target.object_points)
    return float(np.min(np.linalg.norm(points[1:] - points[0], axis=1)))


def _required_spacing_px(scene: Scene) -> float:
    """Smallest imaged distance between neighbouring feature points a view may have, px."""
    target = scene.target
    spacing = _feature_spacing_m(target)
    pattern = getattr(target, "pattern", "")
    if pattern == "charuco":
        try:
            bits = int(target.dictionary.split("_")[1].upper().split("X")[0])
        except (IndexError, ValueError):
            bits = 5  # DICT_ARUCO_ORIGINAL and the like
        bit_m = target.marker_size_m / (bits + 2)  # marker = bits plus a one-bit black border each side
        required = _MIN_MARKER_BIT_PX * spacing / bit_m
    elif pattern == "circles" and getattr(target, "diameter_m", None):
        required = _MIN_CIRCLE_PX * spacing / target.diameter_m
    else:
        required = _MIN_SQUARE_PX
    return required * max(1.0, max(scene.image_size) / 640.0)


def _distance_range(scene: Scene) -> tuple[float, float]:
    x0, y0, x1, y1 = scene.target.extent_m
    board_width = x1 - x0
    width_px = scene.image_size[0]
    fx = scene.intrinsics.fx
    near = fx * board_width / (_NEAR_FRACTION * width_px)
    far = fx * board_width / (_FAR_FRACTION * width_px)
    # but never so far that features image too small for a detector
    far = min(far, fx * _feature_spacing_m(scene.target) / _required_spacing_px(scene))
    return near, max(near, far)


def _board_pose(scene: Scene, centre_px, distance_m: float, R_camera_target: np.ndarray) -> np.ndarray:
    """T_camera_target with the board centre on pixel ``centre_px`` at ``distance_m``."""
    xy = undistort_points(np.asarray(centre_px, dtype=float)[None, :], scene.intrinsics, scene.distortion)[0]
    if not np.all(np.isfinite(xy)):
        xy = np.array(
            [
                (centre_px[0] - scene.intrinsics.cx) / scene.intrinsics.fx,
                (centre_px[1] - scene.intrinsics.cy) / scene.intrinsics.fy,
            ]
        )
    centre_camera = distance_m * np.array([xy[0], xy[1], 1.0]) / math.sqrt(1.0 + xy @ xy)
    x0, y0, x1, y1 = scene.target.extent_m
    centre_target = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    return make_transform(R_camera_target, centre_camera - R_camera_target @ centre_target)


def _tilt(rng: np.random.Generator, max_tilt_rad: float, max_roll_rad: float) -> np.ndarray:
    """Board rotation in the camera frame: tilt about a random in-plane axis, then roll."""
    phi = rng.uniform(0.0, 2.0 * math.pi)
    theta = rng.uniform(0.25, 1.0) * max_tilt_rad
    tilt = rodrigues_to_matrix(theta * np.array([math.cos(phi), math.sin(phi), 0.0]))
    roll = rodrigues_to_matrix([0.0, 0.0, rng.uniform(-max_roll_rad, max_roll_rad)])
    return tilt @ roll


def plan_views(
    scene: Scene,
    n_views: int,
    rng: np.random.Generator,
    max_tilt_deg: float = 45.0,
    max_roll_deg: float = 20.0,
    distance_range_m: tuple[float, float] | None = None,
    out_of_view_every: int = 8,
    margin_px: float = 4.0,
) -> tuple[KeyPose, ...]:
    """Key poses covering the image, distances and tilts.

    Parameters
    ----------
    scene : Scene
    n_views : int
        Key poses with the whole board in view.
    rng : numpy.random.Generator
    max_tilt_deg : float
        Largest angle between the board normal and the optical axis direction.
    max_roll_deg : float
        Largest rotation of the board about its own normal.
    distance_range_m : (near, far), optional
        Default: scaled so the board spans about 60 % (near) to 20 % (far) of the
        image width.
    out_of_view_every : int
        After every this many views, one pose with the board partly or wholly
        out of the image (0: none).
    margin_px : float
        In-view poses keep the sheet this far inside the image border.

    Returns
    -------
    tuple of KeyPose
        ``n_views`` in-view poses, plus the out-of-view ones, in visiting order.

    Raises
    ------
    ConfigurationError
        If the board cannot be placed fully in view (too big for the image at
        the requested distances).
    """
    if int(n_views) < 1:
        raise ConfigurationError(f"n_views must be >= 1, got {n_views}")
    if not 0.0 <= max_tilt_deg < 80.0:
        raise ConfigurationError(f"max_tilt_deg must be in [0, 80), got {max_tilt_deg}")
    near, far = distance_range_m if distance_range_m is not None else _distance_range(scene)
    if not 0.0 < near <= far:
        raise ConfigurationError(f"distance range must satisfy 0 < near <= far, got ({near}, {far})")
    visibility = _Visibility(scene, margin_px)
    required_px = _required_spacing_px(scene)
    width, height = scene.image_size
    tilt_rad, roll_rad = math.radians(max_tilt_deg), math.radians(max_roll_deg)
    # 3x3 grid of image regions, visited in a shuffled order each round
    cells = [(i, j) for j in range(3) for i in range(3)]
    order: list = []
    views: list[KeyPose] = []
    k = 0
    while len([v for v in views if v.in_view]) < n_views:
        if not order:
            order = list(rng.permutation(len(cells)))
        i, j = cells[order.pop()]
        # inverse distance uniform: the board's image size is spread evenly
        inv = 1.0 / far + ((k * 0.6180339887) % 1.0) * (1.0 / near - 1.0 / far)
        distance = 1.0 / inv
        R = _tilt(rng, tilt_rad, roll_rad)
        target_px = np.array([(i + rng.uniform(0.2, 0.8)) / 3.0 * width, (j + rng.uniform(0.2, 0.8)) / 3.0 * height])
        centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
        pose = None
        # pull the board towards the image centre until it fits, further away if it
        # never does; closer if its squares image too small for a detector
        d = distance
        for attempt in range(64):
            pull = min(1.0, (attempt % 8) / 7.0)
            candidate = _board_pose(scene, target_px + pull * (centre - target_px), d, R)
            big_enough = visibility.min_feature_px(candidate) >= required_px
            if big_enough and visibility.fraction_inside(candidate) == 1.0:
                pose = candidate
                break
            if not big_enough:
                d = max(0.8 * near, 0.95 * d)
            elif attempt % 8 == 7:
                d = min(1.5 * far, 1.1 * d)
        if pose is None:
            # the board is too big for this image at a distance where its features are
            # large enough: keep it whole (facing the camera, centred), features smaller
            for scale in np.linspace(1.0, 2.0, 11):
                candidate = _board_pose(scene, centre, far * scale, _tilt(rng, 0.2 * tilt_rad, 0.0))
                if visibility.fraction_inside(candidate) == 1.0:
                    pose = candidate
                    break
            if pose is None:
                raise ConfigurationError(
                    f"the board ({scene.target.description}) does not fit in a {width}x{height} image "
                    f"even at {2 * far:.2f} m; use a smaller board, a larger image or a shorter focal length"
                )
        views.append(KeyPose(pose, True))
        k += 1
        if out_of_view_every and k % int(out_of_view_every) == 0 and k < n_views:
            views.append(_out_of_view_pose(scene, visibility, rng, near, far, tilt_rad, roll_rad))
    return tuple(views)


def _out_of_view_pose(scene, visibility, rng, near, far, tilt_rad, roll_rad) -> KeyPose:
    """The board pushed across an image border: 10-70 % of it still inside."""
    width, height = scene.image_size
    for _ in range(100):
        side = rng.integers(0, 4)
        distance = rng.uniform(near, far)
        along = rng.uniform(0.2, 0.8)
        beyond = rng.uniform(-0.05, 0.25)
        u, v = {
            0: (-beyond * width, along * height),
            1: ((1 + beyond) * width, along * height),
            2: (along * width, -beyond * height),
            3: (along * width, (1 + beyond) * height),
        }[int(side)]
        pose = _board_pose(scene, (u, v), distance, _tilt(rng, 0.5 * tilt_rad, roll_rad))
        if 0.1 <= visibility.fraction_inside(pose) <= 0.7:
            return KeyPose(pose, False)
    return KeyPose(pose, visibility.fraction_inside(pose) == 1.0)


# ----------------------------------------------------------------------------- motion


def schedule(n_keys: int, dwell_frames: int, motion_frames: int) -> list[tuple[str, int, int, int]]:
    """The frame-slot schedule: key 0 dwells first; every later key has motion slots, then dwell slots.

    Returns ``(kind, key index, first slot, slot count)`` per segment, ``kind``
    ``"move"`` (towards the key from the previous one) or ``"dwell"``.
    """
    segments = []
    slot = 0
    for index in range(n_keys):
        if index > 0 and motion_frames > 0:
            segments.append(("move", index, slot, motion_frames))
            slot += motion_frames
        segments.append(("dwell", index, slot, dwell_frames))
        slot += dwell_frames
    return segments


def _min_jerk(s: float) -> float:
    """Minimum-jerk position profile on [0, 1] (zero velocity and acceleration at both ends)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _apply_error(T: np.ndarray, error: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = T[:3, 3] + error[:3]
    out[:3, :3] = T[:3, :3] @ rodrigues_to_matrix(error[3:])
    return out


def build_trajectory(
    scene: Scene,
    key_poses: tuple[KeyPose, ...],
    rng: np.random.Generator,
    fps: float = 10.0,
    dwell_frames: int = 3,
    motion_frames: int = 2,
    pose_rate_hz: float = 50.0,
    pose_noise_position_m: float = 0.0,
    pose_noise_angle_rad: float = 0.0,
    start_ns: int = 1_700_000_000_000_000_000,
) -> Trajectory:
    """Timed motion through ``key_poses``.

    Parameters
    ----------
    scene : Scene
    key_poses : tuple of KeyPose
    rng : numpy.random.Generator
        Draws the published-pose errors.
    fps : float
        Camera frame rate, Hz.
    dwell_frames : int
        Frames the robot stands still at each key pose (>= 2 lets a
        moving-target check pass on all but the first).
    motion_frames : int
        Frames taken while moving from one key pose to the next (0: the robot
        moves between two frames).
    pose_rate_hz : float
        Rate of the pose topic, Hz (>= fps so that poses bracket every image).
    pose_noise_position_m, pose_noise_angle_rad : float
        1-sigma error of the published pose (see the module notes).
    start_ns : int
        Time of the first frame period's start.

    Returns
    -------
    Trajectory
    """
    if not key_poses:
        raise ConfigurationError("build_trajectory needs at least one key pose")
    if not (fps > 0 and pose_rate_hz > 0):
        raise ConfigurationError(f"fps and pose_rate_hz must be positive, got {fps}, {pose_rate_hz}")
    if pose_rate_hz < fps:
        raise ConfigurationError(f"pose_rate_hz ({pose_rate_hz}) must be >= fps ({fps}) so poses bracket every image")
    if int(dwell_frames) < 1 or int(motion_frames) < 0:
        raise ConfigurationError(f"need dwell_frames >= 1 and motion_frames >= 0, got {dwell_frames}, {motion_frames}")
    if pose_noise_position_m < 0 or pose_noise_angle_rad < 0:
        raise ConfigurationError("pose noise sigmas must be >= 0")
    dwell_frames, motion_frames = int(dwell_frames), int(motion_frames)
    period_ns = 1e9 / fps

    T_world_tracked = [scene.T_world_tracked(k.T_camera_target) for k in key_poses]
    errors = np.zeros((len(key_poses), 6))
    errors[:, :3] = rng.normal(0.0, pose_noise_position_m, size=(len(key_poses), 3)) if pose_noise_position_m else 0.0
    errors[:, 3:] = rng.normal(0.0, pose_noise_angle_rad, size=(len(key_poses), 3)) if pose_noise_angle_rad else 0.0

    segments = schedule(len(key_poses), dwell_frames, motion_frames)
    slot = segments[-1][2] + segments[-1][3]
    total_ns = slot * period_ns

    def state_at(t_ns: float) -> tuple[np.ndarray, np.ndarray, int, bool]:
        """(true pose, published-pose error, key index, dwelling) at time t."""
        slot_time = (t_ns - start_ns) / period_ns
        for kind, index, first, count in segments:
            if slot_time < first + count or (kind, index) == segments[-1][:2]:
                break
        if kind == "dwell":
            return T_world_tracked[index], errors[index], index, True
        s = _min_jerk((slot_time - first) / count)
        T = interpolate_transform(T_world_tracked[index - 1], T_world_tracked[index], s)
        return T, (1.0 - s) * errors[index - 1] + s * errors[index], index, False

    frames = []
    for i in range(slot):
        stamp = int(round(start_ns + (i + 0.5) * period_ns))
        T, _, index, dwelling = state_at(stamp)
        frames.append(FrameTime(stamp, T, index, dwelling, dwelling and key_poses[index].in_view))

    poses = []
    n_poses = int(math.floor(total_ns * pose_rate_hz / 1e9)) + 1
    for j in range(n_poses):
        stamp = int(round(start_ns + j * 1e9 / pose_rate_hz))
        T, error, _, _ = state_at(stamp)
        poses.append(PoseSample(stamp, T, _apply_error(T, error)))

    dwell = tuple(
        (int(round(start_ns + first * period_ns)), int(round(start_ns + (first + count) * period_ns)))
        for kind, _, first, count in segments
        if kind == "dwell"
    )
    return Trajectory(tuple(key_poses), tuple(frames), tuple(poses), dwell, errors)


# ----------------------------------------------------------------------------- a simulated arm


def plan_reachable_views(
    scene: Scene, arm, n_views: int, rng: np.random.Generator, **plan_options
) -> tuple[tuple[KeyPose, ...], np.ndarray]:
    """:func:`plan_views` whose key poses the arm can reach, and its joint angles there.

    Plans twice as many views as asked (more rounds if needed), keeps those the
    arm's inverse kinematics reaches, in visiting order, until ``n_views`` have
    the board in view.

    Returns
    -------
    (key poses, joint angles (K, 6) rad)

    Raises
    ------
    ConfigurationError
        If fewer than ``n_views`` reachable in-view poses are found in 4 rounds.
    """
    from .arm import solve_key_joints

    keys: list[KeyPose] = []
    joints: list[np.ndarray] = []
    for _ in range(4):
        candidates = plan_views(scene, 2 * n_views, rng, **plan_options)
        solutions = solve_key_joints(arm, [scene.T_world_tracked(k.T_camera_target) for k in candidates], rng)
        for key, q in zip(candidates, solutions):
            if q is None:
                continue
            if key.in_view and sum(k.in_view for k in keys) >= n_views:
                break
            keys.append(key)
            joints.append(q)
        if sum(k.in_view for k in keys) >= n_views:
            return tuple(keys), np.array(joints)
    raise ConfigurationError(
        f"the simulated arm reaches only {sum(k.in_view for k in keys)} of the {n_views} views asked for "
        f"({scene.camera_mount} camera); ask for fewer views or a smaller board distance range"
    )


def build_arm_trajectory(
    scene: Scene,
    arm,
    key_poses: tuple[KeyPose, ...],
    key_joints: np.ndarray,
    rng: np.random.Generator,
    fps: float = 10.0,
    dwell_frames: int = 3,
    motion_frames: int = 2,
    tf_rate_hz: float = 250.0,
    joint_noise_rad: float = 0.0,
    start_ns: int = 1_700_000_000_000_000_000,
):
    """Timed joint-space motion of the arm through ``key_poses``.

    As :func:`build_trajectory`, but the tracked frame is the arm's ``tool0``:
    joints move minimum-jerk between key configurations, every frame's true
    pose is the forward kinematics of the true joints, and the pose samples
    (at ``tf_rate_hz``) publish the joints with one error per key pose
    (``joint_noise_rad``, 1-sigma, held while dwelling, blended while moving).

    Returns
    -------
    (Trajectory, ArmMotion)
        ``Trajectory.poses`` hold the true and published ``T_world_tool``;
        ``Trajectory.key_pose_errors`` the published flange error per key pose
        (translation m in world, rotation vector rad in the tracked frame);
        :class:`~camcal_ros.sim.arm.ArmMotion` the joint samples for ``/tf``.
    """
    from ..core.transforms import matrix_to_rodrigues
    from .arm import build_arm_motion, joints_at

    if not (fps > 0 and tf_rate_hz >= fps):
        raise ConfigurationError(f"need fps > 0 and tf_rate_hz >= fps, got {fps} and {tf_rate_hz}")
    if len(key_joints) != len(key_poses):
        raise ConfigurationError(f"{len(key_poses)} key poses but {len(key_joints)} joint configurations")
    period_ns = 1e9 / fps
    segments = schedule(len(key_poses), int(dwell_frames), int(motion_frames))
    motion = build_arm_motion(key_joints, segments, start_ns, period_ns, tf_rate_hz, rng, joint_noise_rad)
    frames = []
    for i in range(segments[-1][2] + segments[-1][3]):
        stamp = int(round(start_ns + (i + 0.5) * period_ns))
        q, _ = joints_at(motion.key_joints, motion.key_joint_errors, segments, start_ns, period_ns, stamp)
        kind, index = next((seg[0], seg[1]) for seg in segments if i < seg[2] + seg[3])
        dwelling = kind == "dwell"
        frames.append(FrameTime(stamp, arm.forward(q), index, dwelling, dwelling and key_poses[index].in_view))
    poses = tuple(PoseSample(j.stamp_ns, arm.forward(j.q), arm.forward(j.q_published)) for j in motion.samples)
    errors = np.zeros((len(key_poses), 6))
    for k, q in enumerate(motion.key_joints):
        T_true, T_published = arm.forward(q), arm.forward(q + motion.key_joint_errors[k])
        errors[k, :3] = T_published[:3, 3] - T_true[:3, 3]
        errors[k, 3:] = matrix_to_rodrigues(T_true[:3, :3].T @ T_published[:3, :3])
    dwell = tuple(
        (int(round(start_ns + first * period_ns)), int(round(start_ns + (first + count) * period_ns)))
        for kind, _, first, count in segments
        if kind == "dwell"
    )
    return Trajectory(tuple(key_poses), tuple(frames), poses, dwell, errors), motion
