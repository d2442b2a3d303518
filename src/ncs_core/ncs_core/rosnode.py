"""Shared plumbing of the testbed's rclpy nodes (imported only by node modules).

A node of the testbed is a thin shell: it declares its parameters, builds the model objects of
its package when an episode starts, and moves messages. This module holds what they share: QoS,
topic names, the readiness handshake (a node acknowledges an episode only once every one of its
publishers is matched to the subscribers it needs), and a ``main`` wrapper with clean shutdown.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Callable

from . import wire

TOPICS = ("sensor", "sc_delivered", "command", "ca_delivered", "plant_ticks")
CONTROL = ("episode", "ack", "go", "done", "recorded")
DATA_DEPTH = 64


def traced(fn):
    """With ``NCS_TRACE=<folder>`` in the environment, log every call's wall-clock entry and exit
    (CLOCK_MONOTONIC ns, comparable across processes) to ``<folder>/<pid>.trace``; otherwise
    return ``fn`` unchanged. For finding where a period's latency goes."""
    folder = os.environ.get("NCS_TRACE")
    if not folder:
        return fn
    import atexit
    import functools
    import time
    log: list = []

    @functools.wraps(fn)
    def wrapper(*a, **k):
        t0 = time.monotonic_ns()
        try:
            return fn(*a, **k)
        finally:
            log.append((fn.__qualname__, t0, time.monotonic_ns()))

    def dump():
        Path(folder).mkdir(parents=True, exist_ok=True)
        with open(Path(folder) / f"{os.getpid()}_{fn.__qualname__}.trace", "w") as f:
            f.writelines(f"{n} {a} {b}\n" for n, a, b in log)
    atexit.register(dump)
    return wrapper


