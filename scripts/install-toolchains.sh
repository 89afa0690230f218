#!/usr/bin/env bash
# Installs the firmware cross-compilers (Cortex-M and AVR), the AVR simulator (simavr, with its
# avr_mcu_section.h), QEMU's Arm system emulator (the Cortex-M tick budget), Chromium (for the demo report's browser
# test) and clang with libFuzzer (the firmware's fuzz harnesses) from Debian's packages when missing.
# LENSMOTION_SKIP_CROSS=1 skips the cross tools only; a missing Chromium is installed as root and otherwise
# only reported, since tests/test_report_browser.py then skips with that reason. Likewise clang with libFuzzer
# (clang, and libclang-rt-dev, whose libclang-rt-14-dev holds libclang_rt.fuzzer-*.a on bookworm): the bounded fuzz
# campaign of `make test` (scripts/fuzz.sh) then skips saying why; LENSMOTION_SKIP_FUZZ=1 leaves them out.
set -euo pipefail
cross_packages=(gcc-arm-none-eabi libnewlib-arm-none-eabi gcc-avr avr-libc simavr libsimavr-dev qemu-system-arm)
browser_packages=(chromium)
fuzz_packages=(clang libclang-rt-dev)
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
fuzz_missing=0
if [ "${LENSMOTION_SKIP_FUZZ:-0}" != 1 ] && ! bash "$(dirname "$0")/fuzz.sh" probe; then
  fuzz_missing=1
fi
if [ "${#packages[@]}" -eq 0 ] && [ "$browser_missing" = 0 ] && [ "$fuzz_missing" = 0 ]; then
  exit 0
fi
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
  if [ "$fuzz_missing" = 1 ]; then
    echo "install-toolchains: clang with libFuzzer not found (Debian packages ${fuzz_packages[*]}); the bounded fuzz" \
         "campaign of make test (scripts/fuzz.sh) will be skipped" >&2
  fi
  if [ "${#packages[@]}" -gt 0 ]; then
    echo "install-toolchains: need ${packages[*]} (Debian packages); install them, or set LENSMOTION_SKIP_CROSS=1" >&2
    exit 1
  fi
  if [ "$browser_missing" = 1 ]; then
    echo "install-toolchains: Chromium not found (Debian package ${browser_packages[*]}); the report's browser test" \
         "(tests/test_report_browser.py) will be skipped" >&2
  fi
  exit 0
fi
if [ "$browser_missing" = 1 ]; then
  packages+=("${browser_packages[@]}")
fi
if [ "$fuzz_missing" = 1 ]; then
  packages+=("${fuzz_packages[@]}")
fi
echo "install-toolchains: installing ${packages[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq "${packages[@]}" >/dev/null
