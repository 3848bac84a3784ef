<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>knee_model</name>
  <version>0.1.0</version>
  <description>Planar knee linkage (cruciate four-bar, patella, quadriceps) and active orthosis: kinematics, dynamics and the plant node.</description>
  <maintainer email="knee-sim@example.org">knee-sim team</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>         <!-- model_node: ParameterDescriptor, FloatingPointRange -->
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>         <!-- model_node, stance: /mocap/<side>/ankle_wrench (WrenchStamped) -->
  <exec_depend>ament_index_python</exec_depend>     <!-- params.default_config_yaml: share/knee_model/config -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>     <!-- drawing.py, orthosis_figures.py -->
  <!-- casadi (all of the model) has no rosdep key that resolves on every platform (Ubuntu/Debian
       package it, the rosdep database does not); it is pinned in the repository's requirements.txt
       and installed with pip by scripts/setup. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
