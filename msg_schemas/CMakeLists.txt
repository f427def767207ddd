# The mapf_gpt_msgs interface package, built with plain CMake against the ROS 2 Jazzy wheels
# of a Python venv (no /opt/ros needed); a colcon workspace builds it too (docs/ROS.md).
# scripts/build_msgs.sh drives the venv build:
#   cmake -S msg_schemas -B build/msgs -G Ninja -DCMAKE_PREFIX_PATH=<venv> \
#         -DCMAKE_INSTALL_PREFIX=<venv> -DPython3_EXECUTABLE=<venv>/bin/python
cmake_minimum_required(VERSION 3.20)
project(mapf_gpt_msgs)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
endif()

# Typesupport discovery (rosidl_typesupport_c/cpp) reads AMENT_PREFIX_PATH at configure time;
# with the wheels nothing sets it, so point it at the prefix we build against.
if(NOT DEFINED ENV{AMENT_PREFIX_PATH} OR "$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
  list(GET CMAKE_PREFIX_PATH 0 _mapf_gpt_prefix)
  set(ENV{AMENT_PREFIX_PATH} "${_mapf_gpt_prefix}")
  message(STATUS "AMENT_PREFIX_PATH not set: using ${_mapf_gpt_prefix}")
endif()

find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AgentObservation.msg"
  "msg/AgentAction.msg"
  "msg/ObservationArray.msg"
  "msg/ActionArray.msg"
  "msg/FleetState.msg"
  "msg/EpisodeResult.msg"
  "msg/AgentGoals.msg"
  "msg/WeightsUpdate.msg"
  "msg/WeightsStatus.msg"
  "srv/ReloadWeights.srv"
  DEPENDENCIES std_msgs
)

# The wheels' exported *__rosidl_generator_py targets carry include directories of the
# container they were built in (/opt/python/cp311-cp311/...), which do not exist here and
# fail the generate step. Swap those for this interpreter's include directories.
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    continue()
  endif()
  set(_fixed "")
  set(_changed FALSE)
  foreach(_dir IN LISTS _dirs)
    if(_dir MATCHES "^/opt/python/")
      set(_changed TRUE)
    else()
      list(APPEND _fixed "${_dir}")
    endif()
  endforeach()
  if(_changed)
    list(APPEND _fixed ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
    list(REMOVE_DUPLICATES _fixed)
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime std_msgs)
ament_package()
