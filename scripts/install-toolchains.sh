#!/usr/bin/env bash
# Installs the firmware cross-compilers (Cortex-M and AVR) and the AVR simulator (simavr, with its
# avr_mcu_section.h) from Debian's packages when they are missing.
set -euo pipefail
packages=(gcc-arm-none-eabi libnewlib-arm-none-eabi gcc-avr avr-libc simavr libsimavr-dev)
if command -v arm-none-eabi-gcc >/dev/null && command -v avr-gcc >/dev/null && [ -d /usr/lib/arm-none-eabi/newlib ] \
   && [ -d /usr/lib/avr/include ] && command -v simavr >/dev/null \
   && [ -f /usr/include/simavr/avr/avr_mcu_section.h ]; then
  exit 0
fi
if [ "${LENSMOTION_SKIP_CROSS:-0}" = 1 ]; then
  echo "install-toolchains: cross-compilers or simavr missing; LENSMOTION_SKIP_CROSS=1, so the cross builds" \
       "and the AVR simulation are skipped" >&2
  exit 0
fi
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
  echo "install-toolchains: need ${packages[*]} (Debian packages); install them, or set LENSMOTION_SKIP_CROSS=1" >&2
  exit 1
fi
echo "install-toolchains: installing ${packages[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq "${packages[@]}" >/dev/null
