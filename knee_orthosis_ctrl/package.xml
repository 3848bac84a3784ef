<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>knee_orthosis_ctrl</name>
  <version>0.1.0</version>
  <description>Model-predictive control (casadi) of the quadriceps or the orthosis ball screw, with a safety supervisor.</description>
  <maintainer email="knee-sim@example.org">knee-sim team</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>knee_model</exec_depend>
  <exec_depend>knee_mocap</exec_depend>          <!-- closed_loop, controller_node: the recording, its angles and kinetics -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
