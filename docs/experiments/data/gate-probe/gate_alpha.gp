set terminal png size 1240,480 noenhanced font ',10'
if (!exists('out')) out = 'gate_alpha.png'
set output out
set multiplot layout 1,2
set cbrange [0:1]
set palette defined (0 '#2166ac', 0.5 '#f7f7f7', 1 '#b2182b')
set cblabel 'alpha (1: long-term pathway)'
unset key
set xlabel 'adapted layer'
set lmargin 34
set rmargin 12
set title 'single scene, seed 0: mean alpha per task (row) and layer'
set xrange [-0.5:29.5]
set yrange [9.5:-0.5]
set ytics ('1 put_red_cube_in_basket (0.75)' 0, '2 stack_green_on_red (0.72)' 1, '3 open_drawer (0.82)' 2, '4 close_drawer (0.79)' 3, '5 push_plate_to_front (0.77)' 4, '6 press_button (0.77)' 5, '7 put_blue_cube_on_plate (0.71)' 6, '8 put_red_cube_in_drawer_... (0.70)' 7, '9 press_button_and_put_gr... (0.64)' 8, '10 open_door (0.62)' 9) font ',8'
set xtics 0,7 font ',8'
plot 'gate_alpha_0.dat' matrix with image
set title 'multi-scene, seed 0: mean alpha per task (row) and layer'
set xrange [-0.5:29.5]
set yrange [9.5:-0.5]
set ytics ('1 put_red_cube_in_basket (0.77)' 0, '2 stack_green_on_red (0.76)' 1, '3 open_drawer (0.79)' 2, '4 close_drawer (0.79)' 3, '5 push_plate_to_front (0.73)' 4, '6 press_button (0.73)' 5, '7 put_blue_cube_on_plate (0.71)' 6, '8 put_red_cube_in_drawer_... (0.79)' 7, '9 press_button_and_put_gr... (0.73)' 8, '10 open_door (0.72)' 9) font ',8'
set xtics 0,7 font ',8'
plot 'gate_alpha_1.dat' matrix with image
unset multiplot
