# Figures 6-9 of the paper's section 5.1 from the files `four_tank --out DIR` writes.
#   gnuplot -e "dir='DIR'" -e "label='paper tuning, qa-to-1'" examples/plots/four_tank.gp
# Writes DIR/fig6_cmpc.png, DIR/fig7_dmpc.png, DIR/fig8_cpdmpc.png (dynamic response: levels
# with set-points, flows), DIR/fig9_solve_time.png (Controller::step time per sample) and
# DIR/outputs.png (the outputs h1, h2 of every controller against the set-points).
# A controller whose CSV is missing is skipped.
if (!exists("dir")) dir = "."
if (!exists("label")) label = ""

set datafile separator ","
set terminal pngcairo size 900,720 enhanced font "Sans,10"
exists_file(f) = int(system("[ -f '" . f . "' ] && echo 1 || echo 0"))

names = "cmpc dmpc cpdmpc"
titles = "CMPC DMPC CP-DMPC"
figs = "fig6 fig7 fig8"

# CSV columns: 1 t_s, 2-5 h1..h4 [m], 6 qa, 7 qb [m^3/h], 8 r1, 9 r2 [m], 10 dqa, 11 dqb,
# 12 solve_time_us, 13 numbers_sent.
do for [i = 1:3] {
  csv = dir . "/" . word(names, i) . ".csv"
  if (exists_file(csv)) {
    set output dir . "/" . word(figs, i) . "_" . word(names, i) . ".png"
    set multiplot layout 2,1 title "Four-tank, " . word(titles, i) . (label eq "" ? "" : " (" . label . ")")
    set xrange [0:*]
    set grid
    set key outside right top
    set ylabel "level [m]"
    unset xlabel
    set yrange [*:*]
    plot csv using 1:2 with lines lw 2 lc rgb "#1f77b4" title "h_1", \
         csv using 1:8 with lines lw 1 dt 2 lc rgb "#1f77b4" title "r_1", \
         csv using 1:3 with lines lw 2 lc rgb "#d62728" title "h_2", \
         csv using 1:9 with lines lw 1 dt 2 lc rgb "#d62728" title "r_2", \
         csv using 1:4 with lines lw 1 lc rgb "#9edae5" title "h_3", \
         csv using 1:5 with lines lw 1 lc rgb "#ff9896" title "h_4"
    set xlabel "t [s]"
    set ylabel "flow [m^3/h]"
    set yrange [-0.2:4.2]
    plot csv using 1:6 with steps lw 2 lc rgb "#2ca02c" title "q_a", \
         csv using 1:7 with steps lw 2 lc rgb "#9467bd" title "q_b", \
         3.26 with lines dt 3 lc rgb "#2ca02c" title "q_a max", \
         4.0 with lines dt 3 lc rgb "#9467bd" title "q_b max", \
         0.0 with lines dt 3 lc rgb "black" title "q min"
    unset multiplot
    set output
  }
}

# Figure 9: optimisation time per sample (steady_clock around Controller::step).
set output dir . "/fig9_solve_time.png"
set terminal pngcairo size 900,480 enhanced font "Sans,10"
set title "Optimisation time per sample" . (label eq "" ? "" : " (" . label . ")")
set xlabel "t [s]"
set ylabel "Controller::step [us]"
set logscale y
set yrange [*:*]
set xrange [0:*]
set grid
set key outside right top
colors = "#1f77b4 #d62728 #2ca02c"
present = ""
do for [i = 1:3] {
  if (exists_file(dir . "/" . word(names, i) . ".csv")) { present = present . " " . i }
}
if (present ne "") {
  plot for [w in present] dir . "/" . word(names, w + 0) . ".csv" \
       using 1:12 with points pt 7 ps 0.3 lc rgb word(colors, w + 0) title word(titles, w + 0)
}
set output

# The outputs of the three controllers against the set-points (not a figure of the paper).
set terminal pngcairo size 900,720 enhanced font "Sans,10"
set output dir . "/outputs.png"
unset title
unset logscale y
set yrange [*:*]
set xrange [0:*]
set grid
set key outside right top
if (present ne "") {
  set multiplot layout 2,1 title "Four-tank outputs against the set-points" . (label eq "" ? "" : " (" . label . ")")
  first = dir . "/" . word(names, word(present, 1) + 0) . ".csv"
  unset xlabel
  set ylabel "h_1 [m]"
  plot for [w in present] dir . "/" . word(names, w + 0) . ".csv" \
       using 1:2 with lines lw 2 lc rgb word(colors, w + 0) title word(titles, w + 0), \
       first using 1:8 with lines lw 1 dt 2 lc rgb "black" title "r_1"
  set xlabel "t [s]"
  set ylabel "h_2 [m]"
  plot for [w in present] dir . "/" . word(names, w + 0) . ".csv" \
       using 1:3 with lines lw 2 lc rgb word(colors, w + 0) title word(titles, w + 0), \
       first using 1:9 with lines lw 1 dt 2 lc rgb "black" title "r_2"
  unset multiplot
}
set output
