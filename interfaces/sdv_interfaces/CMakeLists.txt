cmake_minimum_required(VERSION 3.8)
project(sdv_interfaces)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/VehicleControl.msg"
  "msg/RuleVerdict.msg"
  "msg/PolicyPrediction.msg"
  "msg/SimEvent.msg"
  "msg/SimEvents.msg"
  "msg/InstructionEmbedding.msg"
  "msg/InstructionIntent.msg"
  "msg/ExpertCommand.msg"
  "msg/VisibleBuilding.msg"
  "msg/GroundTruth.msg"
  DEPENDENCIES std_msgs
)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
