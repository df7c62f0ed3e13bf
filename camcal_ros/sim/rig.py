"""Synthetic camera rigs with ground truth: corner sets and rendered images.

Frames (``T_a_b`` maps points of b into a)::

    base --T_base_camk--> camera k (optical frame)

where *base* is camera 0's optical frame (a planar rig), the world (static
cameras, :func:`known_pose_observations` with ``camera_on_tracked=False``) or
the tracked frame (cameras on a robot wrist, ``camera_on_tracked=True``).

Scenes: :func:`stereo_rig` (two cameras side by side, 0.1 m apart, looking the
same way: overlapping), :func:`three_camera_rig` (overlapping or not) and
:func:`non_overlapping_pair` (two cameras looking in opposite directions).
:func:`planar_observations` places boards where the chosen cameras see them
whole; :func:`known_pose_observations` moves a tracked board (or the tracked
cameras) so one camera at a time sees it. :func:`render_views` renders the
images of planar views and :func:`write_image_folders` writes them as the
folders ``camcal calibrate-rig`` reads (the hook for ``camcal synth``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import ConfigurationError
from ..core.intrinsics import Distortion, Intrinsics
from ..core.projection import project
from ..core.targets import Chessboard
from ..core.transforms import compose, invert_transform, make_transform, rodrigues_to_matrix
from .render import render_target

__all__ = [
    "RigCamera",
    "RigScene",
    "stereo_rig",
    "three_camera_rig",
    "non_overlapping_pair",
    "PlanarRigViews",
    "KnownPoseRigViews",
    "planar_observations",
    "known_pose_observations",
    "render_views",
    "render_observations",
    "write_image_folders",
]

#: Corners must project this far inside the image to count as seen (pixels):
#: the detector needs a margin around a corner for its refinement window.
MARGIN_PX = 10.0


@dataclass(frozen=True)
class RigCamera:
    """One camera of a synthetic rig: ``name``, true ``intrinsics`` (px) and
    ``distortion``, ``image_size`` (width, height) and ``T_base_camera`` (4, 4)."""

    name: str
    intrinsics: Intrinsics
    distortion: Distortion
    image_size: tuple[int, int]
    T_base_camera: np.ndarray


@dataclass(frozen=True)
class RigScene:
    """Cameras and target of a synthetic rig (camera 0 first)."""

    cameras: tuple[RigCamera, ...]
    target: Chessboard

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def T_cam0_camk(self, k: int) -> np.ndarray:
        """True pose of camera k in camera 0's optical frame (4, 4)."""
        return invert_transform(self.cameras[0].T_base_camera) @ self.cameras[k].T_base_camera

    def ground_truth(self) -> dict:
        """JSON-able truth: per camera intrinsics, D, size, ``T_base_camera``, ``T_cam0_camk``."""
        return {
            "target": self.target.to_config(),
            "cameras": [
                {
                    "name": c.name,
                    "fx": c.intrinsics.fx,
                    "fy": c.intrinsics.fy,
                    "cx": c.intrinsics.cx,
                    "cy": c.intrinsics.cy,
                    "distortion_model": c.distortion.model,
                    "D": list(c.distortion.coefficients),
                    "width": c.image_size[0],
                    "height": c.image_size[1],
                    "T_base_camera": np.asarray(c.T_base_camera).tolist(),
                    "T_cam0_camk": self.T_cam0_camk(k).tolist(),
                }
                for k, c in enumerate(self.cameras)
            ],
        }


def _camera(name: str, fx: float, size=(640, 480), k1: float = -0.12) -> tuple[Intrinsics, Distortion]:
    w, h = size
    return (
        Intrinsics(fx, 1.002 * fx, (w - 1) / 2 + 0.01 * w, (h - 1) / 2 - 0.008 * h),
        Distortion("plumb_bob", (k1, 0.05, 0.0008, -0.0004, 0.0)),
    )


def _rig(target, poses: list[tuple[str, float, np.ndarray]], size=(640, 480)) -> RigScene:
    cameras = []
    for name, fx, T in poses:
        intr, dist = _camera(name, fx, size)
        cameras.append(RigCamera(name, intr, dist, size, np.asarray(T, dtype=float)))
    return RigScene(tuple(cameras), target)


