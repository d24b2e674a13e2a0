# SPDX-License-Identifier: Apache-2.0
cmake_minimum_required(VERSION 3.8)
project(pegflex_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(shape_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Material.msg"
  "msg/ScannedObject.msg"
  "msg/NurbsSurface.msg"
  "msg/DeformationModel.msg"
  "msg/ObjectFeatures.msg"
  "msg/ControlPoint.msg"
  "msg/PlanarPose.msg"
  "msg/InsertionTrajectory.msg"
  "msg/InsertionOutcome.msg"
  "msg/CellStatus.msg"
  "srv/ComputeDeformation.srv"
  "srv/ExtractFeatures.srv"
  "srv/GetControlPoint.srv"
  "srv/AddExperience.srv"
  "srv/GetDensityInfo.srv"
  "srv/PlanInsertion.srv"
  "srv/GraspObject.srv"
  "action/ExecuteInsertion.action"
  DEPENDENCIES builtin_interfaces geometry_msgs shape_msgs std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
