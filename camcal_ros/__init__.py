"""camcal_ros: on-robot camera calibration for ROS 2.

Subpackages:
    core      pure calibration library (numpy, scipy, cv2; never rclpy)
    ros       rclpy node and message conversion (thin adapters over core)
    bag       MCAP reading/writing as rosbag2 does it
    sim       synthetic scenes: render targets through a known camera
    commands  the `camcal` CLI's subcommands
"""

__version__ = "0.1.0"
