#!/usr/bin/env bash
# Installs the firmware cross-compilers (Cortex-M and AVR), the AVR simulator (simavr, with its
# avr_mcu_section.h), QEMU's Arm system emulator (the Cortex-M tick budget) and Chromium (for the demo report's browser test) from Debian's packages when missing.
# LENSMOTION_SKIP_CROSS=1 skips the cross tools only; a missing Chromium is installed as root and otherwise
# only reported, since tests/test_report_browser.py then skips with that reason.
set -euo pipefail
cross_packages=(gcc-arm-none-eabi libnewlib-arm-none-eabi gcc-avr avr-libc simavr libsimavr-dev qemu-system-arm)
browser_packages=(chromium)
packages=()
if ! { command -v arm-none-eabi-gcc >/dev/null && command -v avr-gcc >/dev/null \
       && [ -d /usr/lib/arm-none-eabi/newlib ] && [ -d /usr/lib/avr/include ] && command -v simavr >/dev/null \
       && [ -f /usr/include/simavr/avr/avr_mcu_section.h ] && command -v qemu-system-arm >/dev/null; }; then
  if [ "${LENSMOTION_SKIP_CROSS:-0}" = 1 ]; then
    echo "install-toolchains: cross-compilers or simavr missing; LENSMOTION_SKIP_CROSS=1, so the cross builds" \
         "and the AVR simulation are skipped" >&2
  else
    packages+=("${cross_packages[@]}")
  fi
fi
browser_missing=0
if ! command -v chromium >/dev/null && [ ! -x /usr/bin/chromium ]; then
  browser_missing=1
fi
if [ "${#packages[@]}" -eq 0 ] && [ "$browser_missing" = 0 ]; then
  exit 0
fi
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
  if [ "${#packages[@]}" -gt 0 ]; then
    echo "install-toolchains: need ${packages[*]} (Debian packages); install them, or set LENSMOTION_SKIP_CROSS=1" >&2
    exit 1
  fi
  echo "install-toolchains: Chromium not found (Debian package ${browser_packages[*]}); the report's browser test" \
       "(tests/test_report_browser.py) will be skipped" >&2
  exit 0
fi
if [ "$browser_missing" = 1 ]; then
  packages+=("${browser_packages[@]}")
fi
echo "install-toolchains: installing ${packages[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq "${packages[@]}" >/dev/null
