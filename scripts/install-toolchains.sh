#!/usr/bin/env bash
# Installs the firmware cross-compilers (Cortex-M and AVR) from Debian's packages when they are missing.
set -euo pipefail
packages=(gcc-arm-none-eabi libnewlib-arm-none-eabi gcc-avr avr-libc)
if command -v arm-none-eabi-gcc >/dev/null && command -v avr-gcc >/dev/null && [ -d /usr/lib/arm-none-eabi/newlib ] \
   && [ -d /usr/lib/avr/include ]; then
  exit 0
fi
if [ "${LENSMOTION_SKIP_CROSS:-0}" = 1 ]; then
  echo "install-toolchains: cross-compilers missing; LENSMOTION_SKIP_CROSS=1, so the cross builds are skipped" >&2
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
