"""Calibration targets: geometry in OpenCV's conventions, validation, config, rendering."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from camcal_ros.core import Charuco, Chessboard, CircleGrid, ConfigurationError, target_from_config

HAS_ARUCO = hasattr(cv2, "aruco")
needs_aruco = pytest.mark.skipif(not HAS_ARUCO, reason="this OpenCV build has no cv2.aruco")


def _opencv_charuco_board(target: Charuco):
    """OpenCV's own board for ``target``, through whichever API this OpenCV has."""
    aruco = cv2.aruco
    dictionary = aruco.getPredefinedDictionary(getattr(aruco, target.dictionary))
    if hasattr(aruco, "CharucoBoard_create"):  # 4.6 contrib
        return aruco.CharucoBoard_create(
            target.squares_x, target.squares_y, target.square_size_m, target.marker_size_m, dictionary
        )
    return aruco.CharucoBoard(
        (target.squares_x, target.squares_y), target.square_size_m, target.marker_size_m, dictionary
    )


def _board_attr(board, new: str, old: str):
    return getattr(board, new)() if hasattr(board, new) else getattr(board, old)


# --------------------------------------------------------------------------- geometry


def test_chessboard_object_points_are_row_major_inner_corners():
    board = Chessboard(9, 6, 0.03)
    expected = np.zeros((54, 3))
    expected[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.03  # OpenCV's sample code
    np.testing.assert_allclose(board.object_points, expected, atol=1e-15)
    assert board.pattern_size == (9, 6)
    # row index slow: id 9 starts the second row
    np.testing.assert_allclose(board.object_points[9], [0.0, 0.03, 0.0])


@pytest.mark.parametrize("asymmetric", [False, True])
def test_circle_grid_object_points_follow_opencv(asymmetric):
    grid = CircleGrid(4, 11, 0.02, asymmetric=asymmetric)
    expected = []
    for i in range(11):  # OpenCV calibration sample, calcBoardCornerPositions
        for j in range(4):
            x = (2 * j + i % 2) * 0.02 if asymmetric else j * 0.02
            expected.append((x, i * 0.02, 0.0))
    np.testing.assert_allclose(grid.object_points, expected, atol=1e-15)


@needs_aruco
@pytest.mark.parametrize("size", [(5, 7), (6, 4), (8, 11)])
def test_charuco_geometry_matches_opencv_board(size):
    target = Charuco(size[0], size[1], 0.04, 0.03, "DICT_6X6_250")
    board = _opencv_charuco_board(target)
    corners = np.asarray(_board_attr(board, "getChessboardCorners", "chessboardCorners")).reshape(-1, 3)
    np.testing.assert_allclose(target.object_points, corners, atol=1e-6)  # OpenCV stores float32
    markers = np.asarray(_board_attr(board, "getObjPoints", "objPoints")).reshape(-1, 4, 3)
    np.testing.assert_allclose(target.marker_corners, markers, atol=1e-6)
    ids = np.asarray(_board_attr(board, "getIds", "ids")).ravel()
    np.testing.assert_array_equal(ids, np.arange(target.num_markers))


@needs_aruco
@pytest.mark.parametrize(
    "size, dictionary, px_per_square",
    [((5, 7), "DICT_4X4_50", 96), ((6, 4), "DICT_5X5_100", 112), ((7, 5), "DICT_6X6_250", 64)],
)
def test_charuco_rendering_is_pixel_exact_against_opencv(size, dictionary, px_per_square):
    # square and marker sizes chosen so marker cells fall on whole pixels, where
    # OpenCV's drawing is exact too
    target = Charuco(size[0], size[1], 0.04, 0.03, dictionary)
    board = _opencv_charuco_board(target)
    shape = (size[0] * px_per_square, size[1] * px_per_square)
    if hasattr(board, "generateImage"):
        reference = board.generateImage(shape, marginSize=0, borderBits=1)
    else:
        reference = board.draw(shape, marginSize=0, borderBits=1)
    v, u = np.mgrid[0 : shape[1], 0 : shape[0]]
    xy = np.column_stack([(u.ravel() + 0.5), (v.ravel() + 0.5)]) * (0.04 / px_per_square)
    ours = target.intensity_at(xy).reshape(shape[1], shape[0]) * 255
    assert np.count_nonzero(np.abs(ours - reference) > 127) == 0


def test_chessboard_colours_quiet_zone_and_background():
    s = 0.025
    board = Chessboard(5, 4, s)
    # square before corner 0 black, its neighbours white, then alternating; with
    # one odd and one even count the far corner square is white, the asymmetry
    # that lets the detector tell the board's orientation
    centres = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5], [4.5, 3.5]]) * s
    np.testing.assert_array_equal(board.intensity_at(centres), [0, 1, 1, 0, 1])
    assert not board.is_rotation_symmetric
    assert Chessboard(5, 5, s).intensity_at(np.array([[4.5 * s, 4.5 * s]]))[0] == 0  # symmetric board
    # quiet zone is white, beyond the sheet the background value is returned
    x_min, y_min, x_max, y_max = board.extent_m
    assert (x_min, y_min, x_max, y_max) == pytest.approx((-2 * s, -2 * s, 6 * s, 5 * s))
    quiet = np.array([[-1.5 * s, 0.0], [5.5 * s, 2 * s], [0.0, 4.5 * s]])
    np.testing.assert_array_equal(board.intensity_at(quiet), 1.0)
    outside = np.array([[x_min - 1e-6, 0.0], [0.0, y_max + 1e-6]])
    assert np.all(np.isnan(board.intensity_at(outside, background=np.nan)))


