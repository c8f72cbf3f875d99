#!/usr/bin/env bash
# One entry point for a fresh Debian 12 machine:
#   scripts/dev.sh example   install dependencies, build (release), run the four-tank example
#                            and plot it with gnuplot (PNGs in out/four_tank-*/)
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
    install_deps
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
