#!/usr/bin/env bash
# libFuzzer campaigns on the firmware (firmware/fuzz/, docs/reliability.md): the two harnesses built with clang
# under ASan+UBSan (-fno-sanitize-recover=all) and run from the committed seed corpus (firmware/fuzz/corpus/, never
# written: new inputs go to a working corpus under build/fuzz/).
#   scripts/fuzz.sh check      bounded campaign (make test): each harness LENSMOTION_FUZZ_CHECK_SECONDS (25) s
#   scripts/fuzz.sh run        long campaign (make fuzz): each harness LENSMOTION_FUZZ_SECONDS (600) s, the working
#                              corpus kept in build/fuzz/corpus-<harness> for the next run
#   scripts/fuzz.sh build      build the harnesses (build/fuzz/fuzz_host, build/fuzz/fuzz_interrupt)
#   scripts/fuzz.sh coverage [DIR...]  line coverage of firmware/src from running the seed corpus and DIRs once
#                              (default: the long campaign's corpora); needs llvm-profdata and llvm-cov
#   scripts/fuzz.sh probe      exit 0 when clang can link a libFuzzer target (scripts/install-toolchains.sh asks)
# A crash or a violated invariant fails the campaign; the input is saved as build/fuzz/artifacts/<harness>-crash-*
# and replays with `build/fuzz/<harness> FILE`.
# Without clang or libFuzzer (Debian packages clang libclang-rt-dev; `make toolchains` installs them as root): the
# campaign is skipped with the reason where LENSMOTION_SKIP_FUZZ=1 or where they cannot be installed (not root, or no
# apt-get); otherwise (as root, where they should have been installed) it is an error.
# LENSFW_FUZZ_FIRMWARE=DIR builds the harnesses against another firmware tree (DIR/src, DIR/include, DIR/port/host),
# an old commit's say; LENSFW_FUZZ_CFLAGS adds compiler flags.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
MODE=${1:-check}
[ "$#" -gt 0 ] && shift
CC=${LENSFW_FUZZ_CC:-clang}
FIRMWARE=${LENSFW_FUZZ_FIRMWARE:-$ROOT/firmware}
OUT=${LENSFW_FUZZ_OUT:-$ROOT/build/fuzz}
SEEDS=$ROOT/firmware/fuzz/corpus
HARNESSES=(fuzz_host fuzz_interrupt)
SANITIZE=(-fsanitize=address,undefined -fno-sanitize-recover=all)
CFLAGS=(-std=c99 -g -O1 -fno-omit-frame-pointer -I"$FIRMWARE/include" -I"$FIRMWARE/port/host" -I"$ROOT/firmware/fuzz")
# The harnesses' own warnings; the core keeps those of its own build (gcc's, firmware/CMakeLists.txt).
WARNINGS=(-Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror)
# shellcheck disable=SC2206
EXTRA=(${LENSFW_FUZZ_CFLAGS:-})

# Whether $CC links a libFuzzer target with the sanitizers (clang alone is not enough: libFuzzer is in
# libclang-rt-*-dev).
probe() {
    command -v "$CC" >/dev/null 2>&1 || return 1
    local dir
    dir=$(mktemp -d)
    printf '#include <stddef.h>\n#include <stdint.h>\nint LLVMFuzzerTestOneInput(const uint8_t *d, size_t n);\n%s\n' \
        'int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }' >"$dir/probe.c"
    if "$CC" -fsanitize=fuzzer,address,undefined "$dir/probe.c" -o "$dir/probe" >/dev/null 2>&1; then
        rm -rf "$dir"
        return 0
    fi
    rm -rf "$dir"
    return 1
}

# Exit 0 (skipped) or 1 (error) when the toolchain is missing; return when it is there.
require_toolchain() {
    probe && return 0
    local why="clang with libFuzzer not found ($CC; Debian packages clang libclang-rt-dev)"
    if [ "${LENSMOTION_SKIP_FUZZ:-0}" = 1 ]; then
        echo "SKIPPED: fuzz campaign: $why (LENSMOTION_SKIP_FUZZ=1)"
        exit 0
    fi
    if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
        echo "SKIPPED: fuzz campaign: $why, and they cannot be installed here (not root, or no apt-get);" \
             "install them to run it"
        exit 0
    fi
    echo "error: $why; run \`make toolchains\` (scripts/install-toolchains.sh installs them as root), or set" \
         "LENSMOTION_SKIP_FUZZ=1" >&2
    exit 1
}

