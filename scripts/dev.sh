#!/usr/bin/env bash
# One entry point for a fresh Debian 12 machine:
#   scripts/dev.sh example   install dependencies, build (release), run the four-tank example
#                            and plot it with gnuplot (PNGs in out/four_tank-*/)
#   scripts/dev.sh test      install dependencies, check the format (clang-format), build with
#                            g++ and warnings as errors and run every test, then again with
#                            clang++ under AddressSanitizer + UndefinedBehaviorSanitizer; with
#                            DMPC_FUZZ_SECONDS=S set, also each fuzz target for S s (dev.sh fuzz)
#   scripts/dev.sh deps      only install the Debian packages (those of example and test)
#   scripts/dev.sh format-check   clang-format --dry-run --Werror over the tree's C++ sources
#                            (.clang-format); fails when a file would change
#   scripts/dev.sh format    reformat those files in place
#   scripts/dev.sh tidy [build-dir]   clang-tidy (.clang-tidy) over the library sources, from
#                            the compile_commands.json of build-dir (default build/release,
#                            configured if it has none); fails on what .clang-tidy makes errors
#   scripts/dev.sh fuzz [seconds]   build the libFuzzer targets with clang (whole library
#                            instrumented: fuzzer-no-link, ASan, UBSan) in build/fuzz and run
#                            each for `seconds` (default 60) from fuzz/corpus/ (docs/fuzzing.md)
# format-check, format and tidy install Debian's clang-format / clang-tidy (14 on Debian 12)
# when missing; CLANG_FORMAT, CLANG_TIDY name other binaries, TIDY_JOBS runs clang-tidy in
# parallel (default 1).
set -euo pipefail
cd "$(dirname "$0")/.."

# doxygen: the test `doxygen` (cmake/DmpcDoxygen.cmake) builds the API reference and fails on
# any warning; clang-format: the format check that scripts/dev.sh test runs first.
PACKAGES=(g++ cmake make libeigen3-dev libsundials-dev libcli11-dev nlohmann-json3-dev
          libgtest-dev libbenchmark-dev libzmq3-dev cppzmq-dev gnuplot-nox libspectra-dev
          doxygen clang-format)
# The sanitizer preset compiles with clang++ (about 35 % less CPU than g++ at the same -O1 on
# the library's instantiation units), which needs its sanitizer runtimes (libclang-rt-14-dev).
TEST_PACKAGES=(clang libclang-rt-14-dev)

apt_install() {
  local sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update
  $sudo apt-get install -y --no-install-recommends "$@"
}

install_deps() {
  apt_install "${PACKAGES[@]}"
}

# need_tool <command> <debian-package>: installs the package when the command is missing.
need_tool() {
  command -v "$1" >/dev/null 2>&1 || apt_install "$2"
}

# The C++ sources of the tree, NUL-separated: what git tracks (so no build directory), or,
# outside a git checkout, every *.hpp/*.cpp/*.h not under build*/ or out/.
list_sources() {
  if git rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    git ls-files -z -- '*.hpp' '*.cpp' '*.h'
  else
    find . \( -path './build*' -o -path './out' -o -path './.git' \) -prune -o \
      -type f \( -name '*.hpp' -o -name '*.cpp' -o -name '*.h' \) -print0
  fi
}

CLANG_FORMAT=${CLANG_FORMAT:-clang-format}
format_check() {
  [ "$CLANG_FORMAT" != clang-format ] || need_tool clang-format clang-format
  local log
  log=$(mktemp)
  if list_sources | xargs -0 "$CLANG_FORMAT" --dry-run --Werror 2>"$log"; then
    rm -f "$log"
    echo "format-check: every file is formatted ($("$CLANG_FORMAT" --version))"
    return 0
  fi
  head -n 60 "$log" >&2
  local files
  files=$(grep -E '^[^ ]+:[0-9]+:[0-9]+: (error|warning):' "$log" | cut -d: -f1 | sort -u | wc -l)
  rm -f "$log"
  echo "format-check: $files file(s) would change; scripts/dev.sh format applies .clang-format" >&2
  return 1
}

format_apply() {
  [ "$CLANG_FORMAT" != clang-format ] || need_tool clang-format clang-format
  list_sources | xargs -0 "$CLANG_FORMAT" -i
  echo "format: done ($("$CLANG_FORMAT" --version))"
}