@pytest.mark.parametrize("asymmetric", [False, True])
def test_circle_rendering_has_the_stated_diameter(asymmetric):
    grid = CircleGrid(4, 5, 0.02, asymmetric=asymmetric, diameter_m=0.012)
    r = 0.006
    # the dark area around each centre, sampled on a fine lattice, is pi r^2
    step = 0.02 / 400
    offsets = np.arange(-0.5, 0.5, step / 0.02) * 0.02 + step / 2
    ox, oy = np.meshgrid(offsets, offsets)
    for centre in grid.object_points[[0, 5, 19], :2]:
        xy = np.column_stack([ox.ravel(), oy.ravel()]) + centre
        dark = np.count_nonzero(grid.intensity_at(xy) == 0) * step**2
        assert dark == pytest.approx(np.pi * r * r, rel=2e-3)
    # default diameter: OpenCV gen_pattern.py's 0.4 x spacing
    assert CircleGrid(4, 5, 0.02).diameter_m == pytest.approx(0.008)


def test_object_points_are_immutable_and_targets_frozen():
    board = Chessboard(9, 6, 0.03)
    with pytest.raises(ValueError):
        board.object_points[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        board.cols = 7


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: Chessboard(2, 6, 0.03), ["cols", ">= 3", "inner corners"]),
        (lambda: Chessboard(9, 6.5, 0.03), ["rows", "integer"]),
        (lambda: Chessboard(9, True, 0.03), ["rows", "integer"]),
        (lambda: Chessboard(9, 6, 0.0), ["square_size_m", "positive"]),
        (lambda: Chessboard(9, 6, -0.03), ["square_size_m", "positive"]),
        (lambda: Chessboard(9, 6, float("nan")), ["square_size_m"]),
        (lambda: Chessboard(9, 6, 30), ["metres", "0.03"]),
        (lambda: Chessboard(200, 200, 0.01), ["feature points", "cols and rows"]),
        (lambda: Charuco(5, 7, 0.03, 0.03), ["marker_size_m", "smaller than square_size_m"]),
        (lambda: Charuco(5, 7, 0.03, 0.04), ["marker_size_m", "smaller"]),
        (lambda: Charuco(1, 7, 0.04, 0.03), ["squares_x", ">= 2"]),
        (lambda: Charuco(2, 2, 0.04, 0.03), ["too few inner corners"]),
        (lambda: Charuco(11, 11, 0.04, 0.03, "DICT_4X4_50"), ["60 distinct markers", "larger dictionary"]),
        (lambda: Charuco(5, 7, 0.04, 0.03, "DICT_NOPE"), ["unknown ArUco dictionary", "DICT_4X4_50"]),
        (lambda: Charuco(5, 7, 0.04, 0.03, 50), ["dictionary", "name"]),
        (lambda: CircleGrid(1, 5, 0.02), ["cols", ">= 2"]),
        (lambda: CircleGrid(4, 2, 0.02, asymmetric=True), ["rows", ">= 3"]),
        (lambda: CircleGrid(4, 5, 0.02, asymmetric="yes"), ["asymmetric", "True or False"]),
        (lambda: CircleGrid(4, 5, 0.02, diameter_m=0.018), ["diameter_m", "merge"]),
    ],
)
def test_invalid_targets_say_what_to_change(make, words):
    if "ArUco" in " ".join(words) or "dictionary" in " ".join(words) or "markers" in " ".join(words):
        if not HAS_ARUCO:
            pytest.skip("needs cv2.aruco")
    with pytest.raises(ConfigurationError) as info:
        make()
    for word in words:
        assert word in str(info.value)


