# Log-log plots of bench_scale's sweep (docs/scale.md):
#   gnuplot -e "dir='docs/figures/scale'" bench/scale.gp
# reads dir/scale.csv, writes dir/scale_<cost>.png.
if (!exists("dir")) dir = "."
set datafile separator ","
set terminal pngcairo size 900,600 noenhanced font ",11"
set logscale xy
set grid
set key left top
set xlabel "N (subsystems)"
# column numbers of scale.csv
N = 3; MODEL = 5; BUILD = 6; CERT = 7; NSPC = 9; RSS = 17
sel(p, s, col) = sprintf("< awk -F, 'NR > 1 && $1 == \"%s\" && $2 == \"%s\" {print $3 \",\" $%d}' %s/scale.csv", p, s, col, dir)
do for [cost in "model build certificate step rss"] {
  col = cost eq "model" ? MODEL : cost eq "build" ? BUILD : cost eq "certificate" ? CERT : cost eq "step" ? NSPC : RSS
  set output sprintf("%s/scale_%s.png", dir, cost)
  set ylabel (cost eq "step" ? "ns per controller per sample" : cost eq "rss" ? "peak RSS (bytes)" : cost . " (s)")
  set title sprintf("bench_scale: %s against N", cost)
  plot for [p in "chain grid"] for [s in "cmpc dmpc cpdmpc"] sel(p, s, col) using 1:2 with linespoints title p . " " . s
}
