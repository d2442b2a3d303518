"""Two-process ping-pong of ncs_interfaces/msg/Sample with rclpy (the counterpart of rcl_pingpong.c).

    python py_pingpong.py ping|pong N MODE [depth]

MODE:
  single   SingleThreadedExecutor, messages deserialised/serialised by rclpy
  events   rclpy.experimental.EventsExecutor, same
  rawsingle / rawevents   the same executors, raw=True subscription: the callback gets the CDR bytes
                          and publishes them back as they are (no Python (de)serialisation)
  <mode>lean  any of the above with event_callbacks=...(use_default_callbacks=False) on both the
           publisher and the subscription (no default QoS-event handlers; the project's lean_events)
  loop     no executor: one rclpy WaitSet (rclpy's own C binding, _rclpy.WaitSet) waited on in a
           plain Python loop, take_message + publish (deserialised messages)
  rawloop  the same with raw bytes

Same protocol as the C program: 200 warm-up + N messages; prints "CPU <ms/message>" (process CPU
time, all threads, over the N measured messages) and, for ping, "RTT <mean> <median> <p90>" [ms].
QoS: reliable, volatile, keep-last depth (default 10) on both publisher and subscription.
"""
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ncs_interfaces.msg import Sample

role, n, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
depth = int(sys.argv[4]) if len(sys.argv) > 4 else 10
ping = role == "ping"
WARM = 200
TOTAL = WARM + n
lean = mode.endswith("lean")  # e.g. "singlelean": no default QoS-event handlers (as the project's lean_events)
mode = mode.removesuffix("lean")
raw = mode.startswith("raw")

rclpy.init()
node = Node("py_" + role)
q = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
               durability=DurabilityPolicy.VOLATILE)
if lean:
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    pkw = {"event_callbacks": PublisherEventCallbacks(use_default_callbacks=False)}
    skw = {"event_callbacks": SubscriptionEventCallbacks(use_default_callbacks=False)}
else:
    pkw = skw = {}
pub = node.create_publisher(Sample, "/rtt/ping" if ping else "/rtt/pong", q, **pkw)
rt = []
st = {"i": 0, "t0": 0.0, "c0": 0.0, "done": False}


def report():
    cpu = (time.process_time() - st["c0"]) / n * 1e3
    if ping:
        rt.sort()
        print(f"RTT {(st['tend'] - st['tstart']) / n * 1e3:.5f} {rt[n // 2] * 1e3:.5f} {rt[int(n * 0.9)] * 1e3:.5f}")
    print(f"CPU {cpu:.5f}", flush=True)
    st["done"] = True


def on_msg(m):
    i = st["i"]
    if i == WARM:
        st["c0"] = time.process_time()
    if ping:
        t1 = time.perf_counter()
        if i >= WARM:
            rt.append(t1 - st["t0"])
        i += 1
        st["i"] = i
        if i == WARM:
            st["tstart"] = t1
        if i == TOTAL:
            st["tend"] = t1
            report()
            return
        st["t0"] = t1
        pub.publish(m)
    else:
        pub.publish(m)
        i += 1
        st["i"] = i
        if i == TOTAL:
            report()


topic_in = "/rtt/pong" if ping else "/rtt/ping"
use_executor = mode in ("single", "events", "rawsingle", "rawevents")
if use_executor:
    sub = node.create_subscription(Sample, topic_in, on_msg, q, raw=raw, **skw)
else:
    sub = node.create_subscription(Sample, topic_in, lambda m: None, q, raw=raw, **skw)

if mode in ("single", "rawsingle"):
    ex = rclpy.executors.SingleThreadedExecutor()
elif mode in ("events", "rawevents"):
    from rclpy.experimental import EventsExecutor
    ex = EventsExecutor()
else:
    ex = rclpy.executors.SingleThreadedExecutor()  # only for discovery below
ex.add_node(node)

if ping:
    while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
        ex.spin_once(timeout_sec=0.02)
    time.sleep(1.0)
    st["t0"] = time.perf_counter()
    pub.publish(Sample())

if use_executor:
    t_idle = time.monotonic()
    while not st["done"]:
        before = st["i"]
        ex.spin_once(timeout_sec=1.0)
        if st["i"] != before:
            t_idle = time.monotonic()
        elif st["i"] > 0 and time.monotonic() - t_idle > 5:
            sys.exit("timeout")
else:
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
    h = sub.handle
    with h:
        while not st["done"]:
            ws.clear_entities()
            ws.add_subscription(h)
            ws.wait(5_000_000_000)
            if not ws.get_ready_entities("subscription"):
                if st["i"] > 0:
                    sys.exit("timeout")
                continue
            r = h.take_message(Sample, raw)
            if r is None:
                continue
            on_msg(r[0])
if not ping:  # linger until ping has gone, so the last reply is surely delivered (max 10 s)
    t_end = time.monotonic() + 10
    while pub.get_subscription_count() > 0 and time.monotonic() < t_end:
        time.sleep(0.02)
node.destroy_node()
rclpy.shutdown()
