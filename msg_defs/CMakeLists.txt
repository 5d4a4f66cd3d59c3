cmake_minimum_required(VERSION 3.8)
project(scene_decider_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Vehicle.msg"
  "msg/VehicleArray.msg"
  "msg/Lane.msg"
  "msg/LaneArray.msg"
  "msg/TrafficSign.msg"
  "msg/TrafficSignArray.msg"
  "msg/EgoState.msg"
  "msg/LaneChangeCommand.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