def qos(keep_all: bool = False):
    """Reliable, volatile; keep the last DATA_DEPTH (lock-step traffic never has more in flight),
    or keep all (replay, and whoever listens to a replay at full speed)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, DurabilityPolicy
    return QoSProfile(depth=DATA_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
                      durability=DurabilityPolicy.VOLATILE)


def lean_events(kind: str):
    """Event callbacks for a lock-step publisher (``kind="pub"``) or subscription (``"sub"``)
    without rclpy's default handlers (incompatible QoS / type warnings).

    Each default handler is one more entity that the Python executor rebuilds its wait set from
    on every wake-up, and the lock-step nodes wake several times per sampling period; the
    testbed's topics have fixed, compatible QoS (reliable, volatile), so the warnings cannot fire
    between its own nodes.
    """
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    cls = PublisherEventCallbacks if kind == "pub" else SubscriptionEventCallbacks
    return cls(use_default_callbacks=False)


def recorded_qos():
    """QoS of every recorded topic's publishers and of the recorder's subscriptions: reliable and
    keep-all, so a sample stays with its writer until the recorder has acknowledged it.

    The recorder is not part of the lock-step (nobody waits for it), so on a loaded machine it can
    fall more than ``DATA_DEPTH`` samples behind; with keep-last the writers then dropped samples
    it had not yet acknowledged, the recorder never saw every announced message and the episode
    never closed (the intermittent stall, docs/ros2.md). History does not affect
    QoS compatibility: the lock-step subscribers keep their keep-last depth.
    """
    return qos(keep_all=True)


class Handshake:
    """Acknowledge an episode once the node's publishers have their subscribers.

    ``needs`` maps a publisher to the number of subscriptions it must see. Polled on a wall-clock
    (steady) timer, since simulated time does not run between episodes; the timer runs only while
    an acknowledgement is pending (a 100 Hz timer left running costs every node an executor cycle
    every 10 ms of the episode).
    """

    def __init__(self, node, needs: dict, ack_pub):
        from rclpy.clock import Clock, ClockType
        self.node, self.needs, self.ack_pub = node, needs, ack_pub
        self.pending: dict | None = None
        self.current = None
        self.timer = node.create_timer(0.01, self._poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.timer.cancel()

    def request(self, episode: dict) -> None:
        self.pending = episode
        self.current = episode["episode"]
        self.timer.reset()
        self._poll()

    def repeated(self, episode: dict) -> bool:
        """A repeat of the episode already set up: acknowledge it again, change nothing."""
        if episode["episode"] != self.current:
            return False
        self.pending = episode
        self.timer.reset()
        self._poll()
        return True

    def _poll(self) -> None:
        if self.pending is None:
            return
        # the ack itself must reach the driver too: wait for its subscription as well
        if self.ack_pub.get_subscription_count() >= 1 and \
                all(pub.get_subscription_count() >= n for pub, n in self.needs.items()):
            self.ack_pub.publish(wire.control({"node": self.node.get_name(), "episode": self.pending["episode"]}))
            self.pending = None
            self.timer.cancel()


def make_executor(events: bool = False, name: str = ""):
    """The single-threaded executor; ``NCS_EXECUTOR=events`` (every node) or
    ``NCS_EVENTS_NODES=plant,netem`` (the named ones) tries rclpy's experimental EventsExecutor,
    which in rclpy 7.1 here neither ran steady-clock timers nor answered parameter services (the
    handshake then never acknowledges), so it is not the default."""
    if events or os.environ.get("NCS_EXECUTOR") == "events" or \
            (name and name in os.environ.get("NCS_EVENTS_NODES", "").split(",")):
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:
            pass
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


#: Set by SIGTERM. The handler also raises KeyboardInterrupt to leave a blocking wait at once,
#: but an exception raised while a ``__del__`` runs (rclpy's ``Future.__del__`` during garbage
#: collection, seen in a recorder) is printed and dropped by Python, so the spin loop checks this
#: flag too and stops at its next wake-up (at most 0.2 s later).
_STOP = threading.Event()


def _interrupt(*_a) -> None:
    _STOP.set()
    raise KeyboardInterrupt  # leaves the spin loop through the clean-stop path


def _spin(node, executor) -> None:
    """``rclpy.spin`` that also ends when SIGTERM has set :data:`_STOP`."""
    executor.add_node(node)
    try:
        while executor.context.ok() and not _STOP.is_set():
            executor.spin_once(timeout_sec=0.2)
    finally:
        executor.remove_node(node)


def spin_main(make_node: Callable, args=None, events: bool = False) -> int:
    """Init rclpy, spin the node until shutdown or SIGTERM/SIGINT, exit 0 on a clean stop."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = make_node()
        signal.signal(signal.SIGTERM, _interrupt)
        import faulthandler  # SIGUSR1: every thread's Python stack to stderr (the launcher asks
        faulthandler.register(signal.SIGUSR1, all_threads=True)  # a node that does not stop)
        from rclpy.clock import Clock, ClockType
        # wake the executor now and then so that Python-level signal handlers get to run
        node.create_timer(0.1, lambda: None, clock=Clock(clock_type=ClockType.STEADY_TIME))
        executor = make_executor(events, node.get_name())
        prof_dir = os.environ.get("NCS_PROFILE")  # a folder: each node writes <name>.prof (cProfile)
        if prof_dir:
            import cProfile
            prof = cProfile.Profile()
            try:
                prof.runcall(_spin, node, executor)
            finally:
                Path(prof_dir).mkdir(parents=True, exist_ok=True)
                prof.dump_stats(str(Path(prof_dir) / f"{node.get_name()}.prof"))
        else:
            _spin(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # a node that fails says why, on stderr, and exits non-zero
        print(f"{getattr(node, 'get_name', lambda: 'node')()}: {type(exc).__name__}: {exc}", file=sys.stderr,
              flush=True)
        code = 1
    finally:
        try:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
        except (Exception, KeyboardInterrupt) as exc:  # a stop that interrupted rclpy mid-call
            print(f"shutdown: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
    return code


def episode_of(msg) -> dict:
    d = json.loads(msg.data)
    if "episode" not in d or "seeds" not in d:
        raise ValueError(f"episode message: expected keys episode, seeds; got {sorted(d)}")
    return d
