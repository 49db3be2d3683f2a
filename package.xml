<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dynamic_predictor</name>
  <version>0.1.0</version>
  <description>
    Predicts the future joint states of legged robots and the feed-forward torques that reach a
    commanded state, with the Hermite-Obreshkov-Pade dynamic predictor (US 9,260,147): an A- and
    L-stable implicit Taylor method for stiff joints, on Pinocchio models loaded from URDF.
  </description>
  <maintainer email="dynamic-predictor@example.com">dynamic_predictor developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>dynamic_predictor_interfaces</exec_depend>
  <!-- Pinocchio's Python bindings (ROS package `pinocchio`; rosdep key) -->
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
