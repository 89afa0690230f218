# Top-level build: the firmware host library for the Python package (scikit-build-core) and the firmware tests.
cmake_minimum_required(VERSION 3.20)
project(lensmotion C)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/firmware/CMakeLists.txt)
  add_subdirectory(firmware)
endif()
