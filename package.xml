<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>v2g_ros</name>
  <version>0.1.0</version>
  <description>
    MHVCS on ROS 2: hierarchical vehicle-to-grid coordination of EV aggregators (EVAs) by
    multi-agent constrained policy optimisation (MACPO) with a Proof-of-Stake-inspired power
    allocator and battery SOC/SOP/SOH models. Nodes for the grid operator (dso_grid), the EVA
    agents, the per-EVA allocators, the EV batteries, the trainer and bag recording/replay.
  </description>
  <maintainer email="v2g_ros@example.org">v2g_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>v2g_interfaces</exec_depend>

  <!-- Python libraries (rosdep keys; those ending in -pip come from PyPI, see requirements.txt) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pandas</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rich</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-demandlib-pip</exec_depend>
  <exec_depend>python3-pvlib-pip</exec_depend>
  <exec_depend>python3-windpowerlib-pip</exec_depend>
  <exec_depend>python3-cvxpy-pip</exec_depend>
  <exec_depend>python3-clarabel-pip</exec_depend>
  <exec_depend>python3-highspy-pip</exec_depend>
  <exec_depend>python3-pettingzoo-pip</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>python3-rainflow-pip</exec_depend>
  <exec_depend>python3-cryptography</exec_depend>
  <exec_depend>python3-ocpp-pip</exec_depend>
  <exec_depend>python3-websockets</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-trustme-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
