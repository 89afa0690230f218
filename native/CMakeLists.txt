# lensrl: the native Richardson-Lucy kernels (src/lensmotion/native_rl.py binds them) and the FIR filters
# (native_filter.py); lenssim: the lens model's tick.
cmake_minimum_required(VERSION 3.20)
project(lensrl C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  set(NATIVE_WARNINGS -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror)
endif()

# A shared library of the package: exported symbols, unresolved ones an error at link time, installed beside the
# Python modules by scikit-build-core.
function(native_library target)
  target_include_directories(${target} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  set_target_properties(${target} PROPERTIES C_VISIBILITY_PRESET default)
  if(CMAKE_SYSTEM_NAME STREQUAL "Linux")
    target_link_options(${target} PRIVATE -Wl,--no-undefined)
  endif()
  if(SKBUILD)
    install(TARGETS ${target} LIBRARY DESTINATION lensmotion RUNTIME DESTINATION lensmotion)
  endif()
endfunction()

add_library(lensrl SHARED src/lensrl.c src/lensexp.c src/lensfilter.c)
native_library(lensrl)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  # -fopenmp-simd: the `omp simd` reductions vectorise without an OpenMP runtime; no -ffast-math, so every other
  # loop keeps IEEE semantics.
  target_compile_options(lensrl PRIVATE -O3 -fopenmp-simd -fno-math-errno ${NATIVE_WARNINGS})
  # The FIR filters give numpy's bits (src/lensmotion/native_filter.py): no multiply-add contraction in their
  # portable kernel.
  set_source_files_properties(src/lensfilter.c PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
endif()

# lenssim: the lens model's tick and the firmware-in-the-loop tick loop (src/lensmotion/native_lens.py binds it). No
# FMA contraction and no -ffast-math: it computes the Python sub-step loop's operations in the same order. It also
# holds the CCD sensor kernel (src/lenssensor.c).
add_library(lenssim SHARED src/lenssim.c src/lenssensor.c)
native_library(lenssim)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(lenssim PRIVATE -O2 -ffp-contract=off ${NATIVE_WARNINGS})
  # The sensor kernel (src/lensmotion/native_sensor.py binds it) is not bound to the Python lens model's operation
  # order: -O3 for it, still no -ffast-math (its rounding and rejection tests rely on IEEE semantics);
  # -fno-trapping-math (no value changes: it reads no floating-point exception flags) lets floor() vectorise.
  set_source_files_properties(src/lenssensor.c PROPERTIES COMPILE_OPTIONS "-O3;-fno-math-errno;-fno-trapping-math")
endif()
find_library(LENSSIM_MATH m)
if(LENSSIM_MATH)
  target_link_libraries(lenssim PRIVATE ${LENSSIM_MATH})
endif()
