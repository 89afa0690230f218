# C unit tests of the firmware core, run by ctest: natively on the host, or on an AVR under simavr (the toolchain
# file's emulator), where each test prints PASS or FAIL on simavr's console.
foreach(name test_pid test_sequencer test_frame test_core)
  add_executable(${name} ${name}.c ${CMAKE_CURRENT_SOURCE_DIR}/test_hal.c
                         ${CMAKE_CURRENT_SOURCE_DIR}/test_report.c)
  target_link_libraries(${name} PRIVATE lensfw_core)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${LENSFW_WARNINGS})
  add_test(NAME ${name} COMMAND ${name})
  if(LENSFW_TARGET STREQUAL "avr")
    # simavr reads the MCU and the console register from the .mmcu section, linked outside the flash so that
    # simavr 1.6 loads .data from the right address.
    target_include_directories(${name} SYSTEM PRIVATE /usr/include/simavr)
    target_link_options(${name} PRIVATE -Wl,--undefined=_mmcu,--section-start=.mmcu=0x910000)
    set_tests_properties(${name} PROPERTIES PASS_REGULAR_EXPRESSION "O:PASS" FAIL_REGULAR_EXPRESSION "O:FAIL"
                         TIMEOUT 300)
  endif()
endforeach()
