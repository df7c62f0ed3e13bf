"""A synthetic scene: eye-to-hand (a camera fixed in the world, a board on a robot
flange) or eye-in-hand (the camera on the flange, the board fixed in the world).

Frames (REP 103/105; ``T_a_b`` maps points of frame ``b`` into frame ``a``)::

    world --T_world_camera--> camera (optical: z forward, x right, y down)
    world --T_world_tracked--> tracked (robot flange / motion-capture body)
    tracked --T_tracked_target--> target (the board; its z points into the board)

so, eye-to-hand (``camera_mount="static"``), the camera sees the board at
``T_camera_target = inv(T_world_camera) @ T_world_tracked @ T_tracked_target``;
eye-in-hand (``camera_mount="tracked"``)::

    tracked --T_tracked_camera--> camera        world --T_world_target--> target

and ``T_camera_target = inv(T_tracked_camera) @ inv(T_world_tracked) @ T_world_target``.

:class:`Scene` holds the fixed parts and writes the ground truth every synthetic
recording carries (:meth:`Scene.ground_truth`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.errors import ConfigurationError
from ..core.intrinsics import DISTORTION_COEFFICIENTS, Distortion, Intrinsics
from ..core.transforms import compose, invert_transform, make_transform, rodrigues_to_matrix

__all__ = [
    "Scene",
    "CAMERA_MOUNTS",
    "default_T_tracked_camera",
    "default_T_world_target",
    "DEFAULT_DISTORTION",
    "default_intrinsics",
    "default_T_world_camera",
    "look_at",
    "distortion_for",
]

#: Distortion of a typical small industrial lens, per model (CameraInfo D order).
DEFAULT_DISTORTION: dict[str, tuple[float, ...]] = {
    "none": (),
    "plumb_bob": (-0.12, 0.05, 0.001, -0.0005, 0.0),
    "rational_polynomial": (-0.12, 0.05, 0.001, -0.0005, 0.0, 0.02, 0.01, 0.0),
    "equidistant": (0.05, -0.01, 0.002, 0.0),
}


def default_intrinsics(image_size: tuple[int, int], skew: float = 0.0) -> Intrinsics:
    """A plausible camera for ``image_size``: fx = 0.9375 * width (600 px at 640x480,
    a ~56 deg horizontal field of view), slightly non-square pixels, and a principal
    point a little off centre so that a calibration has something to find."""
    width, height = image_size
    fx = 0.9375 * width
    return Intrinsics(
        fx=fx, fy=1.003 * fx, cx=(width - 1) / 2 + 0.004 * width, cy=(height - 1) / 2 - 0.003 * height, skew=skew
    )


def look_at(eye_world, target_world, up_world=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_camera`` of an optical frame at ``eye`` looking at ``target``.

    Optical frame: z along the line of sight, x to the right of the image, y down.
    """
    eye = np.asarray(eye_world, dtype=float)
    forward = np.asarray(target_world, dtype=float) - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise ConfigurationError("look_at: eye and target coincide")
    z = forward / norm
    x = np.cross(z, np.asarray(up_world, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise ConfigurationError("look_at: line of sight is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


def default_T_world_camera() -> np.ndarray:
    """The camera 1.0 m above the floor, looking 20 deg down along world +x."""
    pitch = math.radians(20.0)
    return look_at([0.0, 0.0, 1.0], [math.cos(pitch), 0.0, 1.0 - math.sin(pitch)])


#: ``camera_mount`` values: eye-to-hand, eye-in-hand.
CAMERA_MOUNTS = ("static", "tracked")


def default_T_tracked_camera() -> np.ndarray:
    """A wrist camera: 70 mm beside and 50 mm ahead of the flange, looking along it, tilted 8 deg."""
    return make_transform(rodrigues_to_matrix([math.radians(8.0), 0.0, 0.0]), [0.0, -0.07, 0.05])


def default_T_world_target() -> np.ndarray:
    """The board flat on a table 0.75 m high, its front (-z) facing up."""
    return make_transform(rodrigues_to_matrix([math.pi, 0.0, 0.0]), [0.65, 0.35, 0.751])


@dataclass(frozen=True)
class Scene:
    """The fixed parts of a synthetic recording.

    Attributes
    ----------
    target : Chessboard, Charuco or CircleGrid
    intrinsics : Intrinsics
        The true camera.
    distortion : Distortion
        The true lens.
    image_size : (width, height)
    T_world_camera : (4, 4)
        Camera optical frame in the world.
    T_tracked_target : (4, 4)
        Board on the tracked body (identity: the board frame is the tracked frame).
        Eye-to-hand only.
    world_frame, optical_frame, tracked_frame : str
        Frame ids written to the messages / ground truth.
    camera_mount : {"static", "tracked"}
        Eye-to-hand (``T_world_camera`` and ``T_tracked_target`` hold) or
        eye-in-hand (``T_tracked_camera`` and ``T_world_target`` hold).
    T_tracked_camera : (4, 4)
        Eye-in-hand: the camera optical frame on the tracked body.
    T_world_target : (4, 4)
        Eye-in-hand: the board in the world.
    """

    target: Any
    intrinsics: Intrinsics
    distortion: Distortion
    image_size: tuple[int, int]
    T_world_camera: np.ndarray = field(default_factory=default_T_world_camera)
    T_tracked_target: np.ndarray = field(default_factory=lambda: np.eye(4))
    world_frame: str = "world"
    optical_frame: str = "camera_optical_frame"
    tracked_frame: str = "tool0"
    camera_mount: str = "static"
    T_tracked_camera: np.ndarray = field(default_factory=default_T_tracked_camera)
    T_world_target: np.ndarray = field(default_factory=default_T_world_target)

    def __post_init__(self) -> None:
        if self.camera_mount not in CAMERA_MOUNTS:
            raise ConfigurationError(f"camera_mount must be one of {CAMERA_MOUNTS}, got {self.camera_mount!r}")
        for name in ("T_world_camera", "T_tracked_target", "T_tracked_camera", "T_world_target"):
            T = np.array(getattr(self, name), dtype=float)
            invert_transform(T)  # validates: (4, 4), orthonormal rotation
            T.setflags(write=False)
            object.__setattr__(self, name, T)
        width, height = (int(v) for v in self.image_size)
        if width < 16 or height < 16:
            raise ConfigurationError(f"image_size must be at least 16x16, got {width}x{height}")
        object.__setattr__(self, "image_size", (width, height))

    @property
    def T_camera_world(self) -> np.ndarray:
        return invert_transform(self.T_world_camera)

    @property
    def eye_in_hand(self) -> bool:
        return self.camera_mount == "tracked"

    def T_camera_target(self, T_world_tracked: np.ndarray) -> np.ndarray:
        """Board in the camera frame for a tracked-frame pose."""
        if self.eye_in_hand:
            return compose(
                invert_transform(self.T_tracked_camera), invert_transform(T_world_tracked), self.T_world_target
            )
        return compose(self.T_camera_world, T_world_tracked, self.T_tracked_target)

    def T_world_tracked(self, T_camera_target: np.ndarray) -> np.ndarray:
        """Tracked-frame pose that puts the board at ``T_camera_target``."""
        if self.eye_in_hand:
            return compose(
                self.T_world_target, invert_transform(T_camera_target), invert_transform(self.T_tracked_camera)
            )
        return compose(self.T_world_camera, T_camera_target, invert_transform(self.T_tracked_target))

    def ground_truth(
        self,
        pose_noise_position_m: float = 0.0,
        pose_noise_angle_rad: float = 0.0,
        extra: dict | None = None,
    ) -> dict:
        """The ``camcal.ground_truth`` JSON object.

        Fixed keys (outside checks read them): ``fx fy cx cy skew`` (px),
        ``distortion_model``, ``D`` (CameraInfo order), ``width height`` (px),
        ``T_world_camera`` and ``T_tracked_target`` (4x4 row-major nested lists,
        metres), ``pose_noise_position_m`` and ``pose_noise_angle_rad`` (1-sigma
        of the published pose error). Further keys come from ``extra``.

        Eye-in-hand scenes (``camera_mount: tracked``) have no fixed
        ``T_world_camera`` / ``T_tracked_target``: instead of those two keys they
        carry ``T_tracked_camera`` (the transform a URDF joint would hold),
        its inverse ``T_camera_tracked`` (what report.json keeps), and
        ``T_world_target``. Every scene carries ``camera_mount``.
        """
        K = self.intrinsics
        out = {
            "fx": K.fx,
            "fy": K.fy,
            "cx": K.cx,
            "cy": K.cy,
            "skew": K.skew,
            "distortion_model": self.distortion.model,
            "D": [float(c) for c in self.distortion.coefficients],
            "width": self.image_size[0],
            "height": self.image_size[1],
            "camera_mount": self.camera_mount,
            "pose_noise_position_m": float(pose_noise_position_m),
            "pose_noise_angle_rad": float(pose_noise_angle_rad),
            "target": self.target.to_config(),
            "world_frame": self.world_frame,
            "optical_frame": self.optical_frame,
            "tracked_frame": self.tracked_frame,
        }
        if self.eye_in_hand:
            out["T_tracked_camera"] = np.asarray(self.T_tracked_camera).tolist()
            out["T_camera_tracked"] = invert_transform(self.T_tracked_camera).tolist()
            out["T_world_target"] = np.asarray(self.T_world_target).tolist()
        else:
            out["T_world_camera"] = np.asarray(self.T_world_camera).tolist()
            out["T_tracked_target"] = np.asarray(self.T_tracked_target).tolist()
        if extra:
            clash = set(extra) & set(out)
            if clash:
                raise ConfigurationError(f"ground truth extra keys clash with fixed ones: {sorted(clash)}")
            out.update(extra)
        return out


def distortion_for(model: str, coefficients: tuple[float, ...] | None = None) -> Distortion:
    """``Distortion(model, coefficients)``, with :data:`DEFAULT_DISTORTION` when none are given."""
    if model not in DISTORTION_COEFFICIENTS:
        raise ConfigurationError(f"unknown distortion model {model!r}; use one of {sorted(DISTORTION_COEFFICIENTS)}")
    if coefficients is None:
        coefficients = DEFAULT_DISTORTION[model]
    n = len(DISTORTION_COEFFICIENTS[model])
    if len(coefficients) > n:
        raise ConfigurationError(f"{model} takes at most {n} coefficients, got {len(coefficients)}")
    return Distortion(model, tuple(coefficients))
