<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gpc_bringup</name>
  <version>0.1.0</version>
  <description>Experiment launcher, parameter files, MCAP recorder node, offline engine and report of the PUMA 560 GPC stack.</description>
  <maintainer email="maintainers@example.com">PUMA GPC maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>gpc_msgs_py</exec_depend>
  <exec_depend>puma_sim</exec_depend>
  <exec_depend>gpc_controller</exec_depend>
  <exec_depend>trajectory_publisher</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>mcap</exec_depend>
  <exec_depend>foxglove-sdk</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
