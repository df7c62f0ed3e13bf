"""Board definitions users have: legacy ChArUco, dictionaries by name or id, marked circle grids.

Each board is rendered through a distorted camera (``camcal_ros.sim.render``),
detected, and the detected ids checked against the truth: an image point with
id ``k`` must sit where ``project`` puts object point ``k`` (0.3 px; the
detector's accuracy on these renders is a few hundredths of a pixel, a wrong
id is a whole square or spacing, >= 15 px here). The OpenCV-version-dependent
parts (ChArUco through ``CharucoDetector`` on >= 4.7, through
``interpolateCornersCharuco`` on 4.6) run on both stacks
(``/work/main/.venv`` and ``.venv-jazzy``).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from camcal_ros.core import (
    Charuco,
    CircleGrid,
    ConfigurationError,
    DetectionError,
    MarkedCircleGrid,
    SessionConfig,
    calibrate_planar,
    detect,
    target_from_config,
)
from camcal_ros.core.detection import DetectorPaths
from camcal_ros.core.intrinsics import Distortion, Intrinsics
from camcal_ros.core.projection import project
from camcal_ros.core.session import BAD_IMAGE, CalibrationSession
from camcal_ros.core.targets import aruco_dictionaries, aruco_dictionary_name
from camcal_ros.core.transforms import make_transform, transform_points
from camcal_ros.sim.render import render_target

SIZE = (640, 480)
K = Intrinsics(600.0, 598.0, 322.0, 238.0, 0.0)
D = Distortion("plumb_bob", (-0.12, 0.04, 0.0005, -0.0004, 0.0))
#: an id error moves a point by a whole square / spacing (>= 15 px in these views);
#: the detector's own error on the renders is a few hundredths of a pixel
ID_TOLERANCE_PX = 0.3

HAS_LEGACY_CALL = (
    hasattr(cv2, "aruco") and hasattr(cv2.aruco, "CharucoBoard") and hasattr(cv2.aruco.CharucoBoard, "setLegacyPattern")
)
needs_set_legacy = pytest.mark.skipif(
    not HAS_LEGACY_CALL, reason=f"OpenCV {cv2.__version__} has no CharucoBoard.setLegacyPattern (4.6)"
)
#: the ChArUco code paths this OpenCV has (4.6: interpolateCornersCharuco only; >= 4.7: CharucoDetector only)
CHARUCO_PATHS = [
    pytest.param(modern, id="CharucoDetector" if modern else "interpolateCornersCharuco")
    for modern in (True, False)
    if hasattr(cv2, "aruco") and hasattr(cv2.aruco, "CharucoDetector" if modern else "interpolateCornersCharuco")
]


def _view(target, roll_deg: float, tilt_deg=(25.0, -15.0), distance_m: float = 0.5) -> np.ndarray:
    """T_camera_target: the target's centre on the optical axis, rolled about it, tilted."""
    x0, y0, x1, y1 = target.extent_m
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    R = Rotation.from_euler("zxy", [roll_deg, *tilt_deg], degrees=True).as_matrix()
    return make_transform(R, np.array([0.01, -0.01, distance_m]) - R @ centre)


