<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>scene_decider</name>
  <version>0.1.0</version>
  <description>Learned tactical lane-change decisions (Graph-Q / DeepScene-Q) over scene representations, with a SUMO bridge and a safety gate.</description>
  <maintainer email="scene-decider@example.com">scene_decider developers</maintainer>
  <license>Apache-2.0</license>

  <!-- every ROS package the installed code imports (test/test_package.py compares this list with an AST
       scan of scene_decider/, sumo_bridge/ and launch/); pure-Python libraries without a rosdep key
       (torch, torch_geometric, rosbags, mcap, libsumo, ...) come from requirements.txt -->
  <depend>rclpy</depend>
  <depend>ament_index_python</depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>rcl_interfaces</depend>
  <depend>rosgraph_msgs</depend>
  <depend>scene_decider_msgs</depend>

  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>lifecycle_msgs</test_depend>
  <test_depend>rcl_interfaces</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
