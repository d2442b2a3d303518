"""The recorder node over DDS, with no other node of the testbed: run inside a private network
namespace by ``tests/test_recording.py`` (``unshare -n``, loopback up).

    python tests/recording_scenario.py SOURCE.mcap OUT_DIR

Starts the recorder node (its own process, namespace ``/ncs``), then, as the relay would: calls
``~/prepare`` with the source recording's episode, publishes every message of the source as raw
CDR on its topic (reliable, keep-all), and calls ``~/close`` with the announced counts. Also: a
``~/prepare`` whose loop names a trace file, a ``~/close`` for an episode not open, and a
``~/close`` announcing more messages than were published (answered after ``close_timeout``).
Prints one line ``SCENARIO <json>`` with what happened.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def _cpu(pid: int) -> float:
    """CPU seconds (user + system) a process has used."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(src: str, out: str) -> int:
    from ncs_bringup.dds import apply_local_env
    apply_local_env()
    import rclpy
    from rclpy.node import Node

    from ncs_bringup.recorder import msg_class
    from ncs_bringup.recording import RECORDED, read_recording
    from ncs_interfaces.srv import CloseRecording, PrepareEpisode
    from ncs_ros.rosnode import recorded_qos
    out_dir = Path(out)
    res: dict = {}
    rec = read_recording(src)
    ep = rec.episode()
    counts_json, announced = rec.close_counts()
    log = open(out_dir / "recorder.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "ncs_bringup.recorder", "--ros-args", "-r", "__ns:=/ncs",
                             "-p", f"out_dir:={out_dir / 'rec'}", "-p", "close_timeout:=2.0"],
                            stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())
    rclpy.init()
    node = Node("scenario", namespace="/ncs")
    try:
        prep = node.create_client(PrepareEpisode, "/ncs/recorder/prepare")
        close = node.create_client(CloseRecording, "/ncs/recorder/close")
        pubs = {t: node.create_publisher(msg_class(typ), t, recorded_qos()) for t, typ in RECORDED.items()}
        heard: list = []
        node.create_subscription(msg_class(RECORDED["/ncs/command"]), "/ncs/command", lambda m: heard.append(m.value),
                                 recorded_qos())
        t_end = time.monotonic() + 120  # the recorder's start (imports, DDS) on a loaded machine
        while time.monotonic() < t_end and not (prep.service_is_ready() and close.service_is_ready()
                                                and all(p.get_subscription_count() for p in pubs.values())):
            rclpy.spin_once(node, timeout_sec=0.1)
        res["ready"] = prep.service_is_ready() and all(p.get_subscription_count() for p in pubs.values())

        def call(client, req, timeout=60.0):
            fut = client.call_async(req)
            rclpy.spin_until_future_complete(node, fut, timeout_sec=timeout)
            if fut.result() is None:
                raise SystemExit(f"no answer from {client.srv_name} within {timeout:g} s "
                                 f"(ready at start: {res.get('ready')})")
            return fut.result()

        def close_rec(req, timeout=60.0):
            """~/close as the relay calls it: again while the answer is pending."""
            t_end = time.monotonic() + timeout
            while True:
                r = call(close, req)
                if not r.pending or time.monotonic() > t_end:
                    return r
                time.sleep(0.01)

        def prepare(episode, loop):
            return call(prep, PrepareEpisode.Request(episode=episode, name=f"ep{episode}", seeds=ep["seeds"],
                                                     block=ep["block"], protocol=ep["protocol"],
                                                     loop_json=json.dumps(loop)))

        # a loop naming a trace file: refused, and nothing is opened
        named = json.loads(json.dumps(ep["loop"]))
        named["network"]["sc"]["delay"] = {"kind": "trace", "path": str(out_dir / "trace.txt")}
        r = prepare(5, named)
        res["refused_trace"] = [r.success, r.message]
        r = close_rec(CloseRecording.Request(episode=9, topics=[], counts=[], counts_json=""))
        res["close_not_open"] = [r.success, r.message]

        # the episode itself, message by message as the nodes would publish it
        r = prepare(1, ep["loop"])
        res["prepared"] = [r.success, r.message]
        order = sorted((n, t, data) for t, msgs in rec.messages.items() for _lt, n, data in msgs)
        t0 = time.monotonic()
        for i, (_n, t, data) in enumerate(order):
            pubs[t].publish(bytes(data))
            if i % 6 == 5:    # paced, as the lock-step is: after a burst of all 603 at once the last
                time.sleep(0.002)  # 26 of 100 Ticks messages were still not delivered 2 s later
        res["published"] = len(order)
        res["publish_s"] = time.monotonic() - t0
        r = close_rec(CloseRecording.Request(episode=1, topics=list(announced), counts=list(announced.values()),
                                             counts_json=json.dumps(counts_json)))
        res["closed"] = [r.success, r.message, r.path]
        closed_path = r.path

        # announcing one message more than was sent: answered when close_timeout has passed
        r = prepare(2, ep["loop"])
        pubs["/ncs/sensor"].publish(bytes(rec.messages["/ncs/sensor"][0][2]) if "/ncs/sensor" in rec.messages
                                    else bytes(next(iter(rec.messages.values()))[0][2]))
        t0, c0 = time.monotonic(), _cpu(proc.pid)
        first = call(close, CloseRecording.Request(episode=2, topics=["/ncs/sensor"], counts=[2], counts_json="{}"))
        res["short_first"] = [first.success, first.pending, first.message]
        r = close_rec(CloseRecording.Request(episode=2, topics=["/ncs/sensor"], counts=[2], counts_json="{}"))
        res["short"] = [r.success, r.message, r.path, time.monotonic() - t0, r.pending]
        res["recorder_cpu_while_waiting"] = _cpu(proc.pid) - c0
        res["files"] = sorted(p.name for p in (out_dir / "rec").iterdir())
        proc.send_signal(signal.SIGTERM)     # the recorder's part is done: only our listener remains
        try:
            res["recorder_exit"] = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            res["recorder_exit"] = "killed"
        # the closed recording re-published on its own clock (ncs replay), heard by a subscriber
        # that has been there from the start (so discovered before the replay's publishers appear)
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.05)
        heard.clear()                    # what it heard of the episode published above
        rp = subprocess.Popen([sys.executable, "-c", "import sys; from ncs_bringup.dds import apply_local_env; "
                               "apply_local_env(); from ncs_bringup.replay import replay; "
                               "print('REPLAYED', replay(sys.argv[1], wait_subscribers=5.0))", closed_path],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        while rp.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.05)
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
        res["replay"] = {"exit": rp.returncode, "out": rp.stdout.read()[-1500:], "commands_heard": len(heard)}

    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        if proc.poll() is None:
            proc.kill()
            res.setdefault("recorder_exit", "killed")
        log.close()
        res["log"] = (out_dir / "recorder.log").read_text()[-2000:]
    print("SCENARIO " + json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
