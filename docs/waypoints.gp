# The flown path of a waypoint flight: gnuplot -e "trajectory='DIR/truth/trajectory.csv'; waypoints='WAYPOINTS.csv'; out='docs/waypoints.png'" docs/waypoints.gp
set terminal pngcairo size 900,800 font ',11'
set output out
set datafile separator ','
set size ratio -1
set grid
set key top right box opaque
set xlabel 'x (m)'
set ylabel 'y (m)'
set title 'Three waypoints over DDS on the lab topics (zerog-platform-sim truth, 0.1 s samples)'
plot trajectory every ::1 using 2:3 with lines lw 2 lc rgb 'navy' title 'flown path', \
     trajectory every 50::1 using 2:3:(0.08*cos($6)):(0.08*sin($6)) with vectors head size 0.03,20 lc rgb 'navy' notitle, \
     waypoints every ::1 using 1:2 with points pt 7 ps 2 lc rgb 'red' title 'waypoints', \
     waypoints every ::1 using 1:2:(0.15*cos($3)):(0.15*sin($3)) with vectors head size 0.05,20 lw 2 lc rgb 'red' notitle, \
     waypoints every ::1 using 1:2:(sprintf('  %d', $0+1)) with labels left offset 1,0 notitle, \
     '+' using (0):(0) every ::0::0 with points pt 2 ps 2 lc rgb 'black' title 'start'
