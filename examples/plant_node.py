"""A single-lane plant node for the testbed, in plain rclpy (docs/ros2.md, "Your own node").

It serves /ncs/plant/reset (rest, then the sample y[0] on /ncs/sensor) and, on every actuation
(/ncs/actuation: the input held in each plant tick of period k), integrates the period, publishes
the output at every tick on /ncs/output and then the sample y[k+1] on /ncs/sensor. The plant is
the project's model object (the paper's P1 = e^{-0.2 s}/(s - 1), exact ZOH on a 1 ms grid), so
its episode scores as the in-process engine's does.

    unshare -n bash -c 'ip link set lo up
      export ROS_DOMAIN_ID=42 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST RMW_IMPLEMENTATION=rmw_fastrtps_cpp
      .venv/bin/python examples/plant_node.py & node=$!
      .venv/bin/ncs launch episode --external plant --horizon 5
      status=$?; kill $node; wait $node; exit $status'
"""
import rclpy
from rclpy.executors import ExternalShutdownException
from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from ncs_interfaces.msg import Sample, Ticks
from ncs_plant import DiscretePlant, PlantSimulator, preset

TS_NS, H = 10_000_000, 0.001          # sampling period 10 ms (in ns), plant tick 1 ms


def stamp(k: int) -> Time:
    """Sampling instant k as a stamp."""
    return Time(sec=k * TS_NS // 10**9, nanosec=k * TS_NS % 10**9)


class MyPlant(Node):
    def __init__(self):
        super().__init__("my_plant", namespace="/ncs")
        self.plant, self.m = DiscretePlant.from_tf(preset("P1"), H), round(TS_NS * 1e-9 / H)
        qos = QoSProfile(depth=64, history=HistoryPolicy.KEEP_ALL)      # reliable, volatile
        self.sensor = self.create_publisher(Sample, "/ncs/sensor", qos)
        self.output = self.create_publisher(Ticks, "/ncs/output", qos)
        self.create_subscription(Ticks, "/ncs/actuation", self.on_actuation, qos)
        self.create_service(Trigger, "/ncs/plant/reset", self.on_reset)

    def publish_sample(self, k: int) -> None:
        y = float(self.sim.sample()[0])
        self.sensor.publish(Sample(header=Header(stamp=stamp(k)), origin=stamp(k), value=y))

    def on_reset(self, _req, resp):
        self.sim = PlantSimulator(self.plant, 1, block=self.m)           # at rest
        self.publish_sample(0)                                           # y[0]
        resp.success = True
        return resp

    def on_actuation(self, a: Ticks) -> None:
        k = (a.header.stamp.sec * 10**9 + a.header.stamp.nanosec) // TS_NS
        self.sim.land(k * self.m, [list(a.values)])                      # the input in each tick
        y = self.sim.advance_block()[0]                                  # the output in each tick
        self.output.publish(Ticks(header=Header(stamp=stamp(k)), tick=H, values=y.tolist()))
        self.publish_sample(k + 1)                                       # y[k+1]


def main() -> None:
    rclpy.init()
    try:
        rclpy.spin(MyPlant())
    except (KeyboardInterrupt, ExternalShutdownException):  # Ctrl-C, or SIGTERM (kill)
        pass
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
