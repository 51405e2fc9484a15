cmake_minimum_required(VERSION 3.20)
project(tal_msgs)

# Built by `pip install ./tal_msgs_py` (scikit-build-core) against the ROS 2 PyPI wheels,
# or by plain CMake against any ROS 2 install. See docs/ros.md.

# --- Gap 2: AMENT_PREFIX_PATH must name the prefix(es) holding the wheels' share/. -----
# Under pip's isolated build the ROS build packages live in pip's build environment, the
# runtime ones (std_msgs, ...) may live in the target venv. Find both from Python.
if(NOT DEFINED ENV{AMENT_PREFIX_PATH} OR "$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
  if(DEFINED Python_EXECUTABLE)
    set(_tal_py "${Python_EXECUTABLE}")
  elseif(DEFINED Python3_EXECUTABLE)
    set(_tal_py "${Python3_EXECUTABLE}")
  else()
    find_program(_tal_py NAMES python3 python REQUIRED)
  endif()
  execute_process(
    COMMAND "${_tal_py}" "${CMAKE_CURRENT_SOURCE_DIR}/cmake/ament_prefixes.py"
    OUTPUT_VARIABLE _tal_prefixes
    OUTPUT_STRIP_TRAILING_WHITESPACE
    RESULT_VARIABLE _tal_rc)
  if(NOT _tal_rc EQUAL 0 OR "${_tal_prefixes}" STREQUAL "")
    message(FATAL_ERROR "tal_msgs: could not find a prefix with share/ament_index "
      "(install the ROS build wheels, or set AMENT_PREFIX_PATH)")
  endif()
  set(ENV{AMENT_PREFIX_PATH} "${_tal_prefixes}")
  string(REPLACE ":" ";" _tal_prefix_list "${_tal_prefixes}")
  list(PREPEND CMAKE_PREFIX_PATH ${_tal_prefix_list})
  message(STATUS "tal_msgs: AMENT_PREFIX_PATH=${_tal_prefixes}")
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

# --- Gap 3: the wheels' exported *__rosidl_generator_py targets carry include paths of
# the machine that built the wheels (/opt/python/...). Drop the entries that do not exist.
get_property(_tal_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_tgt IN LISTS _tal_imported)
  if(_tgt MATCHES "__rosidl_generator_py$")
    get_target_property(_incs ${_tgt} INTERFACE_INCLUDE_DIRECTORIES)
    if(_incs)
      set(_kept "")
      foreach(_inc IN LISTS _incs)
        if(_inc MATCHES "^\\$<" OR EXISTS "${_inc}")
          list(APPEND _kept "${_inc}")
        else()
          message(STATUS "tal_msgs: dropping non-existent include ${_inc} of ${_tgt}")
        endif()
      endforeach()
      set_target_properties(${_tgt} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/VehicleState.msg"
  "msg/EngineFailure.msg"
  "msg/ReplanRequest.msg"
  "msg/PhaseTrajectory.msg"
  "msg/AbortPlan.msg"
  "msg/AbortCandidate.msg"
  "msg/AbortDecision.msg"
  "msg/SiteReachability.msg"
  "msg/AbortCapability.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
