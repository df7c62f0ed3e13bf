"""``camcal calibrate --tf-child-frame``: the joint from the recording's /tf_static, as the node publishes it.

A ``camcal synth --pose-type tf --camera-mount tracked`` recording (a wrist camera
on a simulated arm) is copied message for message (CDR bytes as recorded) with one
more latched ``/tf_static``: the URDF's ``camera_link -> camera_optical_frame``.
Calibrated with ``--tf-child-frame camera_link``, the report's joint is ``tool0 ->
camera_link``, and composed with the URDF's edge it is the calibrated ``tool0 ->
optical`` (``inv(T_camera_tracked)``) to rounding; ``OUT/calibrated_joint.urdf.xacro``
holds the same origin. The original recording has no such edge: exit 1, the fix
named, nothing written.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_cli_calibrate_bag import run_cli

from camcal_ros.bag.messages import tf_message, transform_stamped_message
from camcal_ros.bag.reader import BagReader
from camcal_ros.bag.writer import BagWriter
from camcal_ros.core.transforms import invert_transform, make_transform

T_LINK_OPTICAL = make_transform(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.02, -0.01, 0.005])
CALIBRATE = ["--pose-type", "tf", "--world-frame", "world", "--tracked-frame", "tool0", "--camera-mount", "tracked"]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    directory = tmp_path_factory.mktemp("tf_child")
    original = directory / "arm.mcap"
    code, _, err = run_cli(
        "synth", "--output", original, "--pose-type", "tf", "--camera-mount", "tracked", "--views", "14",
        "--seed", "4", "--resolution", "640x480",
    )  # fmt: skip
    assert code == 0, err
    with_urdf = directory / "arm_urdf.mcap"
    reader = BagReader(original, decoder="raw")
    with BagWriter(with_urdf) as writer:
        for topic, info in reader.topics().items():
            writer.add_topic(topic, info.type_name)
        for recorded in reader.messages():
            writer.write(recorded.topic, recorded.message, recorded.log_time_ns, recorded.publish_time_ns)
        urdf = transform_stamped_message(T_LINK_OPTICAL, 0, "camera_link", "camera_optical_frame")
        writer.write("/tf_static", tf_message([urdf]), log_time_ns=0)
    return original, with_urdf


def test_joint_on_camera_link_composes_back_to_the_calibrated_optical_frame(recordings, tmp_path):
    _, with_urdf = recordings
    out = tmp_path / "out"
    out.mkdir()
    code, stdout, err = run_cli(
        "calibrate", with_urdf, *CALIBRATE, "--tf-child-frame", "camera_link",
        "-o", out / "camera.yaml", "--report", out / "report.json",
    )  # fmt: skip
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    joint = report["calibrated_joint"]
    assert (joint["parent"], joint["child"]) == ("tool0", "camera_link")
    T_tool_link = make_transform(Rotation.from_euler("xyz", joint["rpy"]).as_matrix(), joint["xyz"])
    T_tool_optical = invert_transform(np.asarray(report["T_camera_tracked"]))
    np.testing.assert_allclose(T_tool_link @ T_LINK_OPTICAL, T_tool_optical, atol=1e-9)

    edges = {(t["parent"], t["child"]): t for t in report["published_transforms"]}
    assert set(edges) == {("tool0", "camera_link"), ("world", "calibration_target")}
    for edge in edges.values():
        for kind in ("formal", "cross_validated"):
            sigmas = edge["uncertainty"][kind]
            values = [*sigmas["translation_mm_xyz"], *sigmas["rotation_deg_xyz"]]
            assert all(v is not None and v > 0 for v in values), (kind, sigmas)
    noise = report["pose_noise_estimate"]
    assert noise["pose_noise"] == "auto" and noise["sigma_mm"] >= 0 and noise["sigma_deg"] >= 0

    element = ET.parse(out / "calibrated_joint.urdf.xacro").getroot().find("joint")
    assert element.find("parent").get("link") == "tool0" and element.find("child").get("link") == "camera_link"
    xyz = [float(v) for v in element.find("origin").get("xyz").split()]
    np.testing.assert_allclose(xyz, joint["xyz"], rtol=1e-8, atol=1e-12)
    assert "calibrated_joint.urdf.xacro" in stdout


def test_without_the_urdf_edge_the_fix_is_named_and_nothing_written(recordings, tmp_path):
    original, _ = recordings
    code, _, err = run_cli(
        "calibrate", original, *CALIBRATE, "--tf-child-frame", "camera_link",
        "-o", tmp_path / "camera.yaml", "--report", tmp_path / "report.json",
    )  # fmt: skip
    assert code == 1
    assert "tf_child_frame camera_link: no camera_link -> camera_optical_frame on /tf_static" in err
    assert "robot_state_publisher" in err and "--tf-child-frame" in err
    assert not any(tmp_path.glob("*.yaml")) and not (tmp_path / "report.json").exists()
