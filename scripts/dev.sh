#!/usr/bin/env bash
# One entry point for a fresh Debian 12 machine:
#   scripts/dev.sh example   install dependencies, build (release), run the four-tank example
#   scripts/dev.sh test      install dependencies, build and run every test, then again under
#                            AddressSanitizer + UndefinedBehaviorSanitizer
#   scripts/dev.sh deps      only install the Debian packages
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(g++ cmake make libeigen3-dev libsundials-dev libcli11-dev nlohmann-json3-dev
          libgtest-dev libbenchmark-dev libzmq3-dev cppzmq-dev gnuplot-nox libspectra-dev)

install_deps() {
  local sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update
  $sudo apt-get install -y --no-install-recommends "${PACKAGES[@]}"
}

case "${1:-}" in
  deps)
    install_deps
    ;;
  example)
    install_deps
    cmake --preset release
    cmake --build --preset release --target four_tank
    # The paper's four-tank scenario (section 5.1): its tuning as printed, then a tuning the
    # stability check certifies for all three controllers (docs/four_tank.md).
    ./build/release/examples/four_tank --out out/four_tank-paper
    ./build/release/examples/four_tank --pairing qb-to-1 --np 120 --r 1 --terminal-cost riccati \
      --out out/four_tank-certified
    ;;
  test)
    install_deps
    cmake --preset release
    cmake --build --preset release
    ctest --preset release
    cmake --preset sanitize
    cmake --build --preset sanitize
    ctest --preset sanitize
    ;;
  *)
    echo "usage: scripts/dev.sh example|test|deps" >&2
    exit 2
    ;;
esac