def default_target() -> Chessboard:
    """9 x 6 inner corners, 30 mm squares (the shared real set's board)."""
    return Chessboard(9, 6, 0.03)


def stereo_rig(baseline_m: float = 0.1, toe_in_deg: float = 1.5, target: Chessboard | None = None) -> RigScene:
    """Two cameras side by side (camera 1 at ``+x``), slightly toed in, different lenses."""
    T1 = make_transform(rodrigues_to_matrix([0.004, -math.radians(toe_in_deg), 0.006]), [baseline_m, 0.002, 0.001])
    return _rig(target or default_target(), [("left", 560.0, np.eye(4)), ("right", 580.0, T1)])


def three_camera_rig(overlapping: bool = True, target: Chessboard | None = None) -> RigScene:
    """Three cameras on a bar. Overlapping: all look forward (0.08 m apart, small
    angles); not: the outer ones turned 40 degrees outwards, so a board seen by
    the left one is never seen whole by the right one (the middle one links them)."""
    yaw = math.radians(40.0 if not overlapping else 3.0)
    T1 = make_transform(rodrigues_to_matrix([0.0, yaw, 0.01]), [-0.08, 0.0, 0.0])
    T2 = make_transform(rodrigues_to_matrix([0.01, -yaw, 0.0]), [0.08, 0.003, 0.0])
    return _rig(target or default_target(), [("mid", 560.0, np.eye(4)), ("left", 540.0, T1), ("right", 600.0, T2)])


def non_overlapping_pair(target: Chessboard | None = None) -> RigScene:
    """Two cameras back to back (camera 1 turned 180 degrees about y, 0.15 m behind
    along x): they never see the board at the same time."""
    T1 = make_transform(rodrigues_to_matrix([0.0, math.pi - 0.05, 0.02]), [0.15, 0.01, -0.05])
    return _rig(target or default_target(), [("front", 560.0, np.eye(4)), ("back", 600.0, T1)])


