#!/usr/bin/env bash
# Firmware checks: generated files current, then one CMake build per target (firmware/CMakeLists.txt with the
# toolchain files of firmware/cmake/): the host library and C unit tests (ctest), the Cortex-M4 image with its size
# and no software division or floating point, and the core and the C unit tests on a simulated 16-bit-int AVR
# (ctest under simavr).
# Set LENSMOTION_SKIP_CROSS=1 to skip the cross builds and the simulation when a tool is not installed.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PY=${PYTHON:-$ROOT/.venv/bin/python}
[ -x "$PY" ] || PY=python3

echo "== generated protocol files"
"$PY" scripts/gen_protocol.py --check
echo "protocol_gen.h, dispatch_gen.h and docs/protocol.md's tables are current"

echo "== host build and C unit tests (build/firmware-host)"
cmake -S . -B build/firmware-host -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build/firmware-host -j2 >/dev/null
ctest --test-dir build/firmware-host --output-on-failure

need() {
    if ! command -v "$1" >/dev/null 2>&1; then
        if [ "${LENSMOTION_SKIP_CROSS:-0}" = 1 ]; then
            echo "SKIPPED: $1 not installed (LENSMOTION_SKIP_CROSS=1)"
            return 1
        fi
        echo "error: cross compiler $1 not found (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi" \
             "gcc-avr avr-libc, or set LENSMOTION_SKIP_CROSS=1)" >&2
        exit 1
    fi
}

if need arm-none-eabi-gcc; then
    echo "== Cortex-M4 image (build/firmware-arm/lensfw_cortex_m4.elf; toolchain firmware/cmake/cortex-m4.cmake)"
    cmake -S firmware -B build/firmware-arm -DCMAKE_TOOLCHAIN_FILE="$ROOT/firmware/cmake/cortex-m4.cmake" \
        -DCMAKE_BUILD_TYPE=MinSizeRel >/dev/null
    cmake --build build/firmware-arm -j2 >/dev/null
    ELF=build/firmware-arm/lensfw_cortex_m4.elf
    arm-none-eabi-size "$ELF"
    # Software division (__aeabi_*div*, __*divsi3, __*divdi3) or soft float (__aeabi_f*/d*, __*sf*/__*df*) must
    # not appear anywhere in the image: the tick path uses additions, shifts and hardware multiplies only.
    FORBIDDEN=$(arm-none-eabi-nm "$ELF" | awk '{print $NF}' |
        grep -E '^__aeabi_(.*div.*|f.*|d.*|[ui]2[fd].*)$|^__.*(div|mod)[sd]i3$|^__.*[sd]f[0-9]?$' || true)
    if [ -n "$FORBIDDEN" ]; then
        echo "error: forbidden helper symbols in $ELF:" >&2
        echo "$FORBIDDEN" >&2
        exit 1
    fi
    echo "no software division or floating-point helpers in the image"
    # The same port for QEMU's netduinoplus2 (tests/test_cortex_m_qemu.py runs it with USART2 on a pty).
    arm-none-eabi-size build/firmware-arm/lensfw_netduinoplus2.elf
    echo "== tick budget under QEMU (build/firmware-arm/lensfw_tick_bench.elf)"
    if command -v qemu-system-arm >/dev/null 2>&1; then
        bash scripts/tick-budget.sh build/firmware-arm/lensfw_tick_bench.elf
        echo "== critical section on QEMU's netduinoplus2 (build/firmware-arm/lensfw_critical_test.elf)"
        bash scripts/run-cortex-m-qemu.sh critical-test build/firmware-arm/lensfw_critical_test.elf
    elif [ "${LENSMOTION_SKIP_CROSS:-0}" = 1 ]; then
        echo "SKIPPED: qemu-system-arm not installed (LENSMOTION_SKIP_CROSS=1)"
    else
        echo "error: qemu-system-arm not found (apt-get install qemu-system-arm, or set LENSMOTION_SKIP_CROSS=1)" >&2
        exit 1
    fi
fi

if need avr-gcc; then
    # The core and the same C unit tests for an atmega2560 (16-bit int, 8 KiB SRAM), executed by ctest under simavr
    # (the toolchain file's emulator): each test image prints on simavr's console and ends with PASS or FAIL.
    echo "== AVR core and unit tests under simavr (atmega2560 at 16 MHz; toolchain firmware/cmake/avr.cmake)"
    if ! command -v simavr >/dev/null 2>&1 || [ ! -f /usr/include/simavr/avr/avr_mcu_section.h ]; then
        if [ "${LENSMOTION_SKIP_CROSS:-0}" = 1 ]; then
            echo "SKIPPED: simavr (simavr, libsimavr-dev) not installed (LENSMOTION_SKIP_CROSS=1)"
        else
            echo "error: simavr or its avr_mcu_section.h not found (apt-get install simavr libsimavr-dev, or set" \
                 "LENSMOTION_SKIP_CROSS=1)" >&2
            exit 1
        fi
    else
        cmake -S firmware -B build/firmware-avr -DCMAKE_TOOLCHAIN_FILE="$ROOT/firmware/cmake/avr.cmake" \
            -DCMAKE_BUILD_TYPE=MinSizeRel >/dev/null
        cmake --build build/firmware-avr -j2 >/dev/null
        avr-size -t build/firmware-avr/liblensfw_core.a
        SRAM_BYTES=8192
        MIN_STACK_BYTES=1024
        for name in test_frame test_pid test_sequencer test_core; do
            read -r text data bss _ < <(avr-size "build/firmware-avr/tests/$name" | tail -n 1)
            if [ $((SRAM_BYTES - data - bss)) -lt "$MIN_STACK_BYTES" ]; then
                echo "error: $name uses $((data + bss)) bytes of static SRAM, leaving under $MIN_STACK_BYTES of" \
                     "$SRAM_BYTES for the stack" >&2
                exit 1
            fi
            echo "$name: flash $text B, static SRAM $((data + bss)) B"
        done
        ctest --test-dir build/firmware-avr --output-on-failure
    fi
fi
echo "firmware checks passed"