def _render(target, T, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return render_target(target, K, D, T, SIZE, background="clutter", rng=rng, noise_sigma=1.5)


def _id_errors_px(detection, target, T) -> np.ndarray:
    """(M,) distance of each detected point from the projection of its id's object point."""
    truth = project(transform_points(T, target.object_points[detection.ids]), K, D)
    return np.linalg.norm(detection.image_points - truth, axis=1)


# --------------------------------------------------------------------------- legacy ChArUco

LEGACY = Charuco(6, 4, 0.04, 0.03, "DICT_4X4_50", legacy_pattern=True)  # an even row count: the layouts differ
CURRENT = Charuco(6, 4, 0.04, 0.03, "DICT_4X4_50")


def _opencv_legacy_board(target: Charuco):
    aruco = cv2.aruco
    board = aruco.CharucoBoard(
        (target.squares_x, target.squares_y),
        target.square_size_m,
        target.marker_size_m,
        aruco.getPredefinedDictionary(getattr(aruco, target.dictionary)),
    )
    board.setLegacyPattern(True)
    return board


@needs_set_legacy
@pytest.mark.parametrize("size", [(6, 4), (5, 6), (7, 5)])
def test_legacy_geometry_is_opencvs_legacy_board(size):
    target = Charuco(size[0], size[1], 0.04, 0.03, "DICT_5X5_100", legacy_pattern=True)
    board = _opencv_legacy_board(target)
    np.testing.assert_allclose(target.object_points, np.asarray(board.getChessboardCorners()).reshape(-1, 3), atol=1e-6)
    np.testing.assert_allclose(target.marker_corners, np.asarray(board.getObjPoints()).reshape(-1, 4, 3), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(board.getIds()).ravel(), np.arange(target.num_markers))


@needs_set_legacy
@pytest.mark.parametrize("size", [(6, 4), (5, 6), (7, 5)])
def test_legacy_rendering_is_opencvs_legacy_image(size):
    target = Charuco(size[0], size[1], 0.04, 0.03, "DICT_4X4_50", legacy_pattern=True)
    px = 96  # marker cells fall on whole pixels: OpenCV's drawing is exact too
    shape = (size[0] * px, size[1] * px)
    reference = _opencv_legacy_board(target).generateImage(shape, marginSize=0, borderBits=1)
    v, u = np.mgrid[0 : shape[1], 0 : shape[0]]
    xy = np.column_stack([u.ravel() + 0.5, v.ravel() + 0.5]) * (0.04 / px)
    ours = target.intensity_at(xy).reshape(shape[1], shape[0]) * 255
    assert np.count_nonzero(np.abs(ours - reference) > 127) == 0


def test_legacy_layout_swaps_the_colours_of_even_row_boards_only():
    centre_of_square = np.array([[0.5, 0.5], [1.5, 0.5]]) * 0.04
    assert list(LEGACY.intensity_at(centre_of_square) > 0.5) != list(CURRENT.intensity_at(centre_of_square) > 0.5)
    odd = {"squares_x": 6, "squares_y": 5, "square_size_m": 0.04, "marker_size_m": 0.03}
    xy = np.random.default_rng(3).uniform(-0.04, 0.28, size=(20_000, 2))
    np.testing.assert_array_equal(
        Charuco(**odd, legacy_pattern=True).intensity_at(xy), Charuco(**odd, legacy_pattern=False).intensity_at(xy)
    )
    np.testing.assert_array_equal(LEGACY.object_points, CURRENT.object_points)  # same board frame and corner ids


@pytest.mark.parametrize("modern", CHARUCO_PATHS)
@pytest.mark.parametrize("roll", [0.0, 100.0, 200.0])
def test_legacy_board_is_detected_with_the_option(modern, roll):
    T = _view(LEGACY, roll)
    detection = detect(_render(LEGACY, T), LEGACY, paths=DetectorPaths(charuco_detector=modern))
    assert detection is not None
    assert detection.num_points >= 10  # of 15 inner corners, the view clips none
    assert np.max(_id_errors_px(detection, LEGACY, T)) < ID_TOLERANCE_PX
    if HAS_LEGACY_CALL:
        corners = np.asarray(_opencv_legacy_board(LEGACY).getChessboardCorners()).reshape(-1, 3)
        np.testing.assert_allclose(detection.object_points, corners[detection.ids], atol=1e-6)


@pytest.mark.parametrize("modern", CHARUCO_PATHS)
def test_a_board_in_the_other_layout_is_named_not_given_wrong_ids(modern):
    paths = DetectorPaths(charuco_detector=modern)
    legacy_image = _render(LEGACY, _view(LEGACY, 30.0))
    with pytest.raises(DetectionError, match="legacy_pattern: true"):
        detect(legacy_image, CURRENT, paths=paths)
    current_image = _render(CURRENT, _view(CURRENT, 30.0))
    with pytest.raises(DetectionError, match="legacy_pattern: false"):
        detect(current_image, LEGACY, paths=paths)
    # an odd row count has one layout: the flag is harmless there
    odd = Charuco(6, 5, 0.04, 0.03, "DICT_4X4_50")
    T = _view(odd, 30.0)
    found = detect(_render(odd, T), Charuco(6, 5, 0.04, 0.03, "DICT_4X4_50", legacy_pattern=True), paths=paths)
    assert found is not None and np.max(_id_errors_px(found, odd, T)) < ID_TOLERANCE_PX


def test_a_session_with_the_wrong_layout_rejects_the_frame_with_the_advice():
    config = SessionConfig.from_params(
        {
            "mode": "planar",
            "target": {"pattern": "charuco", "cols": 6, "rows": 4, "square_size": 0.04, "marker_size": 0.03},
            "target.dictionary": "DICT_4X4_50",
        }
    )
    session = CalibrationSession(config)
    decision = session.add_image(_render(LEGACY, _view(LEGACY, 10.0)), 1_000_000_000)
    assert decision.status == "rejected" and decision.reason == BAD_IMAGE
    assert "target.legacy_pattern: true" in decision.detail
    fixed = SessionConfig.from_params(
        {
            "mode": "planar",
            "target": {"pattern": "charuco", "cols": 6, "rows": 4, "square_size": 0.04, "marker_size": 0.03},
            "target.dictionary": "DICT_4X4_50",
            "target.legacy_pattern": True,
            "selection.motion_window_s": 0.0,  # a still: no stillness rule
        }
    )
    assert CalibrationSession(fixed).add_image(_render(LEGACY, _view(LEGACY, 10.0)), 1_000_000_000).accepted


# --------------------------------------------------------------------------- dictionaries


def test_a_dictionary_is_taken_by_name_or_by_opencv_id():
    assert aruco_dictionary_name(cv2.aruco.DICT_5X5_100) == "DICT_5X5_100"
    assert aruco_dictionary_name(str(cv2.aruco.DICT_6X6_250)) == "DICT_6X6_250"
    assert aruco_dictionary_name("apriltag_36h11") == "DICT_APRILTAG_36H11"
    by_id = Charuco(5, 7, 0.04, 0.03, cv2.aruco.DICT_5X5_100)
    assert by_id == Charuco(5, 7, 0.04, 0.03, "DICT_5X5_100")
    assert target_from_config(by_id.to_config()) == by_id
    # YAML "dictionary: 5" (an integer) and a ROS string parameter "5" both work
    for given in (cv2.aruco.DICT_5X5_100, str(cv2.aruco.DICT_5X5_100)):
        config = SessionConfig.from_params(
            {"target": {"pattern": "charuco", "cols": 5, "rows": 7, "square_size": 0.04, "marker_size": 0.03}}
            | {"target.dictionary": given}
        )
        assert target_from_config(config.target.to_dict()).dictionary == "DICT_5X5_100"


@pytest.mark.parametrize("given, words", [("DICT_9X9_7", ["unknown ArUco dictionary 'DICT_9X9_7'"]), (99, ["id 99"])])
def test_an_unknown_dictionary_lists_the_valid_ones(given, words):
    with pytest.raises(ConfigurationError) as info:
        Charuco(5, 7, 0.04, 0.03, given)
    message = str(info.value)
    for word in words:
        assert word in message
    for value, name in aruco_dictionaries().items():
        assert f"{name} ({value})" in message
    with pytest.raises(ConfigurationError, match="DICT_4X4_50 \\(0\\)"):
        SessionConfig.from_params(
            {
                "target": {"pattern": "charuco", "cols": 5, "rows": 7, "square_size": 0.04, "marker_size": 0.03},
                "target.dictionary": given,
            }
        )


# --------------------------------------------------------------------------- marked circle grid

MARKED = [MarkedCircleGrid(7, 5, 0.03), MarkedCircleGrid(5, 5, 0.03)]  # rectangular and square


def test_marked_grid_prints_one_larger_origin_circle():
    grid = MarkedCircleGrid(7, 5, 0.03, diameter_m=0.012, marker_diameter_m=0.02)
    np.testing.assert_array_equal(grid.object_points, CircleGrid(7, 5, 0.03).object_points)
    # reflectance along the x axis through the origin and through circle 1
    x = np.linspace(-0.015, 0.015, 3001)
    for centre, diameter in ((0.0, 0.02), (0.03, 0.012)):
        dark = grid.intensity_at(np.column_stack([centre + x, np.zeros_like(x)])) == 0.0
        assert np.count_nonzero(dark) * (x[1] - x[0]) == pytest.approx(diameter, abs=2e-5)
    assert grid.radii_m[0] == pytest.approx(0.01) and np.all(grid.radii_m[1:] == pytest.approx(0.006))
    assert target_from_config(grid.to_config()) == grid
    assert target_from_config({"pattern": "circle_grid_marked", "cols": 7, "rows": 5, "square_size": 0.03}) == (
        MarkedCircleGrid(7, 5, 0.03)
    )


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: MarkedCircleGrid(7, 5, 0.03, asymmetric=True), ["symmetric", "acircles"]),
        (lambda: MarkedCircleGrid(7, 5, 0.03, diameter_m=0.012, marker_diameter_m=0.013), ["at least 1.3"]),
        (lambda: MarkedCircleGrid(7, 5, 0.03, marker_diameter_m=0.025), ["below 0.8 x the spacing"]),
    ],
)
def test_invalid_marked_grids_say_what_to_change(make, words):
    with pytest.raises(ConfigurationError) as info:
        make()
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize("grid", MARKED, ids=lambda g: f"{g.cols}x{g.rows}")
def test_marked_grid_ids_follow_the_marker_at_every_roll(grid):
    plain = CircleGrid(grid.cols, grid.rows, grid.spacing_m)
    plain_flips = 0
    for roll in range(0, 360, 15):
        T = _view(grid, float(roll))
        image = _render(grid, T, seed=roll)
        detection = detect(image, grid)
        assert detection is not None, f"roll {roll} deg: not detected"
        assert detection.num_points == grid.cols * grid.rows
        assert np.max(_id_errors_px(detection, grid, T)) < ID_TOLERANCE_PX, f"roll {roll} deg: wrong ids"
        # the same image as a plain symmetric grid: its ids follow the image, not the board
        as_plain = detect(image, plain)
        if as_plain is None or np.max(_id_errors_px(as_plain, plain, T)) > ID_TOLERANCE_PX:
            plain_flips += 1
    assert plain_flips >= 10  # what the marker is for: without it, most rolls beyond 45 deg swap the ids


