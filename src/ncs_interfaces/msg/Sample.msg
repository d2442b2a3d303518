# One sample of a scalar signal (single-lane protocol: /ncs/sensor, /ncs/measurement, /ncs/command).

# stamp: the sampling instant k*Ts this message belongs to (sim time)
std_msgs/Header header
# when the value was sampled at its source: what a TSO buffer orders by
# (== header.stamp for a fresh sample; in `measurement` the stamp of the held sample;
# sec = -1 when nothing has arrived yet, value 0)
builtin_interfaces/Time origin
# the signal's value (y, or u; 0 when nothing has arrived yet)
float64 value
