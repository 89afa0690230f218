# lensfw: the portable lens-controller core (lensfw_core), the host port (lensfw_host) and the C unit tests.
cmake_minimum_required(VERSION 3.20)
project(lensfw C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

option(LENSFW_BUILD_TESTS "Build the C unit tests (ctest)" ON)

set(LENSFW_CORE_SOURCES
    ${CMAKE_CURRENT_SOURCE_DIR}/src/pid.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/frame.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/sequencer.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/lensfw.c)

if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  set(LENSFW_WARNINGS -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror)
endif()

add_library(lensfw_core STATIC ${LENSFW_CORE_SOURCES})
target_include_directories(lensfw_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_options(lensfw_core PRIVATE ${LENSFW_WARNINGS})

add_library(lensfw_host SHARED port/host/lensfw_host.c)
target_include_directories(lensfw_host PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/port/host)
target_link_libraries(lensfw_host PRIVATE lensfw_core)
target_compile_options(lensfw_host PRIVATE ${LENSFW_WARNINGS})
set_target_properties(lensfw_host PROPERTIES C_VISIBILITY_PRESET hidden)

if(SKBUILD)
  install(TARGETS lensfw_host LIBRARY DESTINATION lensmotion RUNTIME DESTINATION lensmotion)
  install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/../protocol/messages.txt DESTINATION lensmotion)
endif()

if(LENSFW_BUILD_TESTS AND NOT SKBUILD)
  enable_testing()
  add_subdirectory(tests)
endif()
