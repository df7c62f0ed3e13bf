"""Pose tables for image folders: every layout reads to the same poses; every bad row is named with its file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from camcal_ros.core.pose_table import PoseTableError, read_pose_table
from camcal_ros.core.transforms import make_transform, matrix_to_quaternion, rodrigues_to_matrix


def _truth(n=4, seed=0):
    rng = np.random.default_rng(seed)
    return {
        f"img_{k:03d}.png": make_transform(rodrigues_to_matrix(rng.uniform(-2, 2, 3)), rng.uniform(-1, 1, 3))
        for k in range(n)
    }


def _seven(T, order="xyzw", scale=1.0):
    q = matrix_to_quaternion(T[:3, :3])
    q = q if order == "xyzw" else np.concatenate([q[3:], q[:3]])
    return [float(v) for v in np.concatenate([T[:3, 3] * scale, q])]


def _assert_same(table, truth):
    assert set(table.poses) == set(truth)
    for name, T in truth.items():
        np.testing.assert_allclose(table.poses[name], T, atol=1e-9)


def test_yaml_in_millimetres_and_w_first_as_stated_in_the_file(tmp_path):
    truth = _truth()
    path = tmp_path / "poses.yaml"
    lines = ["units: mm", "quaternion_order: wxyz", "poses:"]
    lines += [f"  {name}: {_seven(T, 'wxyz', 1000.0)}" for name, T in truth.items()]
    path.write_text("\n".join(lines) + "\n")
    table = read_pose_table(path)
    _assert_same(table, truth)
    assert (table.units, table.quaternion_order, table.assumed) == ("mm", "wxyz", ())


def test_json_entries_with_4x4_matrices_and_geometry_msgs_fields(tmp_path):
    truth = _truth()
    names = list(truth)
    entries = [
        {"image": names[0], "pose": truth[names[0]].tolist()},
        {"file": names[1], "matrix": truth[names[1]].ravel().tolist()},
    ]
    x, y, z, qx, qy, qz, qw = _seven(truth[names[2]])
    entries.append(
        {"image": names[2], "position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}
    )
    entries.append(
        {
            "image": names[3],
            "translation": truth[names[3]][:3, 3].tolist(),
            "rotation": truth[names[3]][:3, :3].tolist(),
        }
    )
    path = tmp_path / "poses.json"
    path.write_text(json.dumps({"poses": entries}))
    table = read_pose_table(path, units="m", quaternion_order="wxyz")  # orders do not matter for these forms
    _assert_same(table, truth)


@pytest.mark.parametrize("delimiter", [",", ";", "\t", " "])
def test_csv_with_named_columns_in_any_order(tmp_path, delimiter):
    """The quaternion order of a CSV is its column names: a w-first table reads right."""
    truth = _truth()
    path = tmp_path / "poses.csv"
    rows = [
        "# exported by easy_handeye",
        "# units: mm",
        delimiter.join(["image", "qw", "qx", "qy", "qz", "x", "y", "z"]),
    ]
    for name, T in truth.items():
        x, y, z, qx, qy, qz, qw = _seven(T, scale=1000.0)
        rows.append(delimiter.join([name] + [repr(v) for v in (qw, qx, qy, qz, x, y, z)]))
    path.write_text("\n".join(rows) + "\n")
    table = read_pose_table(path)
    _assert_same(table, truth)
    assert table.assumed == () and table.rows["img_002.png"] == "row 6"


def test_csv_matrices_and_units_by_argument(tmp_path):
    truth = _truth()
    path = tmp_path / "poses.csv"
    header = ",".join(["filename"] + [f"m{r}{c}" for r in range(4) for c in range(4)])
    body = []
    for name, T in truth.items():
        M = T.copy()
        M[:3, 3] *= 100.0
        body.append(",".join([name] + [repr(float(v)) for v in M.ravel()]))
    path.write_text("\n".join([header, *body]) + "\n")
    _assert_same(read_pose_table(path, units="cm"), truth)
    with pytest.raises(PoseTableError, match="units cm but mm was asked for"):
        path.write_text("# units: cm\n" + path.read_text())
        read_pose_table(path, units="mm")


def test_defaults_are_reported_as_assumed(tmp_path):
    truth = _truth()
    path = tmp_path / "poses.yaml"
    path.write_text("\n".join(f"{name}: {_seven(T)}" for name, T in truth.items()) + "\n")  # a bare mapping
    table = read_pose_table(path)
    _assert_same(table, truth)
    assert table.assumed == ("units", "quaternion_order")


def test_every_bad_row_is_named_with_the_file(tmp_path):
    truth = _truth(6)
    names = list(truth)
    rows = ["image,x,y,z,qx,qy,qz,qw"]
    for k, (name, T) in enumerate(truth.items()):
        values = _seven(T)
        if k == 1:
            values[3:] = [v * 2 for v in values[3:]]  # unnormalised quaternion
        if k == 2:
            values[0] = float("nan")
        cells = [name] + [repr(v) for v in values]
        if k == 3:
            cells[4] = "abc"
        if k == 4:
            cells = cells[:-1]
        rows.append(",".join(cells))
    rows.append(",".join([names[0]] + [repr(v) for v in _seven(truth[names[0]])]))  # duplicate
    path = tmp_path / "poses.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(PoseTableError) as raised:
        read_pose_table(path)
    error = raised.value
    assert error.file == str(path) and str(error).startswith(f"pose table {path}: ")
    assert len(error.problems) == 5
    assert error.problems[0].startswith("row 3 (img_001.png): quaternion (qx qy qz qw) = [")
    assert "has norm 2" in error.problems[0]
    assert error.problems[1].startswith("row 4 (img_002.png): has non-finite values")
    assert error.problems[2] == "row 5 (img_003.png): has a field that is not a number"
    assert error.problems[3] == "row 6 (img_004.png): has 7 fields, the header has 8"
    assert error.problems[4] == "row 8 (img_000.png): image img_000.png already has a pose (row 2)"


@pytest.mark.parametrize(
    "text, words",
    [
        ("img.png: [1, 2, 3]", "7 numbers) or a 4x4 matrix"),
        (
            "img.png: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 2, 3, 1]]",
            "[0, 0, 0, 1], got [1.0, 2.0, 3.0, 1.0] (transposed?)",
        ),
        ("img.png: [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]", "is not a rotation"),
        ("units: inch\nimg.png: [0, 0, 0, 0, 0, 0, 1]", "units 'inch' unknown"),
        ("quaternion_order: zyxw\nimg.png: [0, 0, 0, 0, 0, 0, 1]", "quaternion_order 'zyxw' unknown"),
        ("poses: 3", "'poses' must be a mapping"),
        ("img.png: {position: {x: 1}, orientation: {x: 0, y: 0, z: 0, w: 1}}", "position needs numbers"),
        ("[oops", "is not valid YAML"),
        ("{}", "holds no poses"),
    ],
)
def test_bad_yaml_is_reported_with_what_to_fix(tmp_path, text, words):
    path = tmp_path / "poses.yaml"
    path.write_text(text + "\n")
    with pytest.raises(PoseTableError, match=None) as raised:
        read_pose_table(path)
    assert words in str(raised.value) and str(path) in str(raised.value)


def test_unreadable_and_unknown_files(tmp_path):
    with pytest.raises(PoseTableError, match="cannot be read"):
        read_pose_table(tmp_path / "missing.yaml")
    (tmp_path / "poses.xlsx").write_text("x")
    with pytest.raises(PoseTableError, match="unknown extension '.xlsx'"):
        read_pose_table(tmp_path / "poses.xlsx")
    (tmp_path / "poses.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(PoseTableError, match="must name the image column"):
        read_pose_table(tmp_path / "poses.csv")


def test_images_are_matched_by_path_name_or_stem(tmp_path):
    path = tmp_path / "poses.yaml"
    identity = "[0, 0, 0, 0, 0, 0, 1]"
    path.write_text(f"left/img_1.png: {identity}\nimg_2: [1, 0, 0, 0, 0, 0, 1]\nright/img_1.png: {identity}\n")
    table = read_pose_table(path)
    assert table.pose_for("left/img_1.png") is table.poses["left/img_1.png"]
    np.testing.assert_allclose(table.pose_for("/data/set/img_2.jpg")[:3, 3], [1, 0, 0])  # by stem
    assert table.pose_for("img_9.png") is None
    with pytest.raises(PoseTableError, match="matches several entries"):
        table.pose_for("img_1.png")


def test_a_w_first_table_read_as_x_first_is_caught_by_the_pose_checks(tmp_path):
    """The table is the one place a quaternion order can go wrong unnoticed: write w x y z, state nothing,
    read with the default x y z w; the hand-eye consistency check names the mistake."""
    from camcal_ros.core.pose_checks import check_poses

    truth = _truth(12, seed=3)
    path = tmp_path / "poses.yaml"
    path.write_text("\n".join(f"{name}: {_seven(T, 'wxyz')}" for name, T in truth.items()) + "\n")
    table = read_pose_table(path)
    assert "quaternion_order" in table.assumed
    A = make_transform(rodrigues_to_matrix([0.3, -2.5, 0.2]), [0.1, 0.4, 1.2])  # T_camera_world
    B = make_transform(rodrigues_to_matrix([0.0, 0.2, math.pi]), [0.0, 0.02, 0.05])  # T_tracked_target
    C = np.array([A @ truth[name] @ B for name in table.poses])
    report = check_poses(np.array(list(table.poses.values())), C, estimate_target_offset=True)
    assert report.fixes == ("w_first",)
