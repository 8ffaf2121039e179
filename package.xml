<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!--
SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
SPDX-License-Identifier: Apache-2.0
-->
<package format="3">
  <name>stereo_normal_ros</name>
  <version>0.1.0</version>
  <description>
    Triangulation of matched stereo keypoints for a normal stereo rig by
    Samoilenko's solution (18), directly in the base frame for any rig pose,
    and principal-point correction for rigs of three or more cameras by the
    Kozubsky-Ngo concurrency method, made well-posed.
  </description>
  <maintainer email="maintainers@stereo-normal-ros.org">stereo_normal_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- The demo and the bag tools; rosbags comes from PyPI (its rosdep key installs with pip). -->
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-catkin-pkg-modules</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-skimage</test_depend>
  <!-- test/test_docs.py builds doc/ with Sphinx (as rosdoc2 does). -->
  <test_depend>python3-sphinx</test_depend>

  <doc_depend>python3-sphinx</doc_depend>

  <export>
    <build_type>ament_python</build_type>
    <rosdoc2>rosdoc2.yaml</rosdoc2>
  </export>
</package>