def test_a_grid_without_the_marker_is_not_given_ids_at_random():
    plain = CircleGrid(7, 5, 0.03)
    image = _render(plain, _view(plain, 120.0))
    assert detect(image, plain) is not None  # the grid is there ...
    assert detect(image, MarkedCircleGrid(7, 5, 0.03)) is None  # ... but no origin circle to order it by


def test_marked_grid_calibrates_from_renders_at_any_roll():
    grid = MARKED[0]
    rng = np.random.default_rng(7)
    object_points, image_points = [], []
    for k in range(14):
        roll = 360.0 * k / 14
        tilt = tuple(rng.uniform(-35.0, 35.0, size=2))
        T = _view(grid, roll, tilt, distance_m=rng.uniform(0.42, 0.6))
        detection = detect(_render(grid, T, seed=100 + k), grid)
        assert detection is not None, f"view {k} (roll {roll:.0f} deg) not detected"
        object_points.append(detection.object_points)
        image_points.append(detection.image_points)
    result = calibrate_planar(object_points, image_points, SIZE, model="plumb_bob", fix=("k3",))
    assert result.rms_px < 0.2  # a wrong id in any view would leave pixels of residual
    truth = {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "k1": D.coefficients[0], "k2": D.coefficients[1]}
    estimate = dict(zip(("fx", "fy", "cx", "cy"), result.intrinsics.as_array())) | result.distortion.as_dict()
    for name, value in truth.items():
        # 4 sigma, plus the renderer's few-hundredths-of-a-pixel corner bias (test_render.py)
        assert abs(estimate[name] - value) <= 4.0 * result.std[name] + 1e-3 * abs(value), name


