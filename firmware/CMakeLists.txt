# lensfw: the portable lens-controller core (lensfw_core) and, by target, the host library (lensfw_host) with the C
# unit tests, the Cortex-M4 image, or the core and the C unit tests for an AVR under simavr (cmake/*.cmake).
cmake_minimum_required(VERSION 3.20)
project(lensfw C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)

set(LENSFW_TARGET "host" CACHE STRING "what the firmware is built for: host, cortex-m4 or avr (toolchain files)")
option(LENSFW_BUILD_TESTS "Build the C unit tests (ctest)" ON)

# The one list of the core's sources, for every target.
set(LENSFW_CORE_SOURCES
    ${CMAKE_CURRENT_SOURCE_DIR}/src/pid.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/frame.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/sequencer.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/lensfw.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/tick.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/commands.c
    ${CMAKE_CURRENT_SOURCE_DIR}/src/store.c)

if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  set(LENSFW_WARNINGS -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror)
endif()

add_library(lensfw_core STATIC ${LENSFW_CORE_SOURCES})
target_include_directories(lensfw_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_options(lensfw_core PRIVATE ${LENSFW_WARNINGS})

if(LENSFW_TARGET STREQUAL "host")
  set_target_properties(lensfw_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
  add_library(lensfw_host SHARED port/host/lensfw_host.c)
  target_include_directories(lensfw_host PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/port/host)
  target_link_libraries(lensfw_host PRIVATE lensfw_core)
  target_compile_options(lensfw_host PRIVATE ${LENSFW_WARNINGS})
  set_target_properties(lensfw_host PROPERTIES C_VISIBILITY_PRESET hidden)
  if(CMAKE_SYSTEM_NAME STREQUAL "Linux")
    # An unresolved symbol (say, the handler of a message added to messages.txt) fails the build, not the load.
    target_link_options(lensfw_host PRIVATE -Wl,--no-undefined)
  endif()
  if(SKBUILD)
    install(TARGETS lensfw_host LIBRARY DESTINATION lensmotion RUNTIME DESTINATION lensmotion)
    install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/../protocol/messages.txt DESTINATION lensmotion)
  endif()
  if(LENSFW_BUILD_TESTS AND NOT SKBUILD)
    enable_testing()
    add_subdirectory(tests)
  endif()
elseif(LENSFW_TARGET STREQUAL "cortex-m4")
  file(GLOB LENSFW_CORTEX_M_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/port/cortex-m/*.c)
  add_executable(lensfw_cortex_m4.elf ${LENSFW_CORTEX_M_SOURCES})
  target_link_libraries(lensfw_cortex_m4.elf PRIVATE lensfw_core)
  target_compile_options(lensfw_cortex_m4.elf PRIVATE ${LENSFW_WARNINGS})
  target_link_options(lensfw_cortex_m4.elf PRIVATE -T ${CMAKE_CURRENT_SOURCE_DIR}/port/cortex-m/stm32f401.ld)
  set_target_properties(lensfw_cortex_m4.elf PROPERTIES LINK_DEPENDS
                        ${CMAKE_CURRENT_SOURCE_DIR}/port/cortex-m/stm32f401.ld)
  # The tick's instruction budget, measured under QEMU (mps2-an386, -icount): scripts/tick-budget.sh.
  add_executable(lensfw_tick_bench.elf port/qemu-bench/tick_bench.c port/cortex-m/startup.c)
  target_link_libraries(lensfw_tick_bench.elf PRIVATE lensfw_core)
  target_compile_options(lensfw_tick_bench.elf PRIVATE ${LENSFW_WARNINGS})
  target_link_options(lensfw_tick_bench.elf PRIVATE -T ${CMAKE_CURRENT_SOURCE_DIR}/port/qemu-bench/mps2_an386.ld)
  # The same port built for QEMU's netduinoplus2 (STM32F405, SYSCLK 168 MHz; docs/firmware.md), executed
  # with USART2 on a pty by tests/test_cortex_m_qemu.py, and the critical-section self-test for that board
  # (semihosting; scripts/run-cortex-m-qemu.sh critical-test).
  # QEMU's USART takes one byte per turn of QEMU's main loop, which on a busy host can leave milliseconds between
  # two bytes of a frame: that core allows 100 quiet ticks inside a frame (LENSFW_RX_TIMEOUT_TICKS, 5 on the MCU).
  add_library(lensfw_core_netduinoplus2 STATIC ${LENSFW_CORE_SOURCES})
  target_include_directories(lensfw_core_netduinoplus2 PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_compile_definitions(lensfw_core_netduinoplus2 PRIVATE LENSFW_RX_TIMEOUT_TICKS=100)
  target_compile_options(lensfw_core_netduinoplus2 PRIVATE ${LENSFW_WARNINGS})
  add_executable(lensfw_netduinoplus2.elf ${LENSFW_CORTEX_M_SOURCES})
  target_compile_definitions(lensfw_netduinoplus2.elf PRIVATE LENSFW_BOARD_NETDUINOPLUS2)
  target_link_libraries(lensfw_netduinoplus2.elf PRIVATE lensfw_core_netduinoplus2)
  target_compile_options(lensfw_netduinoplus2.elf PRIVATE ${LENSFW_WARNINGS})
  target_link_options(lensfw_netduinoplus2.elf PRIVATE -T ${CMAKE_CURRENT_SOURCE_DIR}/port/cortex-m/stm32f401.ld)
  add_executable(lensfw_critical_test.elf port/netduinoplus2/critical_test.c port/cortex-m/hal_stm32f4.c
                 port/cortex-m/startup.c)
  target_compile_definitions(lensfw_critical_test.elf PRIVATE LENSFW_BOARD_NETDUINOPLUS2)
  target_include_directories(lensfw_critical_test.elf PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_compile_options(lensfw_critical_test.elf PRIVATE ${LENSFW_WARNINGS})
  target_link_options(lensfw_critical_test.elf PRIVATE -T ${CMAKE_CURRENT_SOURCE_DIR}/port/cortex-m/stm32f401.ld)
elseif(LENSFW_TARGET STREQUAL "avr")
  if(LENSFW_BUILD_TESTS)
    enable_testing()
    add_subdirectory(tests)
  endif()
else()
  message(FATAL_ERROR "LENSFW_TARGET must be host, cortex-m4 or avr, got ${LENSFW_TARGET}")
endif()
