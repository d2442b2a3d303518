# Many lanes x a block of rows (the project's own nodes, tuning: /ncs/lanes/*).

# stamp: the first row's time
std_msgs/Header header
# index of the first row (sampling instant, or plant tick)
uint64 first
# seconds between rows (Ts or h)
float64 row_period
# number of rows in this block
uint32 rows
# number of lanes (independent episodes) per row
uint32 lanes
# rows x lanes, row-major
float64[] data
# empty, or rows x lanes: sampling index each value came from (-1: none yet)
int64[] origin