# --------------------------------------------------------------------------- the command line


@pytest.mark.parametrize(
    "target, arguments",
    [
        (
            LEGACY,
            ["--pattern", "charuco", "--cols", "6", "--rows", "4", "--square-size", "0.04", "--marker-size", "0.03"]
            + ["--dictionary", str(cv2.aruco.DICT_4X4_50), "--legacy-pattern"],
        ),
        (MARKED[0], ["--pattern", "circle_grid_marked", "--cols", "7", "--rows", "5", "--square-size", "0.03"]),
    ],
    ids=["legacy-charuco-by-dictionary-id", "circle_grid_marked"],
)
def test_calibrate_images_takes_the_new_boards(tmp_path, target, arguments, capsys):
    from camcal_ros.cli import main
    from camcal_ros.core.camera_yaml import read_camera_yaml

    rng = np.random.default_rng(11)
    folder = tmp_path / "images"
    folder.mkdir()
    for k in range(12):
        T = _view(target, 360.0 * k / 12, tuple(rng.uniform(-35.0, 35.0, size=2)), rng.uniform(0.45, 0.6))
        cv2.imwrite(str(folder / f"view_{k:02d}.png"), _render(target, T, seed=200 + k))
    out = tmp_path / "camera.yaml"
    params = tmp_path / "params.yaml"  # the views are centred: no coverage gate (not what is tested here)
    params.write_text("/**:\n  ros__parameters:\n    gates:\n      min_coverage: 0.0\n")
    code = main(
        ["calibrate-images", str(folder), *arguments, "--fix", "k3", "--params", str(params), "--output", str(out)]
    )
    assert code == 0, capsys.readouterr().out[-1500:]
    calibration = read_camera_yaml(out)
    # every view used, and the focal length within 1 % (a wrong id in any view would wreck it)
    assert abs(calibration.intrinsics.fx - K.fx) < 0.01 * K.fx


