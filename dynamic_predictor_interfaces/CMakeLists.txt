cmake_minimum_required(VERSION 3.16)
project(dynamic_predictor_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(nav_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/JointCommand.msg"
  "msg/PredictionError.msg"
  "srv/Predict.srv"
  DEPENDENCIES builtin_interfaces std_msgs sensor_msgs trajectory_msgs nav_msgs
)

# Workaround for ROS 2 from PyPI wheels (ros-jazzy-* packages on PyPI): the exported
# *__rosidl_generator_py targets of the wheels carry the include directories of the machine the
# wheels were built on (/opt/python/...). Re-point them at this machine's Python and NumPy headers.
# On a normal ROS install no target matches and this block does nothing.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
set(_dp_fixed_include_dirs ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
foreach(_dp_dep builtin_interfaces std_msgs sensor_msgs trajectory_msgs nav_msgs
        geometry_msgs service_msgs unique_identifier_msgs)
  set(_dp_target "${_dp_dep}::${_dp_dep}__rosidl_generator_py")
  if(TARGET ${_dp_target})
    get_target_property(_dp_dirs ${_dp_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_dp_dirs MATCHES "/opt/python/")
      set_target_properties(${_dp_target} PROPERTIES
        INTERFACE_INCLUDE_DIRECTORIES "${_dp_fixed_include_dirs}")
      message(STATUS "dynamic_predictor_interfaces: re-pointed include dirs of ${_dp_target}")
    endif()
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