@needs_aruco
def test_dictionary_names_are_normalised():
    assert Charuco(5, 7, 0.04, 0.03, "4x4_50").dictionary == "DICT_4X4_50"
    assert Charuco(5, 7, 0.04, 0.03, " dict_5x5_100 ").dictionary == "DICT_5X5_100"


# --------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    "target",
    [
        Chessboard(9, 6, 0.03),
        pytest.param(Charuco(7, 5, 0.04, 0.03, "DICT_5X5_100"), marks=needs_aruco),
        CircleGrid(7, 6, 0.03),
        CircleGrid(4, 11, 0.02, asymmetric=True, diameter_m=0.01),
    ],
)
def test_config_round_trip(target):
    config = target.to_config()
    rebuilt = target_from_config(dict(config))
    assert rebuilt == target
    np.testing.assert_array_equal(rebuilt.object_points, target.object_points)
    assert config["pattern"] in target.description.replace("asymmetric circle grid", "acircles").replace(
        "symmetric circle grid", "circles"
    )


@needs_aruco
def test_config_builds_each_pattern():
    board = target_from_config({"pattern": "Chessboard", "cols": 9, "rows": 6, "square_size": 0.03})
    assert board == Chessboard(9, 6, 0.03)
    charuco = target_from_config({"pattern": "charuco", "cols": 5, "rows": 7, "square_size": 0.04, "marker_size": 0.03})
    assert charuco == Charuco(5, 7, 0.04, 0.03)  # cols x rows count squares here
    assert charuco.object_points.shape == (24, 3)
    grid = target_from_config({"pattern": "acircles", "cols": 4, "rows": 11, "square_size": 0.02})
    assert grid.asymmetric and grid.spacing_m == 0.02


@pytest.mark.parametrize(
    "config, words",
    [
        ({"pattern": "checkerboard", "cols": 9, "rows": 6, "square_size": 0.03}, ["unknown target pattern", "'chessboard'", "'charuco'", "'circles'", "'acircles'"]),
        ({"cols": 9, "rows": 6, "square_size": 0.03}, ["needs 'pattern'"]),
        ({"pattern": "chessboard", "cols": 9, "square_size": 0.03}, ["missing rows"]),
        ({"pattern": "chessboard", "cols": 9, "rows": 6, "square_size": 0.03, "marker_size": 0.02}, ["unknown key", "marker_size", "allowed"]),
        ({"pattern": "chessboard", "cols": "9", "rows": 6, "square_size": 0.03}, ["cols", "integer"]),
        ({"pattern": "chessboard", "cols": 9, "rows": 6, "square_size": 25}, ["metres"]),
        ({"pattern": "charuco", "cols": 5, "rows": 7, "square_size": 0.04}, ["missing marker_size"]),
    ],
)
def test_bad_config_is_rejected_with_a_useful_message(config, words):
    with pytest.raises(ConfigurationError) as info:
        target_from_config(config)
    for word in words:
        assert word in str(info.value)


def test_config_must_be_a_dict():
    with pytest.raises(ConfigurationError, match="dict"):
        target_from_config([("pattern", "chessboard")])