# Build both harnesses into $OUT with the flags given (the sanitizer or coverage flavour) unless they are newer
# than every source.
build() {
    local out=$1
    shift
    local flags=("$@")
    mkdir -p "$out/obj"
    local stamp="$out/.flags"
    local want="$CC ${CFLAGS[*]} ${flags[*]} ${EXTRA[*]}"
    local stale=0
    for h in "${HARNESSES[@]}"; do
        [ -x "$out/$h" ] || stale=1
    done
    if [ "$stale" = 0 ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ] &&
       [ -z "$(find "$FIRMWARE/src" "$FIRMWARE/include" "$FIRMWARE/port/host" "$ROOT/firmware/fuzz" \
               -name '*.[ch]' -newer "$out/${HARNESSES[0]}" -print -quit)" ]; then
        return 0
    fi
    local objs=()
    for src in "$FIRMWARE"/src/*.c; do
        local obj
        obj="$out/obj/$(basename "$src" .c).o"
        "$CC" "${CFLAGS[@]}" "${flags[@]}" "${EXTRA[@]}" -c "$src" -o "$obj"
        objs+=("$obj")
    done
    for src in "$ROOT/firmware/fuzz/fuzz_script.c" "$ROOT/firmware/fuzz/fuzz_check.c"; do
        local obj
        obj="$out/obj/$(basename "$src" .c).o"
        "$CC" "${CFLAGS[@]}" "${WARNINGS[@]}" "${flags[@]}" "${EXTRA[@]}" -c "$src" -o "$obj"
        objs+=("$obj")
    done
    for h in "${HARNESSES[@]}"; do
        "$CC" "${CFLAGS[@]}" "${WARNINGS[@]}" "${flags[@]}" "${EXTRA[@]}" "$ROOT/firmware/fuzz/$h.c" "${objs[@]}" \
            -o "$out/$h"
    done
    echo "$want" >"$stamp"
}

build_fuzzers() {
    build "$OUT" -fsanitize=fuzzer "${SANITIZE[@]}"
}

# One harness for $2 seconds with working corpus $3 (seeds read from $SEEDS); prints a summary line, fails on a
# crash or violated invariant.
campaign() {
    local h=$1 seconds=$2 work=$3
    local log="$OUT/$h.log"
    mkdir -p "$work" "$OUT/artifacts"
    local started=$SECONDS
    if ! "$OUT/$h" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -max_len=4096 -print_final_stats=1 \
            -artifact_prefix="$OUT/artifacts/$h-" "$work" "$SEEDS" >"$log" 2>&1; then
        tail -n 40 "$log" >&2
        echo "error: $h found a crash or a violated invariant (log $log):" >&2
        grep -m 1 -A 1 'invariant violated\|runtime error\|ERROR: AddressSanitizer' "$log" >&2 || true
        echo "the input is in $OUT/artifacts/; replay it with: [LENSFW_FUZZ_TRACE=1] $OUT/$h FILE" >&2
        exit 1
    fi
    local execs cov
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    cov=$(grep -E '^#[0-9]+' "$log" | tail -n 1 | grep -oE 'cov: [0-9]+ ft: [0-9]+ corp: [0-9]+/[0-9]+[a-zA-Z]*' || true)
    echo "$h: ${execs:-?} inputs executed in $((SECONDS - started)) s, no crash or violated invariant ($cov)"
}

case "$MODE" in
probe)
    probe
    ;;
build)
    require_toolchain
    build_fuzzers
    echo "built: ${HARNESSES[*]/#/$OUT/}"
    ;;
check)
    require_toolchain
    echo "== bounded fuzz campaign (firmware/fuzz; ASan+UBSan; ${LENSMOTION_FUZZ_CHECK_SECONDS:-25} s per harness)"
    build_fuzzers
    work=$(mktemp -d "$OUT/check.XXXXXX")
    trap 'rm -rf "$work"' EXIT
    for h in "${HARNESSES[@]}"; do
        campaign "$h" "${LENSMOTION_FUZZ_CHECK_SECONDS:-25}" "$work/$h"
    done
    ;;
run)
    require_toolchain
    echo "== fuzz campaign (firmware/fuzz; ASan+UBSan; ${LENSMOTION_FUZZ_SECONDS:-600} s per harness)"
    build_fuzzers
    for h in "${HARNESSES[@]}"; do
        campaign "$h" "${LENSMOTION_FUZZ_SECONDS:-600}" "$OUT/corpus-$h"
    done
    ;;
coverage)
    require_toolchain
    bindir=$(dirname "$(readlink -f "$(command -v "$CC")")")
    profdata=$(command -v llvm-profdata || echo "$bindir/llvm-profdata")
    llvmcov=$(command -v llvm-cov || echo "$bindir/llvm-cov")
    if [ ! -x "$profdata" ] || [ ! -x "$llvmcov" ]; then
        echo "error: llvm-profdata and llvm-cov not found (Debian package llvm)" >&2
        exit 1
    fi
    build "$OUT/coverage" -fsanitize=fuzzer -fprofile-instr-generate -fcoverage-mapping
    for h in "${HARNESSES[@]}"; do
        dirs=("$SEEDS")
        if [ "$#" -gt 0 ]; then
            dirs+=("$@")
        elif [ -d "$OUT/corpus-$h" ]; then
            dirs+=("$OUT/corpus-$h")
        fi
        rm -f "$OUT/coverage/$h".*.profraw
        if ! LLVM_PROFILE_FILE="$OUT/coverage/$h.%p.profraw" "$OUT/coverage/$h" -runs=0 \
                -artifact_prefix="$OUT/coverage/$h-" "${dirs[@]}" \
                >"$OUT/coverage/$h.log" 2>&1; then
            grep -m 1 -A 1 'invariant violated\|ERROR' "$OUT/coverage/$h.log" >&2 || true
            echo "error: an input of ${dirs[*]} fails $h (log $OUT/coverage/$h.log): fix that first" >&2
            exit 1
        fi
        "$profdata" merge -sparse "$OUT/coverage/$h".*.profraw -o "$OUT/coverage/$h.profdata"
        echo "== $h: line coverage of firmware/src over ${dirs[*]}"
        "$llvmcov" report "$OUT/coverage/$h" -instr-profile="$OUT/coverage/$h.profdata" "$FIRMWARE"/src/*.c
    done
    ;;
*)
    echo "usage: scripts/fuzz.sh [check|run|build|coverage [DIR...]|probe]" >&2
    exit 2
    ;;
esac