def _sees(camera: RigCamera, T_camera_target: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """Pixels (N, 2) of every target point if all are in front and inside the image, else None."""
    P = points @ T_camera_target[:3, :3].T + T_camera_target[:3, 3]
    if np.any(P[:, 2] <= 0.05):
        return None
    # the board must face the camera (else the printed side is hidden)
    if (T_camera_target[:3, :3][:, 2] @ (T_camera_target[:3, 3])) <= 0:
        return None
    uv = project(P, camera.intrinsics, camera.distortion)
    w, h = camera.image_size
    lo, hi = MARGIN_PX, np.array([w - 1 - MARGIN_PX, h - 1 - MARGIN_PX])
    if not np.all(np.isfinite(uv)) or not np.all((uv >= lo) & (uv <= hi)):
        return None
    return uv


def _random_pose(
    camera: RigCamera, points: np.ndarray, rng: np.random.Generator, distance_m, max_tilt_deg
) -> np.ndarray:
    """``T_camera_target`` of a board at a random distance along a random pixel's
    ray, tilted up to ``max_tilt_deg`` (about a random in-plane axis) and rolled."""
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    w, h = camera.image_size
    K_inv = np.linalg.inv(camera.intrinsics.K)
    d = rng.uniform(*distance_m)
    tilt = math.radians(rng.uniform(5.0, max_tilt_deg))
    phi = rng.uniform(0.0, 2 * math.pi)
    roll = rng.uniform(-0.5, 0.5)
    R = rodrigues_to_matrix(tilt * np.array([math.cos(phi), math.sin(phi), 0.0])) @ rodrigues_to_matrix([0, 0, roll])
    ray = K_inv @ np.array([rng.uniform(0.25 * w, 0.75 * w), rng.uniform(0.25 * h, 0.75 * h), 1.0])
    return make_transform(R, ray / ray[2] * d - R @ centre)


@dataclass(frozen=True)
class PlanarRigViews:
    """Corner sets of planar rig views, in :func:`~camcal_ros.core.rig.calibrate_rig_planar`'s layout.

    object_points[k][i] (N, 3) metres / image_points[k][i] (N, 2) px, None where
    camera k did not see view i; T_cam0_target[i] the true board pose (4, 4).
    """

    object_points: list[list[np.ndarray | None]]
    image_points: list[list[np.ndarray | None]]
    T_cam0_target: list[np.ndarray]


def planar_observations(
    scene: RigScene,
    n_views: int,
    rng: np.random.Generator,
    noise_px: float = 0.2,
    require_all: bool = True,
    distance_m=(0.45, 1.1),
    max_tilt_deg: float = 45.0,
) -> PlanarRigViews:
    """Boards at unknown poses seen by the rig, with Gaussian corner noise.

    Each view aims the board at one camera (in turn) and keeps it if every
    camera (``require_all``) or that camera and at least one other sees it whole.
    """
    points = scene.target.object_points
    K = len(scene.cameras)
    obj: list[list[np.ndarray | None]] = [[] for _ in range(K)]
    img: list[list[np.ndarray | None]] = [[] for _ in range(K)]
    truth: list[np.ndarray] = []
    T_base_cam0 = scene.cameras[0].T_base_camera
    attempts = 0
    while len(truth) < n_views:
        attempts += 1
        if attempts > 500 * n_views:
            raise ConfigurationError("could not place boards that the rig's cameras see together; widen distance_m")
        aim = len(truth) % K
        T_aim_target = _random_pose(scene.cameras[aim], points, rng, distance_m, max_tilt_deg)
        T_base_target = scene.cameras[aim].T_base_camera @ T_aim_target
        uvs = [_sees(c, invert_transform(c.T_base_camera) @ T_base_target, points) for c in scene.cameras]
        seen = sum(uv is not None for uv in uvs)
        if uvs[aim] is None or (seen < K if require_all else seen < 2):
            continue
        for k, uv in enumerate(uvs):
            obj[k].append(points.copy() if uv is not None else None)
            img[k].append(uv + rng.normal(0.0, noise_px, uv.shape) if uv is not None else None)
        truth.append(invert_transform(T_base_cam0) @ T_base_target)
    return PlanarRigViews(obj, img, truth)


@dataclass(frozen=True)
class KnownPoseRigViews:
    """Each camera's own observations with tracked poses (calibrate_rig_known_poses' layout).

    object_points[k][j], image_points[k][j], T_world_tracked[k][j] (4, 4, metres, exact);
    T_offset: the true target offset (``T_tracked_target`` or ``T_world_target``);
    T_camera_target[k][j]: the true board pose in camera k (what :func:`render_observations` draws).
    """

    object_points: list[list[np.ndarray]]
    image_points: list[list[np.ndarray]]
    T_world_tracked: list[list[np.ndarray]]
    T_offset: np.ndarray
    T_camera_target: list[list[np.ndarray]]


def known_pose_observations(
    scene: RigScene,
    n_per_camera: int,
    rng: np.random.Generator,
    noise_px: float = 0.2,
    camera_on_tracked: bool = False,
    T_offset: np.ndarray | None = None,
    T_world_base: np.ndarray | None = None,
    distance_m=(0.45, 1.1),
    max_tilt_deg: float = 45.0,
) -> KnownPoseRigViews:
    """Tracked views, each aimed at one camera; every camera that sees the board whole records it.

    Static cameras (default): *base* is the world, the board rides on the tracked
    frame at ``T_offset = T_tracked_target``; ``T_world_tracked = T_world_camk
    T_camk_target inv(T_tracked_target)``. Cameras on the tracked frame: *base* is
    the tracked frame placed in the world by the pose, the board is fixed at
    ``T_offset = T_world_target``; ``T_world_tracked = T_world_target
    inv(T_tracked_camk T_camk_target)``.
    """
    if T_offset is None:
        T_offset = make_transform(rodrigues_to_matrix([0.1, -0.2, 0.3]), [0.02, -0.03, 0.05])
    points = scene.target.object_points
    K = len(scene.cameras)
    obj: list[list[np.ndarray]] = [[] for _ in range(K)]
    img: list[list[np.ndarray]] = [[] for _ in range(K)]
    poses: list[list[np.ndarray]] = [[] for _ in range(K)]
    truth: list[list[np.ndarray]] = [[] for _ in range(K)]
    attempts = 0
    aim = 0
    while min(len(p) for p in poses) < n_per_camera:
        attempts += 1
        if attempts > 500 * n_per_camera * K:
            raise ConfigurationError("could not place the tracked board in the cameras' views")
        if len(poses[aim]) >= n_per_camera:
            aim = (aim + 1) % K
            continue
        cam = scene.cameras[aim]
        T_cam_target = _random_pose(cam, points, rng, distance_m, max_tilt_deg)
        if camera_on_tracked:
            T_world_tracked = compose(T_offset, invert_transform(T_cam_target), invert_transform(cam.T_base_camera))
            T_base_target = compose(invert_transform(T_world_tracked), T_offset)
        else:
            T_world_tracked = compose(cam.T_base_camera, T_cam_target, invert_transform(T_offset))
            T_base_target = compose(T_world_tracked, T_offset)
        uvs = [_sees(c, invert_transform(c.T_base_camera) @ T_base_target, points) for c in scene.cameras]
        if uvs[aim] is None:
            continue
        for k, uv in enumerate(uvs):
            if uv is not None and len(poses[k]) < n_per_camera:
                obj[k].append(points.copy())
                img[k].append(uv + rng.normal(0.0, noise_px, uv.shape))
                poses[k].append(T_world_tracked)
                truth[k].append(invert_transform(scene.cameras[k].T_base_camera) @ T_base_target)
        aim = (aim + 1) % K
    return KnownPoseRigViews(obj, img, poses, T_offset, truth)


def render_views(
    scene: RigScene, T_cam0_target: list[np.ndarray], rng: np.random.Generator, noise_sigma: float = 2.0
) -> list[list[np.ndarray]]:
    """Rendered 8-bit images ``[camera][view]`` of boards at ``T_cam0_target`` (planar rig views)."""
    T_base_cam0 = scene.cameras[0].T_base_camera
    poses = [[invert_transform(c.T_base_camera) @ T_base_cam0 @ T for T in T_cam0_target] for c in scene.cameras]
    return render_observations(scene, poses, rng, noise_sigma)


def render_observations(
    scene: RigScene, T_camera_target: list[list[np.ndarray]], rng: np.random.Generator, noise_sigma: float = 2.0
) -> list[list[np.ndarray]]:
    """Rendered 8-bit images ``[camera][j]`` of the board at ``T_camera_target[camera][j]``.

    Grey background, 0.6 px blur, Gaussian noise of ``noise_sigma`` grey levels.
    """
    return [
        [
            render_target(
                scene.target,
                c.intrinsics,
                c.distortion,
                T,
                c.image_size,
                blur_sigma_px=0.6,
                noise_sigma=noise_sigma,
                background="gray",
                rng=rng,
            )
            for T in poses
        ]
        for c, poses in zip(scene.cameras, T_camera_target)
    ]


def write_image_folders(
    scene: RigScene, T_cam0_target: list[np.ndarray], root, rng: np.random.Generator, noise_sigma: float = 2.0
) -> list:
    """Render planar rig views into ``root/<camera>/<camera>_<iii>.png`` plus ``root/ground_truth.json``.

    What ``camcal calibrate-rig root/<camera> ...`` reads (paired by frame number);
    a camera that does not see a board whole still records its frame. Returns the
    camera folders (``pathlib.Path``), in camera order.
    """
    import json
    from pathlib import Path

    import cv2

    root = Path(root)
    images = render_views(scene, T_cam0_target, rng, noise_sigma)
    folders = []
    for camera, frames in zip(scene.cameras, images):
        folder = root / camera.name
        folder.mkdir(parents=True, exist_ok=True)
        for i, image in enumerate(frames):
            if not cv2.imwrite(str(folder / f"{camera.name}_{i:03d}.png"), image):
                raise ConfigurationError(f"could not write images into {folder}")
        folders.append(folder)
    truth = scene.ground_truth()
    truth["T_cam0_target"] = [np.asarray(T).tolist() for T in T_cam0_target]
    (root / "ground_truth.json").write_text(json.dumps(truth, indent=1))
    return folders
