# The paper's tuning setting as ROS 2 parameters (Pan, Das & Gupta, sec. 4.4):
# P1 = e^{-0.2s}/(s-1), uniform 0-0.1 s delay and 10 % loss on both paths, TSO buffers,
# Ts = 0.01 s, T = 40 s; the controller is Table 2's DE/rand/1 PID for every lane.
# Used by: ncs launch episode --params-file ros2_ws/config/paper.yaml
/ncs/plant:
  ros__parameters:
    plant: P1
    Ts: 0.01
    h: 0.001
    horizon: 40.0
    disturbance_size: 0.0
    disturbance_start: 0.0
    divergence_bound: 1000.0
/ncs/controller:
  ros__parameters:
    kp: [2.598099]
    ki: [1.329863]
    kd: [0.049072]
    lambda: [1.0]
    mu: [1.0]
    oustaloup_N: 2
    band: [0.01, 100.0]
    fractional: split
    method: zoh
    Ts: 0.01
    setpoint: 1.0
/ncs/netem:
  ros__parameters:
    delay_sc: "uniform:0:0.1"
    delay_ca: "uniform:0:0.1"
    drop_sc: 0.1
    drop_ca: 0.1
    tso_sc: true
    tso_ca: true
    arrival: exclusive
    Ts: 0.01
    h: 0.001
    horizon: 40.0
