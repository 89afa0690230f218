#!/usr/bin/env bash
# Measures the instructions of one lensfw_tick() on the Cortex-M4 build under QEMU (mps2-an386, -icount: 1 ns per
# instruction, SysTick at 25 MHz) and fails when a scenario exceeds LENSFW_TICK_BUDGET_INSTRUCTIONS (lensfw.h).
set -euo pipefail
cd "$(dirname "$0")/.."
ELF=${1:-build/firmware-arm/lensfw_tick_bench.elf}
BUDGET=$(sed -n 's/^#define LENSFW_TICK_BUDGET_INSTRUCTIONS \([0-9]*\)$/\1/p' firmware/include/lensfw/lensfw.h)
out=$(timeout 120 qemu-system-arm -M mps2-an386 -cpu cortex-m4 -nographic -semihosting -icount shift=0 \
      -monitor none -serial none -kernel "$ELF" 2>&1)
printf '%s\n' "$out" | grep '^tick-budget '
calibration=$(printf '%s\n' "$out" | awk '$2 == "calibration-loop-of-4" {print $3}')
if [ "$calibration" != 4 ]; then
    echo "error: the timing method is off (a 4-instruction loop reads ${calibration:-nothing})" >&2
    exit 1
fi
over=$(printf '%s\n' "$out" | awk -v budget="$BUDGET" '$1 == "tick-budget" && $2 != "calibration-loop-of-4" \
       && $3 > budget {print $2 " " $3}')
if [ -n "$over" ]; then
    echo "error: lensfw_tick exceeds its budget of $BUDGET instructions: $over" >&2
    exit 1
fi
echo "lensfw_tick within its budget of $BUDGET instructions"