def test_calibrate_images_names_the_legacy_option_when_it_is_missing(tmp_path, capsys):
    from camcal_ros.cli import main

    folder = tmp_path / "images"
    folder.mkdir()
    for k in range(4):
        cv2.imwrite(str(folder / f"view_{k}.png"), _render(LEGACY, _view(LEGACY, 90.0 * k), seed=k))
    arguments = ["--pattern", "charuco", "--cols", "6", "--rows", "4", "--square-size", "0.04"]
    out = tmp_path / "camera.yaml"
    arguments += ["--marker-size", "0.03", "--dictionary", "DICT_4X4_50", "--output", str(out)]
    code = main(["calibrate-images", str(folder), *arguments])
    captured = capsys.readouterr()
    assert code != 0 and not out.exists()
    assert "legacy_pattern: true" in captured.out + captured.err


def test_a_marked_grid_recording_calibrates_with_known_poses(tmp_path, capsys):
    """camcal synth renders the board (sim/render through MarkedCircleGrid.intensity_at), camcal calibrate solves."""
    import json

    from camcal_ros.cli import main
    from camcal_ros.sim.scene import default_intrinsics

    recording, report = tmp_path / "marked.mcap", tmp_path / "report.json"
    board = ["--pattern", "circle_grid_marked", "--cols", "7", "--rows", "5", "--square-size", "0.03"]
    assert main(["synth", "--output", str(recording), "--views", "12", "--seed", "3", *board]) == 0
    params = tmp_path / "params.yaml"
    params.write_text(
        "/**:\n  ros__parameters:\n    target:\n      pattern: circle_grid_marked\n      cols: 7\n      rows: 5\n"
        "      square_size: 0.03\n"
    )
    code = main(
        ["calibrate", str(recording), "--params", str(params), "-o", str(tmp_path / "c.yaml"), "--report", str(report)]
    )
    assert code == 0, capsys.readouterr().out[-1500:]
    result = json.loads(report.read_text())
    truth = default_intrinsics((640, 480))  # what camcal synth renders through by default
    for name in ("fx", "fy", "cx", "cy"):
        sigma = max(result["std"][name], result["std_cross_validation"][name])
        assert abs(result["intrinsics"][name] - getattr(truth, name)) < 4.0 * sigma, name
