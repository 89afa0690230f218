# CMake toolchain file: the firmware core and its C unit tests for an atmega2560 (16-bit int), run under simavr.
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR avr)
set(CMAKE_C_COMPILER avr-gcc)
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)
set(CMAKE_C_FLAGS_INIT "-mmcu=atmega2560 -DF_CPU=16000000UL")
set(CMAKE_CROSSCOMPILING_EMULATOR simavr)
set(LENSFW_TARGET "avr" CACHE STRING "what the firmware is built for")
