cmake_minimum_required(VERSION 3.8)
project(ncs_interfaces)

# The testbed's ROS 2 interfaces (issue #14). Built from pip wheels by scripts/setup.sh, or by
# colcon in ros2_ws/ (scripts/colcon_build.sh); see docs/ros2.md, "Interfaces".
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Sample.msg"
  "msg/Ticks.msg"
  "msg/LaneBlock.msg"
  "srv/PrepareEpisode.srv"
  "srv/CloseRecording.srv"
  "action/RunEpisode.action"
  DEPENDENCIES std_msgs builtin_interfaces action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
