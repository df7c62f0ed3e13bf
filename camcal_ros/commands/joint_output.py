"""``camcal calibrate``'s published edges and URDF joint, named as the node would publish them.

The node names the camera's edge with its frames (``world_frame``,
``tracked_frame``, the images' ``frame_id`` or ``optical_frame``) and, with
``tf_child_frame``, re-hangs it on that frame using the URDF's
``tf_child_frame -> optical`` from ``/tf_static``. Offline the same is done
from the recording: its ``/tf_static`` (as ``ros2 bag record /tf_static``
writes it) is read into a :class:`~camcal_ros.core.tf_buffer.TfBuffer` and the
same lookup (:func:`camcal_ros.core.published_transforms.static_lookup`: static
edges only) applies. The joint goes to ``report.json`` (``calibrated_joint``)
and beside the camera YAML as :data:`JOINT_FILE`.
"""

from __future__ import annotations

from pathlib import Path

from ..core.errors import ConfigurationError
from ..core.published_transforms import FrameTransform, attach_to_child_frame, calibrated_transforms, static_lookup
from ..core.tf_buffer import TfBuffer

__all__ = ["JOINT_FILE", "recording_edges", "write_joint"]

#: Written beside the camera YAML (``OUT/calibrated_joint.urdf.xacro``).
JOINT_FILE = "calibrated_joint.urdf.xacro"
#: The names the node falls back to (:mod:`camcal_ros.ros.frame_names`).
DEFAULT_OPTICAL, DEFAULT_WORLD, DEFAULT_TRACKED = "camera_optical_frame", "world", "tracked"


def _first_frame_id(reader, topic: str) -> str:
    for recorded in reader.messages([topic], on_damage=lambda _error: None):
        header = getattr(recorded.message, "header", None)
        return str(getattr(header, "frame_id", "") or "")
    return ""


def _static_tree(reader) -> TfBuffer:
    buffer = TfBuffer()
    if "/tf_static" in reader.topics():
        for recorded in reader.messages(["/tf_static"], on_damage=lambda _error: None):
            buffer.add_tf_message(recorded.message, static=True)
    return buffer


def recording_edges(result, reader, config, node_params: dict, image_topic: str) -> tuple[FrameTransform, ...]:
    """The edges the node would publish for ``result`` calibrated from ``reader``'s recording.

    Raises
    ------
    ConfigurationError
        ``tf_child_frame`` is set and the recording's ``/tf_static`` has no
        static ``tf_child_frame -> optical`` (the message says what to record or clear).
    """
    optical = config.optical_frame or _first_frame_id(reader, image_topic) or DEFAULT_OPTICAL
    tracked = str(node_params.get("tracked_frame", "") or DEFAULT_TRACKED)
    edges = calibrated_transforms(
        result,
        world_frame=config.world_frame or DEFAULT_WORLD,
        tracked_frame=tracked,
        optical_frame=optical,
        target_frame=str(node_params.get("target_frame", "calibration_target")),
        include_target_offset=config.estimate_target_offset,
    )
    link = str(node_params.get("tf_child_frame", "") or "")
    if not link or not edges:
        return edges
    T_link_optical, why = static_lookup(_static_tree(reader), link, optical)
    if T_link_optical is None:
        raise ConfigurationError(
            f"tf_child_frame {link}: {why} in {reader.path}; record /tf_static with the URDF published "
            f"(robot_state_publisher), or drop --tf-child-frame (the joint is then {edges[0].parent} -> {optical})"
        )
    return (attach_to_child_frame(edges[0], link, T_link_optical), *edges[1:])


def write_joint(directory: Path, joint: dict | None) -> Path | None:
    """Write ``joint["xacro"]`` as ``directory/`` :data:`JOINT_FILE` (atomically); None without a joint."""
    from ..core.fileio import atomic_write

    if joint is None:
        return None
    path = Path(directory) / JOINT_FILE
    atomic_write(path, joint["xacro"])
    return path
