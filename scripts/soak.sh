#!/usr/bin/env bash
# The soak test of issue 13 (docs/faults.md, "Soak"): the multi-process four-tank loop
# (four_tank_distributed, CP-DMPC) for many samples with 5 % of the plans lost and a controller
# SIGKILLed by the launcher at --kill-first and every --kill-every samples after (controllers
# 0, 1, 0, ... in turn) and restarted --restart-after-ms later; the launcher samples every process's resident memory
# (VmRSS) every --monitor-every samples and reports it with the rounds that missed their
# deadline, the restarts and the tracking error per set-point phase and per block between kills.
#
#   scripts/soak.sh                       the full soak: 100000 samples at 10 ms, kills at
#                                         sample 600 and every 10000 after
#   scripts/soak.sh --samples 3000 --kill-every 1000 --out /tmp/soak
#   scripts/soak.sh --plot                also rss.png (needs gnuplot)
#   scripts/soak.sh --replot --out DIR    only the plot, of the run in DIR
#
# Writes OUT/report.json (the launcher's report; its runs[0].soak is the soak report),
# OUT/summary.txt (what is printed), OUT/cpdmpc-rss.tsv (the memory table) and, with --plot,
# OUT/rss.png. Exit status: the launcher's (0: every process ended as intended). Bash and the
# built binary only (no python), so that ctest can run it on a bare machine.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$here/build/release/transport/four_tank_distributed"
samples=100000
kill_every=10000
kill_first=600  # the first kill at the last set-point switch, in the transient
period_ms=10
drop=0.05
restart_after_ms=500
monitor_every=1000
deadline_ms=4
move_deadline_ms=8
out=""
plot=0
replot=0
extra=()

usage() { sed -n '2,18p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
need() { [[ $# -ge 2 && -n "$2" ]] || { echo "soak.sh: $1 needs a value" >&2; exit 2; }; }
while [[ $# -gt 0 ]]; do
  case "$1" in
    --bin) need "$@"; bin="$2"; shift 2 ;;
    --samples) need "$@"; samples="$2"; shift 2 ;;
    --kill-every) need "$@"; kill_every="$2"; shift 2 ;;
    --kill-first) need "$@"; kill_first="$2"; shift 2 ;;
    --period-ms) need "$@"; period_ms="$2"; shift 2 ;;
    --drop) need "$@"; drop="$2"; shift 2 ;;
    --restart-after-ms) need "$@"; restart_after_ms="$2"; shift 2 ;;
    --monitor-every) need "$@"; monitor_every="$2"; shift 2 ;;
    --deadline-ms) need "$@"; deadline_ms="$2"; shift 2 ;;
    --move-deadline-ms) need "$@"; move_deadline_ms="$2"; shift 2 ;;
    --out) need "$@"; out="$2"; shift 2 ;;
    --plot) plot=1; shift ;;
    --replot) plot=1; replot=1; shift ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) usage; exit 0 ;;
    *) echo "soak.sh: unknown option '$1' (--help)" >&2; exit 2 ;;
  esac
done
for v in samples kill_every kill_first restart_after_ms monitor_every deadline_ms move_deadline_ms; do
  [[ "${!v}" =~ ^[0-9]+$ ]] || { echo "soak.sh: --${v//_/-} must be a whole number, is '${!v}'" >&2; exit 2; }
done
[[ "$period_ms" =~ ^[0-9]+([.][0-9]+)?$ ]] || { echo "soak.sh: --period-ms must be a number, is '$period_ms'" >&2; exit 2; }
[[ $replot -eq 0 || -n "$out" ]] || { echo "soak.sh: --replot needs --out DIR" >&2; exit 2; }
[[ $replot -eq 1 || -x "$bin" ]] || { echo "soak.sh: no four_tank_distributed at '$bin' (build it, or --bin PATH)" >&2; exit 2; }
[[ -n "$out" ]] || out="$(mktemp -d /tmp/dmpc_soak.XXXXXX)"
mkdir -p "$out"

# Every process ends by itself after --timeout-s: the paced run plus the losses' waits, twice.
timeout_s=$(( (samples * ${period_ms%.*} / 1000) * 2 + 120 ))
(( timeout_s <= 3600 )) || timeout_s=3600

# The certified four-tank tuning of docs/four_tank.md (the paper's is unstable and winds the
# unconstrained pumps far beyond their limits): a kill must be judged on a loop that converges.
cmd=("$bin" --scheme cpdmpc --pairing qb --np 120 --r 1 --terminal-cost riccati
     --samples "$samples" --period-ms "$period_ms" --drop "$drop"
     --deadline-ms "$deadline_ms" --move-deadline-ms "$move_deadline_ms"
     --kill-every "$kill_every" --kill-first "$kill_first" --restart-after-ms "$restart_after_ms"
     --monitor-every "$monitor_every" --timeout-s "$timeout_s"
     --workdir "$out" --report "$out/report.json" "${extra[@]}")
rc=0
if [[ $replot -eq 0 ]]; then
  echo "soak: ${cmd[*]}" | tee "$out/summary.txt"
  # The launcher prints its summary at the end; the nodes' peer events (stderr) go to a file.
  "${cmd[@]}" > "$out/launcher.txt" 2> "$out/nodes.log" || rc=$?
  tee -a "$out/summary.txt" < "$out/launcher.txt"
  echo "soak: report $out/report.json, memory table $out/cpdmpc-rss.tsv, exit $rc" |
    tee -a "$out/summary.txt"
fi

if [[ $plot -eq 1 ]]; then
  if command -v gnuplot > /dev/null && [[ -s "$out/cpdmpc-rss.tsv" ]]; then
    cols=$(head -1 "$out/cpdmpc-rss.tsv" | awk -F'\t' '{print NF}')
    gnuplot <<EOF
set terminal pngcairo size 900,500 noenhanced
set output "$out/rss.png"
set datafile separator "\t"
set datafile missing "-"
set key outside right
set xlabel "sample"
set ylabel "VmRSS [MiB]"
set title "four_tank_distributed soak: resident memory per process"
plot for [c=2:$cols] "$out/cpdmpc-rss.tsv" using 1:(column(c)/1024.0) with linespoints title columnheader(c)
EOF
    echo "soak: plot $out/rss.png"
  else
    echo "soak: --plot needs gnuplot and a memory table; skipped" >&2
  fi
fi
exit $rc
