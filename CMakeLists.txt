# Top-level build: the firmware host library and the native deblurring kernels for the Python package
# (scikit-build-core), and the firmware tests.
cmake_minimum_required(VERSION 3.20)
project(lensmotion C)
enable_testing()
add_subdirectory(firmware)
add_subdirectory(native)
