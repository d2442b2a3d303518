# A signal over one sampling period on the plant's fine grid (single-lane protocol:
# /ncs/actuation, /ncs/output).

# stamp: the period's first instant k*Ts
std_msgs/Header header
# tick length h [s]
float64 tick
# one per tick of the period (Ts/h values)
float64[] values
