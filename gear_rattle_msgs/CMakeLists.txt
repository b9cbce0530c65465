cmake_minimum_required(VERSION 3.16)
project(gear_rattle_msgs)

# Built against ROS 2 Kilted installed from PyPI wheels into the repository's .venv
# (see README.md and shared ROS2_FROM_PYPI.md): AMENT_PREFIX_PATH / CMAKE_PREFIX_PATH = .venv.

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)

# Trap fix: the exported CMake targets of the wheel-built message packages carry the include
# directory of the interpreter the wheels were built with (/opt/python/cp311-cp311/include/...).
# That path does not exist here, and CMake's generate step fails with
# "Imported target ... includes non-existent path".  Drop non-existent entries from
# INTERFACE_INCLUDE_DIRECTORIES of every imported target (called after all find_package calls,
# including those inside rosidl_generate_interfaces, and before ament_package()).
function(gear_rattle_filter_missing_includes)
  get_property(_targets DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_tgt IN LISTS _targets)
    get_target_property(_type ${_tgt} TYPE)
    if(_type STREQUAL "INTERFACE_LIBRARY" OR _type MATCHES "LIBRARY$")
      get_target_property(_incs ${_tgt} INTERFACE_INCLUDE_DIRECTORIES)
      if(_incs)
        set(_kept "")
        foreach(_inc IN LISTS _incs)
          if(_inc MATCHES "^\\$<" OR EXISTS "${_inc}")
            list(APPEND _kept "${_inc}")
          else()
            message(STATUS "gear_rattle_msgs: dropping non-existent include dir of ${_tgt}: ${_inc}")
          endif()
        endforeach()
        set_target_properties(${_tgt} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
      endif()
    endif()
  endforeach()
endfunction()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/EncoderSample.msg"
  "msg/ForcingSetpoint.msg"
  "msg/ServoCommand.msg"
  "msg/DisconnectionMeasurement.msg"
  "msg/Prediction.msg"
  "msg/EccentricityFit.msg"
  "msg/RigStatus.msg"
  "msg/EncoderSampleBatch.msg"
  "msg/ServoCommandBatch.msg"
  "srv/SetForcing.srv"
  "srv/ResetFault.srv"
  "action/RunSweep.action"
  DEPENDENCIES std_msgs builtin_interfaces action_msgs
)

gear_rattle_filter_missing_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
