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

  <!-- the compiled kernel (kernel/*.cpp, built by setup.py through CMake) -->
  <build_depend>cmake</build_depend>
  <build_depend>pybind11-dev</build_depend>
  <build_depend>python3-dev</build_depend>
  <build_depend>python3-setuptools</build_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>dynamic_predictor_interfaces</exec_depend>
  <!-- launch/dynamic_predictor.launch.py -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Pinocchio's Python bindings (ROS package `pinocchio`) and the bundled robots' URDFs
       (ROS package `example-robot-data`: <prefix>/share/example-robot-data/robots) -->
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>example-robot-data</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- The offline replay reads bags with `rosbags`/`mcap` (lz4, zstandard), the fleet replay
       runs on Dask `distributed` and the references use `mujoco`: PyPI packages, installed
       with pip (requirements.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
