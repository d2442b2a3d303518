"""Integration scenarios for the testbed, in launch_testing's shape, run by tests/test_ros.py.

Each scenario starts the real node processes (inside the private network namespace the test
created), waits until they are ready, runs its active checks, shuts down and reports every exit
code; the result is printed as one JSON line for the test to assert on.

    python -m ncs_bringup.itest episode|fault|tune|wallclock|multihost|qos OUT_DIR
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from ncs_core import TimeGrid
from ncs_engine import LoopSpec, simulate

from .launch import NodeFailed, Session
from .params import node_params, write_params
from .score import score

PID = [2.598099, 1.329863, 0.049072, 1.0, 1.0]
FOPID = [2.522454, 1.470881, 0.182351, 0.989966, 0.766836]


def episode(out: Path) -> dict:
    loop = LoopSpec.paper("P1").replace(grid=TimeGrid(0.01, 0.001, 3.0))
    P = np.array([PID, FOPID, PID, FOPID, PID, FOPID])
    seeds = np.array([1, 2, 3, 4, 2**40, 6])
    pf = write_params(out / "params.yaml", node_params(loop, P, str(out / "rec")))
    res: dict = {}
    with Session(pf, log_dir=out / "logs") as s:
        d = s.driver
        d.set_controller(P)
        r1 = d.run_episode(seeds, loop.to_dict(), P, name="first")
        # a parameter out of range is refused with the reason; the running value stays
        try:
            d.set_controller(np.array([[2.0, 1.0, 0.0, 2.5, 1.0]]))
            res["refused"] = None
        except Exception as exc:
            res["refused"] = str(exc)
        fut = d.params.get_parameters(["lambda"])
        d.spin_until(fut.done, 10, "get_parameters")
        res["lambda_after_refusal"] = list(fut.result().values[0].double_array_value)
        P2 = P.copy()
        P2[:, 0] *= 1.5
        d.set_controller(P2)
        r2 = d.run_episode(seeds, loop.to_dict(), P2, name="second")
        # blocks of periods per message: 7 (the last block short), and as many as the plant allows
        d.set_controller(P)
        blocks = {7: d.run_episode(seeds, loop.to_dict(), P, name="block7", block=7),
                  "auto": d.run_episode(seeds, loop.to_dict(), P, name="block_auto", block="auto")}
        try:
            d.run_episode(seeds, loop.to_dict(), P, name="too_big", block=22)
            res["block_refused"] = None
        except Exception as exc:
            res["block_refused"] = str(exc)
    res["exit_codes"] = s.launcher.exit_codes
    # the log of a node that did not stop cleanly ends with its Python stack (launcher.shutdown)
    res["logs"] = {p.name: p.tail(40) for p in s.launcher.procs if p.popen.returncode != 0}
    # replay: the recording re-published on its own clock, heard by a fresh subscriber
    res["replayed"] = _replay_heard(r1["path"])
    sc1, sc2 = score(r1["path"]), score(r2["path"])
    b = simulate(loop, P, seeds)
    res["J_mcap"], res["J_engine"] = sc1["J"].tolist(), b.J.tolist()
    res["counts_equal"] = bool(np.array_equal(sc1["counts"], b.counts))
    res["J2_mcap"], res["J2_engine"] = sc2["J"].tolist(), simulate(loop, P2, seeds).J.tolist()
    res["topics"] = sc1["topics"]
    res["blocks"] = {}
    for B, r in blocks.items():
        sb = score(r["path"])
        res["blocks"][str(B)] = {"J": sb["J"].tolist(), "counts_equal": bool(np.array_equal(sb["counts"], b.counts)),
                                 "topics": sb["topics"]}
    res["path"] = r1["path"]
    # the recording opens with both independent readers
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(r1["path"], "rb") as f:
        summ = make_reader(f, decoder_factories=[DecoderFactory()]).get_summary()
        res["mcap_counts"] = {summ.channels[c].topic: n for c, n in summ.statistics.channel_message_counts.items()}
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(r1["path"])]) as reader:
        res["rosbags_counts"] = {c.topic: c.msgcount for c in reader.connections}
        first = next(reader.messages(connections=[c for c in reader.connections if c.topic.endswith("/command")]))
        res["rosbags_first_command_len"] = len(reader.deserialize(first[2], first[0].msgtype).data)
    return res


def wallclock(out: Path) -> dict:
    """Wall-clock mode: a 2 s episode paced at real time takes about 2 s and scores the same."""
    loop = LoopSpec.paper("P1").replace(grid=TimeGrid(0.01, 0.001, 2.0))
    P = np.array([PID, FOPID])
    seeds = np.array([5, 6])
    pf = write_params(out / "params.yaml", node_params(loop, P, str(out / "rec"), real_time_factor=1.0))
    with Session(pf, log_dir=out / "logs") as s:
        s.driver.set_controller(P)
        r = s.driver.run_episode(seeds, loop.to_dict(), P, name="rt")
    sc = score(r["path"])
    return {"wall_s": r["wall_s"], "J_mcap": sc["J"].tolist(), "J_engine": simulate(loop, P, seeds).J.tolist(),
            "exit_codes": s.launcher.exit_codes}


def multihost(out: Path) -> dict:
    """The multi-host opt-in between two network namespaces this scenario creates (inside the
    test's private one): plant, netem, recorder and driver on host A, the controller on host B,
    DDS on the veth pair only (UDP, no shared memory). Same J and counts as the engine."""
    from .dds import DdsScope
    from .netns import VethHosts
    loop = LoopSpec.paper("P1").replace(grid=TimeGrid(0.01, 0.001, 2.0))
    P = np.array([PID, FOPID, PID])
    seeds = np.array([11, 12, 13])
    pf = write_params(out / "params.yaml", node_params(loop, P, str(out / "rec")))
    with VethHosts() as hosts:
        a = DdsScope("subnet", hosts.addr_a, (hosts.addr_b,))
        b = DdsScope("subnet", hosts.addr_b, (hosts.addr_a,))
        with Session(pf, log_dir=out / "logs", scope=a, node_scopes={"controller": b},
                     prefix={"controller": hosts.prefix_b}) as s:
            s.driver.set_controller(P)
            r = s.driver.run_episode(seeds, loop.to_dict(), P, name="multihost")
            nets = {p.name: hosts.netns_of(p.popen.pid) for p in s.launcher.procs}
            nets["driver"] = hosts.netns_of(os.getpid())
        sc = score(r["path"])
    b_ = simulate(loop, P, seeds)
    return {"J_mcap": sc["J"].tolist(), "J_engine": b_.J.tolist(),
            "counts_equal": bool(np.array_equal(sc["counts"], b_.counts)), "netns": nets,
            "exit_codes": s.launcher.exit_codes}


def recorded_qos_check(out: Path) -> dict:
    """Every publisher of a recorded topic, and the recorder's subscriptions, keep all samples;
    and what that buys: a subscriber that does not take its messages while 300 are published
    still gets all 300 (with the lock-step keep-last QoS it keeps the newest 64)."""
    import rclpy
    from rclpy.qos import HistoryPolicy
    from std_msgs.msg import Float64MultiArray
    from ncs_controller.node import ControllerNode
    from ncs_core.rosnode import qos, recorded_qos
    from ncs_netem.node import NetemNode
    from ncs_plant.node import PlantNode
    from .dds import apply_local_env
    from .recorder import RECORDED, RecorderNode
    apply_local_env()
    rclpy.init()
    res: dict = {"publishers": {}, "recorder_subscriptions": {}}
    try:
        recorded = {t if t.startswith("/") else "/" + t for t in RECORDED}
        nodes = [PlantNode(), NetemNode(), ControllerNode(), RecorderNode()]
        for n in nodes:
            for pub in n.publishers:
                if pub.topic_name in recorded:
                    res["publishers"][f"{n.get_name()}:{pub.topic_name}"] = pub.qos_profile.history.name
        for sub in nodes[-1].subscriptions:
            if sub.topic_name in recorded:
                res["recorder_subscriptions"][sub.topic_name] = sub.qos_profile.history.name
        for n in nodes:
            n.destroy_node()
        for label, prof in (("recorded_qos", recorded_qos()), ("lock_step_qos", qos())):
            a = rclpy.create_node("lag_pub_" + label)
            b = rclpy.create_node("lag_sub_" + label)
            got = []
            b.create_subscription(Float64MultiArray, "/lag_" + label, lambda m: got.append(m), prof)
            pub = a.create_publisher(Float64MultiArray, "/lag_" + label, prof)
            t0 = time.monotonic()
            while pub.get_subscription_count() < 1 and time.monotonic() - t0 < 10:
                time.sleep(0.05)
            for i in range(300):
                pub.publish(Float64MultiArray(data=[float(i)]))
            time.sleep(1.0)  # the reader's history fills; nobody takes from it yet
            t0 = time.monotonic()
            while time.monotonic() - t0 < 3.0 and len(got) < 300:
                rclpy.spin_once(b, timeout_sec=0.1)
            res[label] = {"received": len(got), "history": prof.history.name}
            a.destroy_node()
            b.destroy_node()
        res["keep_all"] = HistoryPolicy.KEEP_ALL.name
    finally:
        rclpy.try_shutdown()
    return res


def _replay_heard(path: str) -> dict:
    import threading

    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from ncs_core.rosnode import qos
    rclpy.init()
    node = Node("replay_listener")
    got = []
    node.create_subscription(Float64MultiArray, "/ncs/command", lambda m: got.append(m), qos(keep_all=True))
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.05)
    th = threading.Thread(target=spin)
    th.start()
    time.sleep(1.0)  # discovery
    try:
        n = replay_in_process(path)
    finally:
        time.sleep(1.0)
        stop.set()
        th.join()
        node.destroy_node()
        rclpy.try_shutdown()
    return {"published": n, "commands_heard": len(got)}


def replay_in_process(path: str) -> int:
    """Run ``ncs replay`` as its own process (its own rclpy context), as a user would."""
    import subprocess
    from .dds import local_env
    r = subprocess.run([sys.executable, "-m", "ncs_engine.cli", "replay", path, "--rate", "0"],
                       capture_output=True, text=True, env=local_env(int(os.environ.get("ROS_DOMAIN_ID", "0"))),
                       timeout=120)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("re-published")]
    return int(line[0].split()[1]) if line else -r.returncode


def fault(out: Path) -> dict:
    loop = LoopSpec.paper("P1")
    P = np.array([PID] * 4)
    pf = write_params(out / "params.yaml", node_params(loop, P, str(out / "rec")))
    res: dict = {}
    s = Session(pf, log_dir=out / "logs")
    try:
        with s:
            s.driver.set_controller(P)
            victim = s.launcher.proc("controller")
            part = out / "rec" / "killed.mcap.part"

            # Killed on the recording's progress, not on wall time (a slow machine can take longer
            # than any fixed delay to start the episode): once two of the recorder's 128 KiB chunks
            # are on disk, the cut file has a complete chunk to recover.
            def kill_later():
                if victim.popen.poll() is None and s.driver.started and part.exists() \
                        and part.stat().st_size > 2 * 128 * 1024:
                    os.kill(victim.popen.pid, signal.SIGKILL)
                s.launcher.check()
            s.driver.watchdog = kill_later
            s.driver.run_episode(np.arange(4), loop.to_dict(), P, name="killed")
            res["error"] = None
    except NodeFailed as exc:
        res["error"] = {"node": exc.name, "code": exc.code}
    res["exit_codes"] = s.launcher.exit_codes
    res["logs"] = {p.name: p.tail(40) for p in s.launcher.procs if p.popen.returncode not in (0, -9)}
    res["alive_after"] = [p.name for p in s.launcher.procs if p.popen.poll() is None]
    part = out / "rec" / "killed.mcap.part"
    res["part_exists"] = part.exists()
    if part.exists():
        from .replay import recover
        rec, n = recover(part)
        res["recovered_messages"] = n
        from mcap.reader import make_reader
        with open(rec, "rb") as f:
            st = make_reader(f).get_summary().statistics
            res["recovered_summary_messages"] = st.message_count
    return res


def tune_resume(out: Path) -> dict:
    """A tuning run over DDS killed after its first generations, restarted: it resumes from its
    checkpoint and ends where an uninterrupted in-process run with the same seeds ends."""
    import yaml
    from ncs_tuner import TuningProblem, tune
    from .launch import Launcher
    from .solver_state import checkpoint_generation
    loop = LoopSpec.paper("P1").replace(grid=TimeGrid(0.01, 0.001, 2.0))
    bounds = [[1.5, 4.0], [0.5, 2.5], [0.0, 0.2]]  # a region of stable PIDs: real J values are compared
    budget = dict(controller="pid", algorithm="DE/rand/1", generations=4, population=4, repeats=2, seed=0,
                  reeval_seeds=4, bounds=[v for b in bounds for v in b])
    ref = tune(TuningProblem(loop, "pid", bounds=bounds, repeats=2, seed=0), "DE/rand/1", pop_size=4, generations=4,
               seed=0, reeval_seeds=4)
    pf = write_params(out / "params.yaml", node_params(loop, np.array([PID]), str(out / "rec")))
    d = yaml.safe_load(pf.read_text())
    d["/ncs/tuner"] = {"ros__parameters": {"params_file": str(pf), "out_dir": str(out), **budget}}
    write_params(pf, d)
    ck = out / "checkpoint.ckpt"
    res: dict = {}
    nodes = ("plant", "controller", "netem", "recorder", "tuner")
    with Launcher(pf, nodes=nodes, log_dir=out / "logs1") as L:
        tuner = L.proc("tuner")
        t0 = time.monotonic()
        while tuner.popen.poll() is None and time.monotonic() - t0 < 120:
            if ck.exists() and checkpoint_generation(ck) >= 2:
                os.kill(tuner.popen.pid, signal.SIGKILL)
                break
            time.sleep(0.05)
        tuner.popen.wait()
        res["killed_at_generation"] = checkpoint_generation(ck) if ck.exists() else None
        res["first_tuner_log"] = tuner.tail(8)
    res["first_exit_codes"] = L.exit_codes
    with Launcher(pf, nodes=nodes, log_dir=out / "logs2") as L2:
        tuner = L2.proc("tuner")
        t0 = time.monotonic()
        while tuner.popen.poll() is None:
            L2.check(allow_exit=("tuner",))
            if time.monotonic() - t0 > 180:
                raise TimeoutError("the resumed tuning run did not finish in 180 s:\n" + tuner.tail())
            time.sleep(0.1)
    res["second_exit_codes"] = L2.exit_codes
    res["unclean_logs"] = {f"{i}:{p.name}": p.tail(40) for i, launch in ((1, L), (2, L2)) for p in launch.procs
                           if launch.exit_codes.get(p.name) != 0 and not (i == 1 and p.name == "tuner")}
    r = json.loads((out / "result.json").read_text())
    res["x_ros"], res["fun_ros"], res["nfev_ros"] = r["x_search"], r["J_search"], r["nfev"]
    res["x_ref"], res["fun_ref"], res["nfev_ref"] = ref.result.x.tolist(), ref.result.fun, ref.result.nfev
    res["history_gens"] = [h["gen"] for h in r["history"]]
    return res


def main() -> int:
    name, out = sys.argv[1], Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    res = {"episode": episode, "fault": fault, "tune": tune_resume, "wallclock": wallclock,
           "multihost": multihost, "qos": recorded_qos_check}[name](out)
    print("ITEST " + json.dumps(res, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
