#!/usr/bin/env bash
# Firmware checks: generated header current, host build + C unit tests (ctest), Cortex-M4 and AVR cross builds
# with size reports, no software division or floating point in the Cortex-M image, and the C unit tests run on a
# simulated 16-bit-int AVR (simavr).
# Set LENSMOTION_SKIP_CROSS=1 to skip the cross builds and the simulation when a tool is not installed.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PY=${PYTHON:-$ROOT/.venv/bin/python}
[ -x "$PY" ] || PY=python3
CORE_SOURCES=(firmware/src/pid.c firmware/src/frame.c firmware/src/sequencer.c firmware/src/lensfw.c)
WARN=(-std=c99 -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror)

echo "== protocol header"
"$PY" scripts/gen_protocol.py --check
echo "protocol_gen.h is current"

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
    echo "== Cortex-M4 image (build/firmware-arm/lensfw_cortex_m4.elf)"
    mkdir -p build/firmware-arm
    ELF=build/firmware-arm/lensfw_cortex_m4.elf
    arm-none-eabi-gcc "${WARN[@]}" -Os -mcpu=cortex-m4 -mthumb -mfloat-abi=soft -ffunction-sections \
        -fdata-sections -Ifirmware/include "${CORE_SOURCES[@]}" firmware/port/cortex-m/*.c -nostartfiles \
        --specs=nosys.specs -Wl,--gc-sections -T firmware/port/cortex-m/stm32f401.ld -o "$ELF"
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
fi

if need avr-gcc; then
    echo "== AVR compile of the core (atmega2560, 16-bit int; build/firmware-avr)"
    mkdir -p build/firmware-avr
    OBJS=()
    for src in "${CORE_SOURCES[@]}"; do
        obj=build/firmware-avr/$(basename "$src" .c).o
        avr-gcc "${WARN[@]}" -Os -mmcu=atmega2560 -Ifirmware/include -c "$src" -o "$obj"
        OBJS+=("$obj")
    done
    avr-size -t "${OBJS[@]}"

    # The same C unit tests executed on a simulated atmega2560 (16-bit int, 8 KiB SRAM): each test image prints
    # on simavr's console (GPIOR0) and ends with a PASS or FAIL line; simavr stops when the CPU sleeps with
    # interrupts disabled. The .mmcu section (simavr's MCU tags) is linked outside the flash so that simavr 1.6
    # loads .data from the right address.
    echo "== AVR unit tests under simavr (atmega2560 at 16 MHz; build/firmware-avr)"
    if ! command -v simavr >/dev/null 2>&1 || [ ! -f /usr/include/simavr/avr/avr_mcu_section.h ]; then
        if [ "${LENSMOTION_SKIP_CROSS:-0}" = 1 ]; then
            echo "SKIPPED: simavr (simavr, libsimavr-dev) not installed (LENSMOTION_SKIP_CROSS=1)"
        else
            echo "error: simavr or its avr_mcu_section.h not found (apt-get install simavr libsimavr-dev, or set" \
                 "LENSMOTION_SKIP_CROSS=1)" >&2
            exit 1
        fi
    else
        SRAM_BYTES=8192
        MIN_STACK_BYTES=1024
        AVR_FAILED=()
        for name in test_frame test_pid test_sequencer test_core; do
            elf=build/firmware-avr/$name.elf
            avr-gcc "${WARN[@]}" -Os -mmcu=atmega2560 -DF_CPU=16000000UL -Ifirmware/include -Ifirmware/tests \
                -isystem /usr/include/simavr "firmware/tests/$name.c" firmware/tests/test_hal.c \
                firmware/tests/test_report.c "${OBJS[@]}" -Wl,--undefined=_mmcu,--section-start=.mmcu=0x910000 \
                -o "$elf"
            read -r text data bss _ < <(avr-size "$elf" | tail -n 1)
            if [ $((SRAM_BYTES - data - bss)) -lt "$MIN_STACK_BYTES" ]; then
                echo "error: $name uses $((data + bss)) bytes of static SRAM, leaving under $MIN_STACK_BYTES of" \
                     "$SRAM_BYTES for the stack" >&2
                exit 1
            fi
            start=$(date +%s.%N)
            rc=0
            out=$(timeout 300 simavr "$elf" 2>&1) || rc=$?
            seconds=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN {printf "%.1f", b - a}')
            console=$(printf '%s\n' "$out" | sed -n 's/^O://p')
            result=$(printf '%s\n' "$console" | tail -n 1)
            if [ "$rc" -eq 0 ] && [ "$result" = PASS ]; then
                echo "$name: PASS on AVR (${seconds} s in simavr, flash $text B, static SRAM $((data + bss)) B)"
            else
                echo "$name: FAIL on AVR (simavr exit status $rc, 124 = timed out; ${seconds} s):"
                printf '%s\n' "$out" | sed 's/^/    /'
                AVR_FAILED+=("$name")
            fi
        done
        if [ "${#AVR_FAILED[@]}" -gt 0 ]; then
            echo "error: C unit tests failed on the AVR: ${AVR_FAILED[*]}" >&2
            exit 1
        fi
    fi
fi
echo "firmware checks passed"
