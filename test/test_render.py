"""The renderer puts the board exactly where the camera model says it is.

Synthetic ground truth is only as good as the renderer: a renderer that is off
by a tenth of a pixel would make every synthetic accuracy test meaningless.
Three levels of evidence:

1. every sample the renderer takes on the board plane projects (forward, with
   ``project``) back onto the pixel position it was taken for, to 1e-6 px;
2. supersampling only the edge pixels gives the same image as supersampling
   every pixel (a brute-force reference written here);
3. corners found by the detector in rendered images agree with ``project`` of
   the object points to <= 0.05 px RMS (the detector's own accuracy on sharp
   synthetic edges is a few hundredths of a pixel).
"""

from __future__ import annotations

import numpy as np
import pytest

from camcal_ros.core.errors import ConfigurationError, InvalidInputError
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.projection import project, undistort_points
from camcal_ros.core.targets import Charuco, Chessboard, CircleGrid
from camcal_ros.core.transforms import make_transform, rodrigues_to_matrix
from camcal_ros.sim.render import _sample_offsets, clutter_background, degrade, render_target

CAMERAS = {
    "plumb_bob": (Intrinsics(600.0, 602.0, 318.5, 241.2, 0.0), Distortion("plumb_bob", (-0.12, 0.05, 0.001, -0.0005, 0.0))),
    "equidistant": (Intrinsics(380.0, 381.0, 322.0, 236.5, 0.0), Distortion("equidistant", (0.05, -0.01, 0.002, 0.0))),
    "rational_skew": (
        Intrinsics(590.0, 588.0, 316.0, 244.0, 1.5),
        Distortion("rational_polynomial", (-0.2, 0.08, 0.0005, 0.0003, 0.0, 0.02, 0.01, 0.0)),
    ),
}
SIZE = (640, 480)
BOARD = Chessboard(9, 6, 0.025)


def _board_facing_camera(R, distance_m, shift=(0.0, 0.0), target=BOARD) -> np.ndarray:
    """T_camera_target: board centre on the optical axis at ``distance_m`` (shifted), rotated by R."""
    x0, y0, x1, y1 = target.extent_m
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    return make_transform(R, np.array([shift[0], shift[1], distance_m]) - R @ centre)


def _random_views(rng, n, max_tilt_rad, target=BOARD, distance=(0.45, 0.9), fx=600.0):
    """Views at distances scaled to the focal length (same board size in pixels)."""
    distance = (distance[0] * fx / 600.0, distance[1] * fx / 600.0)
    for _ in range(n):
        axis = rng.normal(size=3)
        axis[2] *= 0.3  # mostly tilt, a little roll
        angle = rng.uniform(0.1, max_tilt_rad)
        R = rodrigues_to_matrix(angle * axis / np.linalg.norm(axis))
        z = rng.uniform(*distance)
        yield _board_facing_camera(R, z, rng.uniform(-0.08, 0.08, 2) * z, target)


class _RecordingTarget:
    """A chessboard that remembers every point the renderer samples on it."""

    def __init__(self, board):
        self.board = board
        self.extent_m = board.extent_m
        self.calls = []

    def intensity_at(self, xy, background=1.0):
        self.calls.append(np.array(xy, dtype=float))
        return self.board.intensity_at(xy, background=background)


@pytest.mark.parametrize("camera", sorted(CAMERAS))
def test_every_sample_projects_back_onto_its_pixel_position(camera):
    intrinsics, distortion = CAMERAS[camera]
    target = _RecordingTarget(BOARD)
    T = _board_facing_camera(rodrigues_to_matrix([0.4, -0.3, 0.2]), 0.6, (0.02, -0.01))
    render_target(target, intrinsics, distortion, T, SIZE, supersample=3, background="gray")
    centres, subsamples = target.calls
    assert len(centres) > 20_000 and len(subsamples) > 9 * 1000

    def pixel_positions(xy):
        points = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
        return project(points @ T[:3, :3].T + T[:3, 3], intrinsics, distortion)

    uv = pixel_positions(centres)
    np.testing.assert_allclose(uv - np.round(uv), 0.0, atol=1e-6)  # pixel centres are integers
    uv = pixel_positions(subsamples)
    du, dv = _sample_offsets(3)
    frac = (uv - np.round(uv)).reshape(-1, 9, 2)  # 9 samples per pixel, in offset order
    np.testing.assert_allclose(frac[:, :, 0], np.broadcast_to(du, frac.shape[:2]), atol=1e-6)
    np.testing.assert_allclose(frac[:, :, 1], np.broadcast_to(dv, frac.shape[:2]), atol=1e-6)


