# C unit tests of the firmware core, run by ctest (each executable exits non-zero on the first failure).
foreach(name test_pid test_sequencer test_frame test_core)
  add_executable(${name} ${name}.c ${CMAKE_CURRENT_SOURCE_DIR}/test_hal.c
                         ${CMAKE_CURRENT_SOURCE_DIR}/test_report.c)
  target_link_libraries(${name} PRIVATE lensfw_core)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${LENSFW_WARNINGS})
  add_test(NAME ${name} COMMAND ${name})
endforeach()
