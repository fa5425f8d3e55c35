<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>energy_safety_controller</name>
  <version>0.1.0</version>
  <description>
    Torque-level QP controller that bounds the kinetic energy a robot arm could dissipate into a
    nearby human as a function of distance (Meguenani, Padois and Bidaud, IROS 2015), with a
    PyBullet KUKA LWR4 simulation, obstacle publishers, bag recording and plotting.
  </description>
  <maintainer email="dev@energy-safety.example">energy_safety_controller developers</maintainer>
  <license>Apache-2.0</license>

  <!-- the tick's compiled kernels (src/tick_kernels.cpp, built by setup.py) -->
  <build_depend>pybind11-dev</build_depend>
  <build_depend>eigen</build_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- from PyPI (rosdep keys where they exist) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <depend>pinocchio</depend>
  <exec_depend>python3-osqp-pip</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
