# The certified tuning search on the four-tank (docs/tuning.md): the spectral radius of each
# controller at every candidate the search tried, in the order tried, and against Np (CSV from
# dmpc-tune --scheme all --trace-csv):
#   gnuplot -e "dir='docs/figures/tuning'" examples/plots/tuning.gp
if (!exists("dir")) dir = 'docs/figures/tuning'
set datafile separator ','
set datafile missing ''
set terminal pngcairo size 1100,440 noenhanced
set output dir.'/search.png'
set multiplot layout 1,2
set grid
set ylabel 'spectral radius'
set yrange [0.94:1.1]
set key top right
set title 'qb-to-1: every candidate, in the order tried (no point: not checked)'
set xlabel 'candidate'
plot dir.'/search_qb_to_1.csv' using 1:7 with points pt 7 ps 0.8 title 'CMPC', \
     '' using 1:8 with points pt 5 ps 0.7 title 'DMPC', \
     '' using 1:9 with points pt 9 ps 0.9 title 'CP-DMPC', \
     0.99 with lines dt 2 lc 'black' title '1 - margin'
set title 'qa-to-1: CP-DMPC against the R scale (Np, Nu, beta, P_N vary)'
set xlabel 'R scale s (R = s R_paper)'
set logscale x
set yrange [0.98:1.6]
plot dir.'/search_qa_to_1.csv' using 5:7 with points pt 9 ps 0.9 title 'CP-DMPC', \
     1 with lines dt 2 lc 'black' title '1'
unset multiplot
