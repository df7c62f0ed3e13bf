"""Render a planar target through a camera model, exactly, by inverse mapping.

Every output pixel is traced back through the lens: pixel ``(u, v)`` ->
:func:`~camcal_ros.core.projection.undistort_points` -> ray ``(x, y, 1)`` in the
camera optical frame -> intersection with the target plane ``z = 0`` of the
target frame -> ``target.intensity_at``. Any distortion model the projection
module implements works (plumb_bob, rational_polynomial, equidistant, skew), and
the rendered corners sit where :func:`~camcal_ros.core.projection.project` puts
the object points, to detection accuracy.

Anti-aliasing: a pixel's value is the mean of ``s x s`` point samples spread
over the pixel's square (pixel-centre convention: pixel ``(u, v)`` covers
``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]``), on a sheared "n-rooks" grid
(see :func:`_sample_offsets`). Only pixels whose 3x3
neighbourhood of centre samples is not uniform are supersampled; any straight
edge crossing a pixel separates some of those nine centres (they surround the
pixel), so every other pixel's samples all equal its centre sample and the
result is the same as supersampling everything, at a fraction of the cost.

How many samples are enough: the box filter over ``s x s`` point samples
quantises where an edge crosses a pixel, and the resulting corner errors (a
few hundredths of a pixel) repeat from view to view with the board's
geometry, so they do not average out in a calibration. On ``camcal synth``
recordings of 13-21 views without image noise, ``supersample=2`` moved fx, fy
and cy by 0.5-1.3 px (-1.6 to -3.4 formal sigma) with either detector of this
project; with 3 (the default) and 6 they stay within 1.5 and 1.9 sigma (at 6,
fx is off by 0.01-0.05 px). Use 3 or more where accuracy is judged against the
truth.

Rays of pixel centres depend only on the camera and are cached, so rendering a
sequence from one camera costs one plane intersection per pixel per frame plus
the edge pixels' samples.

Brightness: the board's reflectance (0 black, 1 white) maps to
``black_level .. white_level``; rays that miss the board see the background;
then optional vignetting, Gaussian blur and Gaussian noise; output uint8.

The harder conditions of real cameras that the renderer's ideal optics leave
out are added to a rendered frame by :func:`degrade` (seeded): interlaced
fields, analogue video noise (row jitter and horizontally correlated noise)
and JPEG compression. None of them moves the true corner positions on
average, so the renderer's ground truth stays the truth.
"""

from __future__ import annotations

import functools

import numpy as np

from ..core.errors import ConfigurationError, InvalidInputError
from ..core.intrinsics import Distortion, Intrinsics
from ..core.projection import undistort_points

__all__ = ["render_target", "clutter_background", "pixel_rays", "degrade"]

#: Largest supported image side: bounds memory (cached rays are 16 bytes per pixel).
_MAX_SIDE = 8192


def _check_size(image_size) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise InvalidInputError(f"image_size must be (width, height), got {image_size!r}") from None
    if not (8 <= width <= _MAX_SIDE and 8 <= height <= _MAX_SIDE):
        raise InvalidInputError(f"image_size must be between 8 and {_MAX_SIDE} pixels a side, got {width}x{height}")
    return width, height


