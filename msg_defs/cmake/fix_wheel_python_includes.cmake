# Passed as -DCMAKE_PROJECT_INCLUDE when building against the ROS 2 PyPI wheels (see setup.py).
# The wheels' exported *__rosidl_generator_py targets carry the build host's Python include
# directory (/opt/python/cp311-cp311/include/python3.11). At the end of configure we point those
# imported targets at this machine's Python and NumPy include directories instead.
# A normal ROS 2 install (colcon build) does not use this file.
function(scene_decider_fix_wheel_python_includes)
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_t IN LISTS _targets)
    if(_t MATCHES "__rosidl_generator_py$")
      get_target_property(_inc ${_t} INTERFACE_INCLUDE_DIRECTORIES)
      if(_inc)
        list(FILTER _inc EXCLUDE REGEX "^/opt/python/")
        list(APPEND _inc ${SCENE_DECIDER_PYTHON_INCLUDES})
        set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_inc}")
      endif()
    endif()
  endforeach()
endfunction()
cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL scene_decider_fix_wheel_python_includes)
