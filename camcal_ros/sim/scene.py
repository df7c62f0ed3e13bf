"""A synthetic eye-to-hand scene: a camera fixed in the world, a board on a robot flange.

Frames (REP 103/105; ``T_a_b`` maps points of frame ``b`` into frame ``a``)::

    world --T_world_camera--> camera (optical: z forward, x right, y down)
    world --T_world_tracked--> tracked (robot flange / motion-capture body)
    tracked --T_tracked_target--> target (the board; its z points into the board)

so the camera sees the board at
``T_camera_target = inv(T_world_camera) @ T_world_tracked @ T_tracked_target``.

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
from ..core.transforms import compose, invert_transform, make_transform

__all__ = [
    "Scene",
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
    world_frame, optical_frame, tracked_frame : str
        Frame ids written to the messages / ground truth.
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

    def __post_init__(self) -> None:
        for name in ("T_world_camera", "T_tracked_target"):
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

    def T_camera_target(self, T_world_tracked: np.ndarray) -> np.ndarray:
        """Board in the camera frame for a tracked-frame pose."""
        return compose(self.T_camera_world, T_world_tracked, self.T_tracked_target)

    def T_world_tracked(self, T_camera_target: np.ndarray) -> np.ndarray:
        """Tracked-frame pose that puts the board at ``T_camera_target``."""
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
            "T_world_camera": np.asarray(self.T_world_camera).tolist(),
            "T_tracked_target": np.asarray(self.T_tracked_target).tolist(),
            "pose_noise_position_m": float(pose_noise_position_m),
            "pose_noise_angle_rad": float(pose_noise_angle_rad),
            "target": self.target.to_config(),
            "world_frame": self.world_frame,
            "optical_frame": self.optical_frame,
            "tracked_frame": self.tracked_frame,
        }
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
