#!/usr/bin/env bash
# The Cortex-M port executed on QEMU's netduinoplus2 (STM32F405; docs/firmware.md, "The Cortex-M image on QEMU").
#
#   scripts/run-cortex-m-qemu.sh [firmware] [ELF]   the firmware image (default
#       build/firmware-arm/lensfw_netduinoplus2.elf) with USART2 on a pseudo-terminal: QEMU prints
#       "char device redirected to /dev/pts/N (label serial1)"; talk to it with
#       `lensmotion device status --port /dev/pts/N` etc. Ctrl-C ends it.
#   scripts/run-cortex-m-qemu.sh critical-test [ELF]   the critical-section self-test (default
#       build/firmware-arm/lensfw_critical_test.elf) with semihosting under -icount shift=0; exits 1 when a check
#       fails (firmware-check.sh runs it).
#
# The firmware runs in real time (no -icount: QEMU's virtual clock follows the host's, so the host's timeouts and
# the firmware's link watchdog mean what they say). Keep the pty open between clients: QEMU notices a client on a
# pty only by a 1 s poll, and meanwhile drops what the firmware sends (tests/test_cortex_m_qemu.py holds it open).
set -euo pipefail
cd "$(dirname "$0")/.."
MODE=${1:-firmware}
case "$MODE" in
    firmware)
        ELF=${2:-build/firmware-arm/lensfw_netduinoplus2.elf}
        exec qemu-system-arm -M netduinoplus2 -nographic -monitor none -serial null -serial pty -kernel "$ELF"
        ;;
    critical-test)
        ELF=${2:-build/firmware-arm/lensfw_critical_test.elf}
        status=0
        out=$(timeout 60 qemu-system-arm -M netduinoplus2 -nographic -semihosting -icount shift=0 -monitor none \
              -serial none -kernel "$ELF" 2>&1) || status=$?
        printf '%s\n' "$out"
        if [ "$status" -ne 0 ] || ! printf '%s\n' "$out" | grep -qx 'critical-test PASS'; then
            echo "error: the critical-section self-test failed (exit status $status)" >&2
            exit 1
        fi
        ;;
    *)
        echo "usage: $0 [firmware [ELF] | critical-test [ELF]]" >&2
        exit 2
        ;;
esac
