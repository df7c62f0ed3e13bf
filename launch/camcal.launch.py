"""Launch the camcal calibration node with the shipped parameters.

    ros2 launch camcal_ros camcal.launch.py
    ros2 launch camcal_ros camcal.launch.py params_file:=/path/my_camcal.yaml \\
        image_topic:=/front/image_raw

Two cameras: one node each, named apart (services, status and TF do not collide; the
default output_dir follows camera_name)::

    ros2 launch camcal_ros camcal.launch.py node_name:=camcal_left camera_name:=left \
        image_topic:=/left/image_raw

``params_file`` defaults to the package's ``config/camcal.yaml`` (keyed ``/**``, so it
applies whatever the node's name); ``image_topic``, ``pose_topic`` and ``camera_name``,
when given, override what the file says.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription


def _node(context, *args, **kwargs):
    overrides = {}
    for name in ("image_topic", "pose_topic", "camera_name"):
        value = LaunchConfiguration(name).perform(context)
        if value:
            overrides[name] = value
    return [
        Node(
            package="camcal_ros",
            executable="camcal_node",
            name=LaunchConfiguration("node_name").perform(context),
            output="screen",
            emulate_tty=True,
            parameters=[LaunchConfiguration("params_file"), overrides],
        )
    ]


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "params_file",
                default_value=PathJoinSubstitution([FindPackageShare("camcal_ros"), "config", "camcal.yaml"]),
                description="ROS 2 params file keyed '/**:' (every node) or by the node's name",
            ),
            DeclareLaunchArgument(
                "node_name", default_value="camcal", description="node name: one per camera (camcal_left, camcal_right)"
            ),
            DeclareLaunchArgument(
                "camera_name",
                default_value="",
                description="camera_name (empty: keep); also names the default output_dir ~/.ros/camcal/<camera_name>",
            ),
            DeclareLaunchArgument("image_topic", default_value="", description="override image_topic (empty: keep)"),
            DeclareLaunchArgument("pose_topic", default_value="", description="override pose_topic (empty: keep)"),
            OpaqueFunction(function=_node),
        ]
    )
