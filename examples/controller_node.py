"""A single-lane PID controller node for the testbed, in plain rclpy (docs/ros2.md, "Your own node").

It answers every measurement on /ncs/measurement with exactly one command on /ncs/command, stamped
with the instant it answers. The controller itself is the project's model object (a PID
discretised by zero-order hold), so its episode scores as the in-process engine's does.

    unshare -n bash -c 'ip link set lo up
      export ROS_DOMAIN_ID=42 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST RMW_IMPLEMENTATION=rmw_fastrtps_cpp
      .venv/bin/python examples/controller_node.py --kp 2.598 --ki 1.33 --kd 0.049 & node=$!
      .venv/bin/ncs launch episode --external controller --params 2.598 1.33 0.049 --horizon 5
      status=$?; kill $node; wait $node; exit $status'
"""
import argparse

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile

from ncs_controller import FOPID
from ncs_interfaces.msg import Sample


class MyController(Node):
    def __init__(self, kp: float, ki: float, kd: float, Ts: float = 0.01, setpoint: float = 1.0):
        super().__init__("my_controller", namespace="/ncs")
        self.pid = FOPID.pid(kp, ki, kd).discretise(Ts).simulator(1)  # one lane
        self.setpoint = setpoint
        qos = QoSProfile(depth=64, history=HistoryPolicy.KEEP_ALL)     # reliable, volatile
        self.pub = self.create_publisher(Sample, "/ncs/command", qos)
        self.create_subscription(Sample, "/ncs/measurement", self.on_measurement, qos)

    def on_measurement(self, m: Sample) -> None:
        u = self.pid.step([self.setpoint - m.value])[0]
        cmd = Sample(value=float(u))
        cmd.header.stamp = m.header.stamp  # the instant this command answers
        cmd.origin = m.header.stamp
        self.pub.publish(cmd)


def main() -> None:
    ap = argparse.ArgumentParser()
    for g in ("kp", "ki", "kd"):
        ap.add_argument(f"--{g}", type=float, required=True)
    a, ros_args = ap.parse_known_args()
    rclpy.init(args=ros_args)
    try:
        rclpy.spin(MyController(a.kp, a.ki, a.kd))
    except (KeyboardInterrupt, ExternalShutdownException):  # Ctrl-C, or SIGTERM (kill)
        pass
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
