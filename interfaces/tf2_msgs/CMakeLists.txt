# The message part of ROS 2 Jazzy's tf2_msgs (geometry2), for a venv without a ROS install.
# scripts/setup builds it with rosidl from the package registry; on a ROS install the real
# tf2_msgs is used and this is skipped. The .msg files are upstream's, unchanged, so the
# RIHS01 type hashes (and the DDS type names) are the upstream ones.
cmake_minimum_required(VERSION 3.21)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

# The pip wheels' exported *_rosidl_generator_py targets name the include directories of the machine
# that built them (/opt/python/...); drop the ones that do not exist here (ours come from Python3).
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_dirs)
    set(_kept "")
    foreach(_dir IN LISTS _dirs)
      if(EXISTS "${_dir}" OR _dir MATCHES "^\\$<")
        list(APPEND _kept "${_dir}")
      endif()
    endforeach()
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