# The library's compiled sources (core, io, plants, transport), as listed in the build's
# compile_commands.json; tools, examples, tests and benchmarks are left out.
CLANG_TIDY=${CLANG_TIDY:-clang-tidy}
tidy() {
  local dir=${1:-build/release}
  [ "$CLANG_TIDY" != clang-tidy ] || need_tool clang-tidy clang-tidy
  if [ ! -f "$dir/compile_commands.json" ]; then
    cmake -S . -B "$dir" -DCMAKE_EXPORT_COMPILE_COMMANDS=ON  # configure only
  fi
  local root
  root=$(pwd)
  local -a files
  mapfile -t files < <(grep -o '"file": *"[^"]*"' "$dir/compile_commands.json" \
    | sed 's/"file": *"\(.*\)"/\1/' | sort -u | while read -r f; do
        case ${f#"$root"/} in src/* | io/src/* | plants/*/src/* | transport/src/*) echo "$f" ;; esac
      done)
  if [ "${#files[@]}" -eq 0 ]; then
    echo "tidy: no library sources in $dir/compile_commands.json" >&2
    return 1
  fi
  echo "tidy: ${#files[@]} library sources, $("$CLANG_TIDY" --version | grep -m1 -i version)"
  # -Wno-unknown-warning-option: the database holds GCC's flags (-Wduplicated-cond, ...).
  # -std=c++17: CMake writes no -std flag when GCC's default (gnu++17) already satisfies
  # cxx_std_17, and clang-tidy 14 would parse the sources as C++14.
  printf '%s\0' "${files[@]}" | xargs -0 -n 1 -P "${TIDY_JOBS:-1}" \
    "$CLANG_TIDY" -p "$dir" --quiet --extra-arg=-Wno-unknown-warning-option \
    --extra-arg=-std=c++17
}

# libFuzzer runs (docs/fuzzing.md): new inputs go to build/fuzz/found/<target>/, crashes to
# build/fuzz/found/ (crash-*, leak-*, timeout-*, oom-*); the committed corpus is only read.
fuzz() {
  local seconds=${1:-60} dir=build/fuzz t
  need_tool clang++ clang
  cmake -S . -B "$dir" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++ \
    -DCMAKE_CXX_FLAGS="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined" \
    -DDMPC_FUZZ=ON -DDMPC_BUILD_TESTS=OFF -DDMPC_BUILD_EXAMPLES=OFF -DDMPC_BUILD_BENCHMARKS=OFF \
    -DDMPC_BUILD_PLANTS=OFF -DDMPC_BUILD_TOOLS=OFF -DDMPC_INSTALL=OFF
  cmake --build "$dir" --target fuzz_config fuzz_wire
  for t in config wire; do
    mkdir -p "$dir/found/$t"
    "$dir/fuzz/fuzz_$t" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 \
      -artifact_prefix="$dir/found/" "$dir/found/$t" "fuzz/corpus/$t"
  done
}

# Figures of one four_tank run (examples/plots/four_tank.gp); fails unless every PNG was written.
FOUR_TANK_PNGS=(fig6_cmpc fig7_dmpc fig8_cpdmpc fig9_solve_time outputs)
plot_four_tank() {
  local dir=$1 label=$2 f
  rm -f "$dir"/*.png
  gnuplot -e "dir='$dir'" -e "label='$label'" examples/plots/four_tank.gp
  for f in "${FOUR_TANK_PNGS[@]}"; do
    if [ ! -s "$dir/$f.png" ]; then
      echo "dev.sh: gnuplot did not write $dir/$f.png" >&2
      exit 1
    fi
  done
}

case "${1:-}" in
  deps)
    apt_install "${PACKAGES[@]}" "${TEST_PACKAGES[@]}"
    ;;
  example)
    install_deps
    cmake --preset release
    cmake --build --preset release --target four_tank
    # The paper's four-tank scenario (section 5.1): its tuning as printed, then a tuning the
    # stability check certifies for all three controllers (docs/four_tank.md).
    ./build/release/examples/four_tank --out out/four_tank-paper
    plot_four_tank out/four_tank-paper "paper tuning, qa-to-1"
    ./build/release/examples/four_tank --pairing qb-to-1 --np 120 --r 1 --terminal-cost riccati \
      --out out/four_tank-certified
    plot_four_tank out/four_tank-certified "certified: qb-to-1, Np 120, R 1, Riccati"
    echo "PNG figures (next to the CSVs and summary.json):"
    for run in out/four_tank-paper out/four_tank-certified; do
      for f in "${FOUR_TANK_PNGS[@]}"; do echo "  $run/$f.png"; done
    done
    ;;
  test)
    apt_install "${PACKAGES[@]}" "${TEST_PACKAGES[@]}"
    format_check
    cmake --preset release
    cmake --build --preset release
    ctest --preset release
    cmake --preset sanitize
    cmake --build --preset sanitize
    ctest --preset sanitize
    # The fuzz runs rebuild the whole library instrumented for libFuzzer (about 10 minutes on
    # 2 cores): only on request. The committed corpus is replayed by ctest in both builds above.
    if [ -n "${DMPC_FUZZ_SECONDS:-}" ]; then
      fuzz "$DMPC_FUZZ_SECONDS"
    else
      echo "dev.sh test: the fuzz runs are skipped (DMPC_FUZZ_SECONDS=60 scripts/dev.sh test, or dev.sh fuzz)"
    fi
    ;;
  format-check)
    format_check
    ;;
  format)
    format_apply
    ;;
  tidy)
    tidy "${2:-}"
    ;;
  fuzz)
    fuzz "${2:-60}"
    ;;
  *)
    echo "usage: scripts/dev.sh example|test|deps|format-check|format|tidy [build-dir]|fuzz [seconds]" >&2
    exit 2
    ;;
esac
