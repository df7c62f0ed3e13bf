<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>camcal_ros</name>
  <version>0.1.0</version>
  <description>
    On-robot camera calibration: detects a calibration target in a camera stream,
    pairs it with the target's known pose (robot kinematics, motion capture, or none),
    solves intrinsics, lens distortion and the camera's extrinsic pose, and publishes
    sensor_msgs/CameraInfo and the world-to-optical-frame transform. Calibrates offline
    from MCAP recordings with the same code.
  </description>
  <maintainer email="camcal@example.com">camcal_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- MCAP: pip packages mcap and mcap-ros2-support (no rosdep key on every distro) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