@functools.lru_cache(maxsize=4)
def _center_rays(
    intrinsics: Intrinsics, distortion: Distortion, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    xy = undistort_points(np.stack([u.ravel(), v.ravel()], axis=1), intrinsics, distortion)
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    x.setflags(write=False)
    y.setflags(write=False)
    return x, y


def pixel_rays(intrinsics: Intrinsics, distortion: Distortion, image_size: tuple[int, int]) -> np.ndarray:
    """Undistorted normalised coordinates of every pixel centre (cached).

    Returns
    -------
    (height * width, 2) float64
        Row-major (``v`` slow); NaN where the lens model has no inverse.
    """
    width, height = _check_size(image_size)
    x, y = _center_rays(intrinsics, distortion, width, height)
    return np.stack([x, y], axis=1)


def clutter_background(image_size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A deterministic cluttered scene: flat-shaded overlapping shapes, values in [0.2, 0.8].

    Flat regions keep recordings small (they compress well) while giving the
    detector edges that are not the target to reject.

    Returns
    -------
    (height, width) float64
    """
    import cv2

    width, height = _check_size(image_size)
    scene = np.full((height, width), float(rng.uniform(0.4, 0.6)), dtype=np.float32)
    scale = max(width, height)
    for _ in range(int(rng.integers(25, 40))):
        value = float(rng.uniform(0.2, 0.8))
        kind = rng.integers(0, 3)
        cx, cy = rng.uniform(-0.1, 1.1) * width, rng.uniform(-0.1, 1.1) * height
        if kind == 0:  # rotated box
            w, h = rng.uniform(0.03, 0.3, size=2) * scale
            box = cv2.boxPoints(((cx, cy), (w, h), float(rng.uniform(0, 180))))
            cv2.fillConvexPoly(scene, np.round(box).astype(np.int32), value)
        elif kind == 1:  # disc
            cv2.circle(scene, (int(cx), int(cy)), int(rng.uniform(0.01, 0.12) * scale), value, -1)
        else:  # bar
            angle = rng.uniform(0, np.pi)
            length = rng.uniform(0.2, 1.0) * scale
            dx, dy = 0.5 * length * np.cos(angle), 0.5 * length * np.sin(angle)
            thickness = max(1, int(rng.uniform(0.003, 0.02) * scale))
            cv2.line(scene, (int(cx - dx), int(cy - dy)), (int(cx + dx), int(cy + dy)), value, thickness)
    return scene.astype(np.float64)


def _sample_offsets(s: int) -> tuple[np.ndarray, np.ndarray]:
    """``s*s`` sample offsets in a pixel, an "n-rooks" sheared grid.

    Sample ``(i, j)`` sits at ``((i + (j + 0.5)/s)/s, (j + (i + 0.5)/s)/s) - 0.5``:
    one sample in each of the ``s*s`` columns and rows of the pixel's fine grid,
    so an edge parallel to an image axis sees ``s*s`` coverage levels instead
    of ``s`` (a plain grid quantises edge positions to ``1/s`` pixel, which
    shows as ~0.1 px corner jitter at ``s = 3``). Mean offset is zero: the
    samples are centred on the pixel centre.
    """
    i, j = np.meshgrid(np.arange(s, dtype=float), np.arange(s, dtype=float), indexing="ij")
    du = (i + (j + 0.5) / s) / s - 0.5
    dv = (j + (i + 0.5) / s) / s - 0.5
    return du.ravel(), dv.ravel()


def _as_transform(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInputError(f"{name} must be a finite (4, 4) transform, got shape {T.shape}")
    return T


def _board_hits(x: np.ndarray, y: np.ndarray, R_target_camera: np.ndarray, o_target: np.ndarray, target) -> np.ndarray:
    """Reflectance where rays ``(x, y, 1)`` (camera frame) hit the board; NaN where not.

    ``o_target`` is the camera centre in the target frame. Only the printed side
    (facing target -z) is visible; its back and rays beyond the sheet give NaN.
    """
    out = np.full(x.shape[0], np.nan)
    if o_target[2] >= 0.0:
        return out  # camera behind the board plane: the printed side faces away
    R = R_target_camera
    # column by column: ~10x faster than an (N, 2) @ (2, 3) matmul
    dz = R[2, 0] * x + R[2, 1] * y + R[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = -o_target[2] / dz
    hit = np.nonzero(np.isfinite(lam) & (lam > 0.0))[0]
    lam, xh, yh = lam[hit], x[hit], y[hit]
    points = np.empty((hit.size, 2))
    points[:, 0] = o_target[0] + lam * (R[0, 0] * xh + R[0, 1] * yh + R[0, 2])
    points[:, 1] = o_target[1] + lam * (R[1, 0] * xh + R[1, 1] * yh + R[1, 2])
    out[hit] = target.intensity_at(points, background=np.nan)
    return out


def render_target(
    target,
    intrinsics: Intrinsics,
    distortion: Distortion,
    T_camera_target: np.ndarray,
    image_size: tuple[int, int],
    supersample: int = 3,
    blur_sigma_px: float = 0.0,
    noise_sigma: float = 0.0,
    vignetting: float = 0.0,
    background: str | np.ndarray = "clutter",
    rng: np.random.Generator | None = None,
    black_level: float = 0.08,
    white_level: float = 0.92,
) -> np.ndarray:
    """Render the target as the camera sees it.

    Parameters
    ----------
    target : Chessboard, Charuco or CircleGrid
        Anything with ``intensity_at(xy_target (N, 2) m, background) -> (N,)``.
    intrinsics : Intrinsics
    distortion : Distortion
        Any model; ``equidistant`` is the fisheye model.
    T_camera_target : (4, 4)
        Maps target-frame points (metres) into the camera optical frame.
    image_size : (width, height)
    supersample : int
        ``s``: ``s x s`` samples per edge pixel (1 disables anti-aliasing).
    blur_sigma_px : float
        Gaussian blur (defocus), pixels; 0 for none.
    noise_sigma : float
        Additive Gaussian noise, in 8-bit grey levels (0..255); needs ``rng``.
    vignetting : float
        Brightness falls by this fraction at the image corners, quadratically
        with the distance from the principal point (0 for none).
    background : {"clutter", "gray"} or (height, width) array
        What rays that miss the board see: a random scene from ``rng``
        (:func:`clutter_background`), uniform mid-grey, or a given image with
        values in [0, 1] (pass one to reuse a scene across frames).
    rng : numpy.random.Generator, optional
        Needed for ``"clutter"`` and for noise.
    black_level, white_level : float
        Brightness of black and white print, in [0, 1].

    Returns
    -------
    (height, width) uint8
    """
    import cv2

    width, height = _check_size(image_size)
    T_camera_target = _as_transform(T_camera_target, "T_camera_target")
    if int(supersample) != supersample or not 1 <= supersample <= 16:
        raise ConfigurationError(f"supersample must be an integer in 1..16, got {supersample!r}")
    supersample = int(supersample)
    for name, value in (("blur_sigma_px", blur_sigma_px), ("noise_sigma", noise_sigma), ("vignetting", vignetting)):
        if not (np.isfinite(value) and value >= 0.0):
            raise ConfigurationError(f"{name} must be finite and >= 0, got {value!r}")
    if vignetting >= 1.0:
        raise ConfigurationError(
            f"vignetting must be < 1 (fraction of brightness lost at the corners), got {vignetting}"
        )
    if not (0.0 <= black_level < white_level <= 1.0):
        raise ConfigurationError(f"need 0 <= black_level < white_level <= 1, got {black_level}, {white_level}")
    if (noise_sigma > 0 or (isinstance(background, str) and background == "clutter")) and rng is None:
        raise ConfigurationError("rng is required for noise and for the 'clutter' background")

    if isinstance(background, str):
        if background == "clutter":
            assert rng is not None  # checked above
            scene = clutter_background((width, height), rng)
        elif background == "gray":
            scene = np.full((height, width), 0.5)
        else:
            raise ConfigurationError(f"background must be 'clutter', 'gray' or an image, got {background!r}")
    else:
        scene = np.asarray(background, dtype=float)
        if scene.shape != (height, width):
            raise InvalidInputError(f"background image must have shape {(height, width)}, got {scene.shape}")

    T_target_camera = np.linalg.inv(T_camera_target)
    R_tc, o_t = T_target_camera[:3, :3], T_target_camera[:3, 3]

    # 1. centre samples
    ray_x, ray_y = _center_rays(intrinsics, distortion, width, height)
    centre = _board_hits(ray_x, ray_y, R_tc, o_t, target).reshape(height, width)

    # 2. pixels to supersample: a non-uniform 3x3 neighbourhood (off-board = -1)
    coded = np.where(np.isnan(centre), -1.0, centre).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(coded, kernel, borderType=cv2.BORDER_REPLICATE) != cv2.erode(
        coded, kernel, borderType=cv2.BORDER_REPLICATE
    )

    reflectance = centre.copy()
    if supersample > 1 and edge.any():
        v_idx, u_idx = np.nonzero(edge)
        du, dv = _sample_offsets(supersample)
        samples_uv = np.empty((v_idx.size, du.size, 2))
        samples_uv[:, :, 0] = u_idx[:, None] + du[None, :]
        samples_uv[:, :, 1] = v_idx[:, None] + dv[None, :]
        xy = undistort_points(samples_uv.reshape(-1, 2), intrinsics, distortion)
        values = _board_hits(xy[:, 0].copy(), xy[:, 1].copy(), R_tc, o_t, target).reshape(v_idx.size, du.size)
        board = black_level + (white_level - black_level) * values
        # samples off the board see the background of their pixel
        board = np.where(np.isnan(board), scene[v_idx, u_idx][:, None], board)
        pixel_value = board.mean(axis=1)
    image = np.where(np.isnan(reflectance), scene, black_level + (white_level - black_level) * reflectance)
    if supersample > 1 and edge.any():
        image[v_idx, u_idx] = pixel_value

    # 3. camera effects
    if vignetting > 0.0:
        u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
        r2 = (u - intrinsics.cx) ** 2 + (v - intrinsics.cy) ** 2
        corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]], dtype=float)
        r2_max = np.max((corners[:, 0] - intrinsics.cx) ** 2 + (corners[:, 1] - intrinsics.cy) ** 2)
        image = image * (1.0 - vignetting * r2 / r2_max)
    if blur_sigma_px > 0.0:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=float(blur_sigma_px), borderType=cv2.BORDER_REPLICATE)
    image = image * 255.0
    if noise_sigma > 0.0:
        assert rng is not None  # checked above
        image = image + rng.normal(0.0, float(noise_sigma), size=image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def degrade(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    interlace_px: float = 0.0,
    analogue_noise: float = 0.0,
    jpeg_quality: int | None = None,
) -> np.ndarray:
    """Add the artefacts of real video cameras to a rendered ``(H, W)`` uint8 frame.

    Applied in the order a camera chain applies them:

    1. ``interlace_px``: the two fields of an interlaced sensor exposed at
       different moments of a sideways motion: even rows shift by
       ``+interlace_px / 2``, odd rows by ``-interlace_px / 2`` (px, linear
       interpolation), so the truth stays the mid-exposure position and each
       corner sees a comb of ``interlace_px``.
    2. ``analogue_noise``: the analogue video link, in 8-bit grey levels: a
       per-row horizontal timebase jitter (zero-mean, ``0.02 x analogue_noise``
       px rms, at most 0.5 px) and noise of ``analogue_noise`` rms correlated
       along the rows (a 1-D Gaussian of 1.5 px, the link's bandwidth).
    3. ``jpeg_quality``: encoded and decoded as JPEG at that quality (1..100).

    Returns a new uint8 array of the same shape; ``image`` is left untouched.
    """
    import cv2

    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise InvalidInputError(f"degrade() takes an (H, W) uint8 image, got {image.dtype} of shape {image.shape}")
    for name, value in (("interlace_px", interlace_px), ("analogue_noise", analogue_noise)):
        if not (np.isfinite(value) and value >= 0.0):
            raise ConfigurationError(f"{name} must be finite and >= 0, got {value!r}")
    if jpeg_quality is not None and not (isinstance(jpeg_quality, (int, np.integer)) and 1 <= jpeg_quality <= 100):
        raise ConfigurationError(f"jpeg_quality must be an integer in 1..100 or None, got {jpeg_quality!r}")
    out: np.ndarray = image.astype(np.float32)
    h, w = out.shape
    shift = np.zeros(h, dtype=np.float32)
    if interlace_px > 0.0:
        shift += np.where(np.arange(h) % 2 == 0, 0.5, -0.5).astype(np.float32) * float(interlace_px)
    if analogue_noise > 0.0:
        jitter = rng.normal(0.0, 0.02 * float(analogue_noise), size=h)
        shift += np.clip(jitter, -0.5, 0.5).astype(np.float32)
    if np.any(shift != 0.0):
        # row v, column u samples the scene at u - shift[v]: the content moves by +shift
        map_u = np.arange(w, dtype=np.float32)[None, :] - shift[:, None]
        map_v = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
        out = cv2.remap(out, np.ascontiguousarray(map_u), map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if analogue_noise > 0.0:
        noise: np.ndarray = rng.normal(0.0, 1.0, size=(h, w)).astype(np.float32)
        noise = cv2.GaussianBlur(noise, (0, 0), sigmaX=1.5, sigmaY=1e-3)
        noise = noise * (float(analogue_noise) / max(float(noise.std()), 1e-6))
        out = out + noise
    out8: np.ndarray = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    if jpeg_quality is not None:
        ok, data = cv2.imencode(".jpg", out8, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise InvalidInputError("JPEG encoding failed")
        decoded = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        if decoded is None:
            raise InvalidInputError("JPEG decoding failed")
        out8 = decoded
    return out8
