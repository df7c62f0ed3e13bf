"""Launch the camcal calibration node with the shipped parameters.

    ros2 launch camcal_ros camcal.launch.py
    ros2 launch camcal_ros camcal.launch.py params_file:=/path/my_camcal.yaml \\
        image_topic:=/front/image_raw

``params_file`` defaults to the package's ``config/camcal.yaml``; ``image_topic``
and ``pose_topic``, when given, override what the file says.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def _node(context, *args, **kwargs):
    overrides = {}
    for name in ("image_topic", "pose_topic"):
        value = LaunchConfiguration(name).perform(context)
        if value:
            overrides[name] = value
    return [
        Node(
            package="camcal_ros",
            executable="camcal_node",
            name="camcal",
            output="screen",
            emulate_tty=True,
            parameters=[LaunchConfiguration("params_file"), overrides],
        )
    ]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare("camcal_ros"), "config", "camcal.yaml"]),
            description="ROS 2 params file with a 'camcal:' section",
        ),
        DeclareLaunchArgument("image_topic", default_value="", description="override image_topic (empty: keep)"),
        DeclareLaunchArgument("pose_topic", default_value="", description="override pose_topic (empty: keep)"),
        OpaqueFunction(function=_node),
    ])
