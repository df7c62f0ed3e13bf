"""Seeded chessboard views under the conditions that defeat detectors on real cameras.

Each :class:`Condition` names one hard case (blur, small squares, JPEG,
interlace, analogue noise, strong tilt, vignetting, and the combination the
held-out 640x480 camera showed: small squares, blur and noise at once).
:func:`hard_view` renders view ``seed`` of a condition through
:func:`~camcal_ros.sim.render.render_target` and
:func:`~camcal_ros.sim.render.degrade`, and returns the image with the true
corner positions (``project`` of the object points, pixels ``(u, v)``, ``(0, 0)``
the centre of the top-left pixel).

:func:`empty_view` renders the same camera's clutter without a board (for
false-positive counts). Both are deterministic in ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.intrinsics import Distortion, Intrinsics
from ..core.projection import project
from ..core.targets import Chessboard
from ..core.transforms import make_transform, rodrigues_to_matrix
from .render import clutter_background, degrade, render_target

__all__ = ["Condition", "CONDITIONS", "HardView", "hard_view", "empty_view"]

#: the camera of every hard view: 640x480, mild barrel distortion
IMAGE_SIZE = (640, 480)
INTRINSICS = Intrinsics(600.0, 600.0, 319.5, 239.5, 0.0)
DISTORTION = Distortion("plumb_bob", (-0.08, 0.02, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class Condition:
    """One hard case. Ranges are ``(low, high)``, drawn uniformly per view.

    ``square_px``: imaged square side at the board centre (sets the distance);
    ``tilt_deg``: angle between the board normal and the optical axis;
    ``blur_sigma_px``: Gaussian defocus; ``noise``: sensor noise, 8-bit grey
    levels rms; ``vignetting``: brightness lost at the image corners; the rest
    as in :func:`~camcal_ros.sim.render.degrade`.
    """

    name: str
    board: tuple[int, int] = (9, 6)  # inner corners (cols, rows)
    square_px: tuple[float, float] = (28.0, 36.0)
    tilt_deg: tuple[float, float] = (5.0, 35.0)
    blur_sigma_px: tuple[float, float] = (0.6, 0.9)
    noise: float = 1.5
    vignetting: float = 0.0
    jpeg_quality: tuple[int, int] | None = None
    interlace_px: float = 0.0
    analogue_noise: float = 0.0
    contrast: tuple[float, float] = (0.08, 0.92)  # black and white print levels


CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition("sharp"),
        Condition("blur_1.5", blur_sigma_px=(1.3, 1.7)),
        Condition("blur_3", blur_sigma_px=(2.7, 3.0), square_px=(30.0, 40.0)),
        Condition("small_12px", square_px=(12.0, 14.0), tilt_deg=(0.0, 25.0)),
        Condition("jpeg_30-70", jpeg_quality=(30, 70), blur_sigma_px=(0.7, 1.2)),
        Condition("interlace", interlace_px=1.0, blur_sigma_px=(0.6, 1.0)),
        Condition("analogue", analogue_noise=6.0, blur_sigma_px=(0.8, 1.2)),
        Condition("tilt_60", tilt_deg=(55.0, 65.0), square_px=(34.0, 40.0)),
        Condition("vignetting", vignetting=0.6, contrast=(0.15, 0.6)),
        # the held-out 640x480 camera: a 13x12-corner board, squares of 20-25 px, blur
        Condition(
            "old_camera_13x12",
            board=(13, 12),
            square_px=(19.0, 24.0),
            tilt_deg=(5.0, 40.0),
            blur_sigma_px=(1.4, 2.4),
            noise=3.0,
            jpeg_quality=(60, 85),
            analogue_noise=2.0,
        ),
        # the same board steeply tilted: where OpenCV's detectors disagree with each other
        Condition(
            "tilt_blur_13x12",
            board=(13, 12),
            square_px=(19.0, 24.0),
            tilt_deg=(40.0, 60.0),
            blur_sigma_px=(1.5, 2.5),
            noise=3.0,
            jpeg_quality=(60, 85),
            analogue_noise=2.0,
        ),
    )
}


@dataclass(frozen=True)
class HardView:
    """A rendered view: ``image`` (H, W) uint8, ``board``, ``truth_uv`` (rows*cols, 2)
    true corner pixels in id order, and the parameters drawn for it."""

    image: np.ndarray
    board: Chessboard
    truth_uv: np.ndarray
    condition: str
    seed: int
    params: dict


def _pose(board: Chessboard, rng: np.random.Generator, condition: Condition) -> np.ndarray:
    """T_camera_target: the board's centre near the image centre at the distance
    that images its squares at the drawn size, tilted about a random in-plane axis."""
    x0, y0, x1, y1 = board.extent_m
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    square_px = rng.uniform(*condition.square_px)
    z = INTRINSICS.fx * board.square_size_m / square_px
    tilt = np.radians(rng.uniform(*condition.tilt_deg))
    axis_angle = rng.uniform(0.0, 2 * np.pi)
    roll = rng.uniform(-np.pi, np.pi)
    R = rodrigues_to_matrix(tilt * np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])) @ rodrigues_to_matrix(
        [0.0, 0.0, roll]
    )
    # keep the tilted sheet inside the frame: shift by at most a tenth of the free room
    shift = rng.uniform(-0.04, 0.04, 2) * z
    return make_transform(R, np.array([shift[0], shift[1], z]) - R @ centre)


def _inside(uv: np.ndarray, margin: float) -> bool:
    w, h = IMAGE_SIZE
    return bool(
        np.all(np.isfinite(uv))
        and uv[:, 0].min() >= margin
        and uv[:, 1].min() >= margin
        and uv[:, 0].max() <= w - 1 - margin
        and uv[:, 1].max() <= h - 1 - margin
    )


def hard_view(condition: str | Condition, seed: int) -> HardView:
    """Render view ``seed`` of ``condition`` (a name from :data:`CONDITIONS`).

    The pose is redrawn (same seed stream) until the whole sheet, quiet zone
    included, is inside the frame.
    """
    c = CONDITIONS[condition] if isinstance(condition, str) else condition
    rng = np.random.default_rng([seed, sum(map(ord, c.name))])
    board = Chessboard(c.board[0], c.board[1], 0.02)
    x0, y0, x1, y1 = board.extent_m
    sheet = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=float)
    for _ in range(200):
        T = _pose(board, rng, c)
        corners_cam = sheet @ T[:3, :3].T + T[:3, 3]
        if _inside(project(corners_cam, INTRINSICS, DISTORTION), 4.0):
            break
    else:  # pragma: no cover - the conditions above always fit
        raise RuntimeError(f"no pose of condition {c.name!r} fits the frame")
    blur = float(rng.uniform(*c.blur_sigma_px))
    black, white = c.contrast
    image = render_target(
        board,
        INTRINSICS,
        DISTORTION,
        T,
        IMAGE_SIZE,
        blur_sigma_px=blur,
        noise_sigma=c.noise,
        vignetting=c.vignetting,
        background="clutter",
        rng=rng,
        black_level=black,
        white_level=white,
    )
    quality = None if c.jpeg_quality is None else int(rng.integers(c.jpeg_quality[0], c.jpeg_quality[1] + 1))
    if quality is not None or c.interlace_px or c.analogue_noise:
        image = degrade(image, rng, interlace_px=c.interlace_px, analogue_noise=c.analogue_noise, jpeg_quality=quality)
    points_cam = board.object_points @ T[:3, :3].T + T[:3, 3]
    truth = project(points_cam, INTRINSICS, DISTORTION)
    truth.setflags(write=False)
    image.setflags(write=False)
    params = {"blur_sigma_px": blur, "jpeg_quality": quality, "T_camera_target": T}
    return HardView(image, board, truth, c.name, int(seed), params)


def empty_view(seed: int, condition: str | Condition = "sharp") -> np.ndarray:
    """Clutter with no board, through the same camera effects as ``condition``."""
    c = CONDITIONS[condition] if isinstance(condition, str) else condition
    rng = np.random.default_rng([seed, 7919])
    scene = clutter_background(IMAGE_SIZE, rng)
    import cv2

    blur = float(rng.uniform(*c.blur_sigma_px))
    image = cv2.GaussianBlur(scene * 255.0, (0, 0), blur) + rng.normal(0.0, c.noise, scene.shape)
    image = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    quality = None if c.jpeg_quality is None else int(c.jpeg_quality[0])
    if quality is not None or c.interlace_px or c.analogue_noise:
        image = degrade(image, rng, interlace_px=c.interlace_px, analogue_noise=c.analogue_noise, jpeg_quality=quality)
    return image
