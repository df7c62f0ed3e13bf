<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!--
    The message part of upstream tf2_msgs (ros2/geometry2), rebuilt from source
    for environments where tf2_msgs is not installable (it is not on PyPI).
    Only TFMessage is carried: its definition is byte-identical to upstream, so
    the type hash (RIHS01_e369d0f0...) matches and /tf_static interoperates
    with real ROS 2 installs. On a real ROS install the system tf2_msgs is used.
  -->
  <name>tf2_msgs</name>
  <version>0.41.0</version>
  <description>TFMessage, as in upstream tf2_msgs (message only).</description>
  <maintainer email="camcal@example.invalid">camcal_ros</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
