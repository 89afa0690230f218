#!/usr/bin/env bash
# Firmware checks: generated header current, host build + C unit tests (ctest), Cortex-M4 and AVR cross builds
# with size reports, and no software division or floating point in the Cortex-M image.
# Set LENSMOTION_SKIP_CROSS=1 to skip the cross builds when a cross compiler is not installed.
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
fi
echo "firmware checks passed"