def test_sample_offsets_cover_the_pixel_symmetrically():
    for s in (2, 3, 5):
        du, dv = _sample_offsets(s)
        assert np.all(np.abs(du) < 0.5) and np.all(np.abs(dv) < 0.5)
        assert abs(du.mean()) < 1e-12 and abs(dv.mean()) < 1e-12
        # n-rooks: s*s distinct columns and rows
        assert len(np.unique(np.round(du, 9))) == s * s and len(np.unique(np.round(dv, 9))) == s * s


def _brute_force(target, intrinsics, distortion, T_camera_target, size, s, black=0.08, white=0.92):
    """Reference: supersample every pixel, intersect by solving for the plane point."""
    width, height = size
    du, dv = _sample_offsets(s)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    uv = np.stack([(u.ravel()[:, None] + du).ravel(), (v.ravel()[:, None] + dv).ravel()], axis=1)
    xy = undistort_points(uv, intrinsics, distortion)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    R, t = T_camera_target[:3, :3], T_camera_target[:3, 3]
    # points R p + t = lam * ray with p_z = 0:  [R_:,0  R_:,1  -ray] (px, py, lam) = -t
    # one 3x3 system per sample, solved batched
    finite = np.all(np.isfinite(rays), axis=1)
    A = np.empty((int(finite.sum()), 3, 3))
    A[:, :, 0], A[:, :, 1], A[:, :, 2] = R[:, 0], R[:, 1], -rays[finite]
    solution = np.linalg.solve(A, np.broadcast_to(-t, (len(A), 3))[:, :, None])[:, :, 0]
    values = np.full(len(rays), np.nan)
    index = np.nonzero(finite)[0]
    front = solution[:, 2] > 0
    values[index[front]] = target.intensity_at(solution[front, :2], background=np.nan)
    image = np.where(np.isnan(values), 0.5, black + (white - black) * values).reshape(height * width, s * s)
    return np.clip(np.rint(image.mean(axis=1).reshape(height, width) * 255), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("camera", ["plumb_bob", "rational_skew"])
def test_edge_only_supersampling_equals_supersampling_everything(camera):
    intrinsics, distortion = CAMERAS[camera]
    scale = 0.25  # a 160x120 image keeps the per-sample reference fast
    small = Intrinsics(intrinsics.fx * scale, intrinsics.fy * scale, intrinsics.cx * scale,
                       intrinsics.cy * scale, intrinsics.skew * scale)
    size = (160, 120)
    T = _board_facing_camera(rodrigues_to_matrix([0.5, 0.35, 0.3]), 0.5, (0.03, 0.02))
    fast = render_target(BOARD, small, distortion, T, size, supersample=3, background="gray")
    reference = _brute_force(BOARD, small, distortion, T, size, 3)
    difference = np.abs(fast.astype(int) - reference.astype(int))
    assert difference.max() <= 1  # rounding of an exactly-halfway mean may differ
    assert np.count_nonzero(difference) <= 5
    assert len(np.unique(fast)) >= 10  # the board is really in the picture, with grey edges


@pytest.mark.parametrize("camera", ["plumb_bob", "equidistant", "rational_skew"])
def test_detected_corners_agree_with_projection(camera):
    """Chessboard corners found by core.detect lie where project() puts the object points.

    Tolerance 0.05 px RMS over all corners of 6 views tilted up to 35 degrees:
    supersample=5 and a defocus of 1 px keep aliasing well below the detector's
    own error (measured ~0.03-0.04 px here).
    """
    from camcal_ros.core.detection import detect

    intrinsics, distortion = CAMERAS[camera]
    rng = np.random.default_rng(7)
    squared = []
    for T in _random_views(rng, 6, np.radians(35.0), fx=intrinsics.fx):
        image = render_target(BOARD, intrinsics, distortion, T, SIZE, supersample=5, blur_sigma_px=1.0,
                              background="clutter", rng=rng)
        detection = detect(image, BOARD)
        assert detection is not None, "a rendered board in full view must be detected"
        points = detection.object_points @ T[:3, :3].T + T[:3, 3]
        residual = detection.image_points - project(points, intrinsics, distortion)
        squared.append(np.sum(residual**2, axis=1))
    rms = float(np.sqrt(np.mean(np.concatenate(squared))))
    assert rms <= 0.05, f"{camera}: corner RMS {rms:.4f} px"


@pytest.mark.parametrize("target", [
    Charuco(7, 5, 0.03, 0.022, "DICT_4X4_50"),
    CircleGrid(7, 5, 0.03),
], ids=["charuco", "circles"])
def test_other_targets_render_and_are_detected_where_projected(target):
    from camcal_ros.core.detection import detect

    intrinsics, distortion = CAMERAS["plumb_bob"]
    rng = np.random.default_rng(3)
    T = next(_random_views(rng, 1, np.radians(20.0), target, distance=(0.45, 0.5)))
    image = render_target(target, intrinsics, distortion, T, SIZE, supersample=4, blur_sigma_px=0.8,
                          background="gray", rng=rng)
    detection = detect(image, target)
    assert detection is not None and len(detection.ids) >= 0.8 * len(target.object_points)
    residual = detection.image_points - project(detection.object_points @ T[:3, :3].T + T[:3, 3], intrinsics, distortion)
    assert np.sqrt(np.mean(np.sum(residual**2, axis=1))) < 0.15  # circle centres: perspective bias of blobs


def test_board_behind_the_camera_or_seen_from_behind_shows_only_background():
    intrinsics, distortion = CAMERAS["plumb_bob"]
    behind = _board_facing_camera(np.eye(3), -0.5)
    back_side = _board_facing_camera(rodrigues_to_matrix([np.pi, 0.0, 0.0]), 0.5)  # printed side away
    for T in (behind, back_side):
        image = render_target(BOARD, intrinsics, distortion, T, SIZE, background="gray")
        assert np.all(image == 128)


def test_same_seed_same_image_and_clutter_differs_between_seeds():
    intrinsics, distortion = CAMERAS["plumb_bob"]
    T = _board_facing_camera(np.eye(3), 0.6)
    images = [render_target(BOARD, intrinsics, distortion, T, (320, 240), noise_sigma=2.0, rng=np.random.default_rng(s))
              for s in (1, 1, 2)]
    np.testing.assert_array_equal(images[0], images[1])
    assert np.count_nonzero(images[0] != images[2]) > 1000
    scene = clutter_background((320, 240), np.random.default_rng(5))
    assert scene.shape == (240, 320) and 0.2 <= scene.min() and scene.max() <= 0.8


def test_vignetting_darkens_the_corners_by_the_given_fraction():
    intrinsics, distortion = CAMERAS["plumb_bob"]
    T = _board_facing_camera(np.eye(3), -1.0)  # nothing but background
    image = render_target(BOARD, intrinsics, distortion, T, SIZE, vignetting=0.4, background="gray")
    corners = [(0, 0), (0, SIZE[0] - 1), (SIZE[1] - 1, 0), (SIZE[1] - 1, SIZE[0] - 1)]
    farthest = max(corners, key=lambda vu: (vu[1] - intrinsics.cx) ** 2 + (vu[0] - intrinsics.cy) ** 2)
    assert image[farthest] == np.rint(0.5 * 255 * 0.6)  # the farthest corner loses exactly 40 %
    assert all(image[c] < 100 for c in corners)
    assert image[int(round(intrinsics.cy)), int(round(intrinsics.cx))] >= 127  # within a pixel of the centre


def test_invalid_arguments_are_rejected_with_their_names():
    intrinsics, distortion = CAMERAS["plumb_bob"]
    T = _board_facing_camera(np.eye(3), 0.6)
    with pytest.raises(ConfigurationError, match="supersample"):
        render_target(BOARD, intrinsics, distortion, T, SIZE, supersample=0, background="gray")
    with pytest.raises(ConfigurationError, match="rng"):
        render_target(BOARD, intrinsics, distortion, T, SIZE, noise_sigma=1.0, background="gray")
    with pytest.raises(InvalidInputError, match="background image"):
        render_target(BOARD, intrinsics, distortion, T, SIZE, background=np.zeros((10, 10)))
    with pytest.raises(InvalidInputError, match="T_camera_target"):
        render_target(BOARD, intrinsics, distortion, np.eye(3), SIZE, background="gray")
    with pytest.raises(InvalidInputError, match="image_size"):
        render_target(BOARD, intrinsics, distortion, T, (4, 4), background="gray")


# --------------------------------------------------------------------------- degrade (real-camera artefacts)


def _vertical_edge(width=64, height=48, at=31.3):
    """A dark-to-light vertical edge at ``u = at`` (px), box-filtered into pixels."""
    u = np.arange(width, dtype=float)
    coverage = np.clip(u + 0.5 - at, 0.0, 1.0)  # fraction of each pixel right of the edge
    row = 40.0 + 160.0 * coverage
    return np.clip(np.rint(np.tile(row, (height, 1))), 0, 255).astype(np.uint8)


def _edge_position(image) -> np.ndarray:
    """Per-row edge position (px) from the grey-level step: u where the row crosses mid-grey."""
    rows = image.astype(float)
    lo, hi = rows[:, :10].mean(axis=1, keepdims=True), rows[:, -10:].mean(axis=1, keepdims=True)
    fraction = (rows - lo) / (hi - lo)
    return (1.0 - fraction).sum(axis=1) - 0.5  # the dark part's width, in pixel-centre coordinates


def test_degrade_is_seeded_and_leaves_its_input_alone():
    image = _vertical_edge()
    before = image.copy()
    a = degrade(image, np.random.default_rng(3), interlace_px=1.0, analogue_noise=4.0, jpeg_quality=50)
    b = degrade(image, np.random.default_rng(3), interlace_px=1.0, analogue_noise=4.0, jpeg_quality=50)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(image, before)
    assert a.dtype == np.uint8 and a.shape == image.shape


def test_interlace_combs_the_edge_without_moving_it():
    """Even rows move by +d/2, odd rows by -d/2: a comb of d px around the true edge."""
    image = _vertical_edge()
    out = degrade(image, np.random.default_rng(0), interlace_px=1.2)
    edge = _edge_position(out)
    assert abs(edge[0::2].mean() - edge[1::2].mean() - 1.2) < 0.05
    assert abs(edge.mean() - _edge_position(image).mean()) < 0.02


def test_analogue_noise_has_the_asked_level_and_moves_edges_by_zero_on_average():
    image = np.full((200, 300), 128, np.uint8)
    out = degrade(image, np.random.default_rng(1), analogue_noise=5.0).astype(float)
    assert 4.0 < out.std() < 6.0
    # correlated along rows (the link's bandwidth), not down the columns
    d = out - out.mean()
    along = np.mean(d[:, 1:] * d[:, :-1]) / d.var()
    across = np.mean(d[1:] * d[:-1]) / d.var()
    assert along > 0.5 and abs(across) < 0.1
    edge = _edge_position(degrade(_vertical_edge(height=400), np.random.default_rng(2), analogue_noise=5.0))
    assert abs(edge.mean() - 31.3) < 0.05


@pytest.mark.parametrize("quality", [30, 70])
def test_jpeg_degrade_keeps_the_edge_where_it_was(quality):
    edge = _edge_position(degrade(_vertical_edge(), np.random.default_rng(0), jpeg_quality=quality))
    assert abs(np.median(edge) - 31.3) < 0.1


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"interlace_px": -1.0}, "interlace_px"),
        ({"analogue_noise": float("nan")}, "analogue_noise"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
        ({"jpeg_quality": 55.5}, "jpeg_quality"),
    ],
)
def test_degrade_rejects_bad_options(kwargs, words):
    with pytest.raises(ConfigurationError, match=words):
        degrade(_vertical_edge(), np.random.default_rng(0), **kwargs)


def test_degrade_rejects_non_grey_images():
    with pytest.raises(InvalidInputError, match="uint8"):
        degrade(np.zeros((10, 10), np.float32), np.random.default_rng(0))
