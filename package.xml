<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fe_fusion_vpr_ros</name>
  <version>0.1.0</version>
  <description>
    Frame + event fusion visual place recognition (FE-Fusion-VPR, Hou et al., RA-L 2023)
    for ROS 2: a live loop-closure node, offline bag tools, training and evaluation.
  </description>
  <maintainer email="maintainers@fe-fusion-vpr.invalid">fe_fusion_vpr_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <!-- pip-only dependencies (no rosdep keys we could verify): faiss-cpu, rosbags, rosbags-image,
       pynmea2; and torch is pinned to 2.13.0 there. Install them with:
       pip install -r requirements.txt (inside a venv made with system site packages) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>builtin_interfaces</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
