"""The distributed ROS 2 testbed, end to end, in launch_testing's shape.

Every scenario runs the real node processes inside a private network namespace that the test
creates (``unshare -n``, then ``ip link set lo up``): DDS traffic cannot leave it. The scenario
(``ncs_bringup.itest``) starts the nodes, waits until they are ready, runs its active checks,
shuts down and reports every exit code; this file asserts on its report.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ncs_core.errors import NCSConfigError, NCSValueError

pytestmark = pytest.mark.ros


def _netns_ok() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    r = subprocess.run(["unshare", "-n", "bash", "-c", "ip link set lo up"], capture_output=True)
    return r.returncode == 0


NETNS = _netns_ok()
needs_netns = pytest.mark.skipif(not NETNS, reason="needs 'unshare -n' (root) for a private network namespace")


def run_scenario(name: str, out: Path, timeout: float = 240, attempts: int = 2) -> dict:
    """Run a scenario in a fresh namespace; a second attempt (fresh namespace and folder) is made
    if the first does not complete: a safety net kept from before the recorder's stall was found
    (docs/ros2.md). Its assertions are never retried."""
    errors = []
    for i in range(attempts):
        d = out / f"attempt{i}"
        cmd = f"ip link set lo up && exec {sys.executable} -m ncs_bringup.itest {name} {d}"
        try:
            r = subprocess.run(["unshare", "-n", "bash", "-c", cmd], capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            errors.append(f"attempt {i}: timed out after {timeout:.0f} s")
            continue
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("ITEST ")]
        if r.returncode == 0 and lines:
            return json.loads(lines[-1][6:])
        errors.append(f"attempt {i} ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    raise AssertionError(f"scenario {name} failed:\n" + "\n".join(errors))


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    if not NETNS:
        pytest.skip("needs a private network namespace")
    return run_scenario("episode", tmp_path_factory.mktemp("ros_episode"))


@needs_netns
def test_mcap_scored_J_equals_engine_and_counts_match(episode):
    a, b = np.array(episode["J_mcap"]), np.array(episode["J_engine"])
    assert np.all(np.abs(a - b) <= 1e-9 * np.abs(b))
    assert episode["counts_equal"]
    a2, b2 = np.array(episode["J2_mcap"]), np.array(episode["J2_engine"])
    assert np.all(np.abs(a2 - b2) <= 1e-9 * np.abs(b2))


@needs_netns
@pytest.mark.parametrize("block, n_blocks", [("7", 43), ("auto", 15)], ids=["block7-last-short", "block-auto-21"])
def test_blocks_of_periods_give_the_same_J_counts_and_fewer_messages(episode, block, n_blocks):
    """Several sampling periods per message (P1: dead time 200 ticks, so up to 21 periods of 10
    ticks): the same J as the engine (relative 1e-9) and the same packet counts; each data topic
    holds one message per block (300 samples: 43 blocks of 7, the last of 6; 15 of 21)."""
    r = episode["blocks"][block]
    a, b = np.array(r["J"]), np.array(episode["J_engine"])
    assert np.all(np.abs(a - b) <= 1e-9 * np.abs(b))
    assert r["counts_equal"]
    t = r["topics"]
    assert [t["sensor"], t["command"], t["sc_delivered"], t["ca_delivered"]] == [n_blocks] * 4
    assert t["clock"] == n_blocks + 1
    assert t["plant_ticks"] == n_blocks + 2  # + the periods before the first commands landed, + the final sample
    assert "block" in episode["block_refused"] and "[1, 21]" in episode["block_refused"]


@needs_netns
def test_parameter_service_changes_output_and_refuses_out_of_range(episode):
    assert not np.allclose(episode["J_mcap"], episode["J2_mcap"])  # Kp x 1.5 changed every lane
    assert "lambda" in episode["refused"] and "expected values in [0, 2]" in episode["refused"]
    assert episode["lambda_after_refusal"] == [1.0, 0.989966] * 3  # running value unchanged


@needs_netns
def test_recording_opens_with_both_readers_and_holds_every_topic(episode):
    want = {"/clock": 301, "/ncs/sensor": 300, "/ncs/sc_delivered": 300, "/ncs/command": 300,
            "/ncs/ca_delivered": 300, "/ncs/plant_ticks": 301, "/ncs/done": 2, "/ncs/episode": 1}
    assert episode["mcap_counts"] == want
    assert {k: v for k, v in episode["rosbags_counts"].items()} == want
    assert episode["rosbags_first_command_len"] == 2 + 6  # header + one value per lane


@needs_netns
def test_replay_republishes_the_recording(episode):
    r = episode["replayed"]
    assert r["published"] == 301 + 300 * 4 + 301 + 2 + 1  # clock, 4 topics, plant_ticks, done, episode
    assert r["commands_heard"] == 300


@needs_netns
def test_every_node_exits_cleanly(episode):
    assert episode["exit_codes"] == {"plant": 0, "controller": 0, "netem": 0, "recorder": 0}, episode["logs"]


@needs_netns
def test_killed_controller_is_reported_rest_stopped_recording_recovered(tmp_path):
    r = run_scenario("fault", tmp_path)
    assert r["error"] == {"node": "controller", "code": -9}
    assert r["alive_after"] == []
    assert all(r["exit_codes"][n] == 0 for n in ("plant", "netem", "recorder")), (r["exit_codes"], r["logs"])
    assert r["part_exists"] and r["recovered_messages"] > 100
    assert r["recovered_summary_messages"] == r["recovered_messages"]


@needs_netns
def test_tuning_over_dds_killed_and_restarted_resumes_identically(tmp_path):
    r = run_scenario("tune", tmp_path)
    report = json.dumps(r, indent=1, default=str)  # shown with any failure below
    assert r["killed_at_generation"] is not None and r["killed_at_generation"] >= 2, report
    assert r["first_exit_codes"]["tuner"] == -9, report
    assert all(c == 0 for c in r["second_exit_codes"].values()), report
    assert r["history_gens"] == [0, 1, 2, 3, 4], report
    assert r["x_ros"] == r["x_ref"] and r["nfev_ros"] == r["nfev_ref"], report
    assert r["fun_ros"] == pytest.approx(r["fun_ref"], rel=1e-9), report


@needs_netns
def test_wall_clock_mode_paces_real_time_and_scores_the_same(tmp_path):
    r = run_scenario("wallclock", tmp_path)
    # paced: never faster than real time (unpaced, this episode takes well under 1 s); the upper
    # bound only catches a pacing that runs away, and is generous for a loaded machine
    assert 1.9 <= r["wall_s"] <= 20.0
    a, b = np.array(r["J_mcap"]), np.array(r["J_engine"])
    assert np.all(np.abs(a - b) <= 1e-9 * np.abs(b))
    assert all(c == 0 for c in r["exit_codes"].values())


@needs_netns
def test_multi_host_opt_in_between_two_namespaces_the_test_creates(tmp_path):
    """The controller on "host B" (a child network namespace joined by a veth pair, inside the
    test's private namespace), the rest on host A; DDS on the pair only (UDP, no shared memory).
    The episode scores as the engine does, and the controller really ran on the other side."""
    r = run_scenario("multihost", tmp_path)
    a, b = np.array(r["J_mcap"]), np.array(r["J_engine"])
    assert np.all(np.abs(a - b) <= 1e-9 * np.abs(b)) and r["counts_equal"]
    nets = r["netns"]
    assert nets["controller"] != nets["plant"]
    assert nets["plant"] == nets["netem"] == nets["recorder"] == nets["driver"]
    assert all(c == 0 for c in r["exit_codes"].values()), r["exit_codes"]


@needs_netns
def test_recorded_topics_keep_every_sample_for_a_lagging_recorder(tmp_path):
    """The fix of the intermittent stall (docs/ros2.md): every publisher of a recorded topic and
    the recorder's subscriptions are keep-all; a subscriber that takes nothing while 300 samples
    are published then gets all 300 (the lock-step keep-last QoS would keep the newest 64)."""
    r = run_scenario("qos", tmp_path, timeout=120)
    pubs = r["publishers"]
    assert {"plant:/clock", "plant:/sensor", "plant:/plant_ticks", "netem:/sc_delivered", "netem:/ca_delivered",
            "controller:/command"} <= set(pubs)
    assert set(pubs.values()) == {"KEEP_ALL"}, pubs
    subs = {t: h for t, h in r["recorder_subscriptions"].items() if t != "/episode"}  # + its control sub
    assert len(subs) >= 6 and set(subs.values()) == {"KEEP_ALL"}, subs
    assert r["recorded_qos"]["received"] == 300
    assert r["lock_step_qos"]["received"] < 300  # what the recorder used to lose


def test_default_dds_scope_is_this_machine_and_subnet_is_explicit(tmp_path, monkeypatch):
    from ncs_bringup.dds import DdsScope, local_env
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    env = local_env(7, base={})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("ros2_ws/dds/fastdds_localhost.xml")
    assert "ROS_STATIC_PEERS" not in env
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    sub = DdsScope("subnet", "10.1.2.3", ("10.1.2.4",))
    env = local_env(7, base={"ROS_STATIC_PEERS": "192.0.2.1"}, scope=sub)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET" and env["ROS_STATIC_PEERS"] == "10.1.2.4"
    xml = open(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).read()
    assert "<address>10.1.2.3</address>" in xml and "SHM" not in xml
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in xml


@pytest.mark.parametrize("kw,match", [
    ({"kind": "wan"}, "'localhost' or 'subnet'"),
    ({"kind": "subnet"}, "IPv4"),
    ({"kind": "subnet", "interface": "127.0.0.1"}, "not loopback"),
    ({"kind": "subnet", "interface": "10.0.0.1", "peers": ("host.example",)}, "dds peer"),
    ({"kind": "localhost", "interface": "10.0.0.1"}, "need 'subnet'"),
], ids=["unknown-kind", "no-interface", "loopback-interface", "bad-peer", "localhost-with-interface"])
def test_bad_dds_scope(kw, match):
    from ncs_bringup.dds import DdsScope
    with pytest.raises(NCSValueError, match=match):
        DdsScope(**kw)


# ---- bad input, no DDS needed ----------------------------------------------------------------

def test_params_file_errors(tmp_path):
    from ncs_bringup.params import loop_from_params
    f = tmp_path / "p.yaml"
    f.write_text("/ncs/plant:\n  ros__parameters:\n    plant: P1\n    gain: 3\n")
    with pytest.raises(NCSConfigError, match="gain"):
        loop_from_params(f)
    f.write_text("/ncs/camera:\n  ros__parameters: {}\n")
    with pytest.raises(NCSConfigError, match="camera"):
        loop_from_params(f)
    f.write_text("/ncs/plant: [unclosed\n")
    with pytest.raises(NCSConfigError, match="valid YAML"):
        loop_from_params(f)


@pytest.mark.parametrize("plant, block, match", [
    ("P1", 22, r"in \[1, 21\]"), ("P1", 0, r"in \[1, 21\]"), ("P1", 2.5, "whole number"), ("P1", True, "whole number"),
    ("lag_dominated", 2, r"in \[1, 1\]"),
], ids=["P1-beyond-dead-time", "zero", "fraction", "bool", "no-dead-time"])
def test_block_beyond_the_plants_lookahead_is_refused(plant, block, match):
    from ncs_bringup.driver import episode_block
    from ncs_engine import LoopSpec
    with pytest.raises(NCSValueError, match=match):
        episode_block(LoopSpec.paper(plant).to_dict(), block)


@pytest.mark.parametrize("plant, want", [("P1", 21), ("P2", 94), ("lag_dominated", 1)], ids=["P1", "P2", "lag"])
def test_auto_block_is_the_plants_lookahead(plant, want):
    from ncs_bringup.driver import episode_block
    from ncs_engine import LoopSpec
    assert episode_block(LoopSpec.paper(plant).to_dict(), "auto") == (want, 4000, 10)


@pytest.mark.parametrize("argv, block", [([], 0), (["--block", "5"], 5), (["--block", "auto"], 0)],
                         ids=["default-auto", "five", "auto"])
def test_launch_tune_writes_tuner_parameters_the_params_file_accepts(tmp_path, argv, block):
    """What ``ncs launch tune`` gives the tuner node is what the parameter file's check accepts."""
    import argparse
    from ncs_bringup.cli import register, tuner_params
    from ncs_bringup.params import KEYS
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="cmd"))
    a = ap.parse_args(["launch", "tune", *argv])
    d = tuner_params(a, tmp_path / "p.yaml", tmp_path)
    assert set(d) <= KEYS["tuner"] and d["block"] == block
    if not argv:                             # wall-clock pacing: one period per message by default
        a.real_time_factor = 1.0
        assert tuner_params(a, tmp_path / "p.yaml", tmp_path)["block"] == 1
    a.block = "many"
    with pytest.raises(SystemExit, match="expected 'auto' or a whole number"):
        tuner_params(a, tmp_path / "p.yaml", tmp_path)


def test_repo_params_file_is_the_paper_loop():
    from ncs_bringup.params import loop_from_params
    from ncs_engine import LoopSpec
    loop, P = loop_from_params(Path(__file__).resolve().parents[1] / "ros2_ws" / "config" / "paper.yaml")
    assert loop.network == LoopSpec.paper("P1").network and loop.plant.name == "P1"
    assert P.shape == (1, 5)


def test_score_refuses_non_mcap_and_truncated(tmp_path):
    from ncs_bringup.score import score
    f = tmp_path / "x.mcap"
    f.write_bytes(b"hello")
    with pytest.raises(NCSValueError, match="an MCAP file"):
        score(f)
    with pytest.raises(NCSValueError, match="existing"):
        score(tmp_path / "missing.mcap")


@needs_netns
def test_truncated_recording_is_refused_then_recovered(episode, tmp_path):
    from ncs_bringup.replay import recover
    from ncs_bringup.score import score
    data = Path(episode["path"]).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(NCSValueError):
        score(cut)
    rec, n = recover(cut)
    assert 0 < n < 2000 and rec.exists()


@pytest.mark.parametrize("shape,labels", [((5,), ("lanes",)), ((3, 10), ("lanes", "ticks")),
                                          ((4, 0), ("field", "n")), ((1,), ("abc",))],
                         ids=["sensor", "plant_ticks", "empty", "odd-label"])
def test_cdr_decoder_reads_what_rclpy_serializes(shape, labels):
    """``wire.decode_cdr`` (what scoring reads recordings with) gives the index, time and payload
    that rclpy's own deserialization gives, bit for bit; a big-endian copy built by hand too."""
    import struct
    from rclpy.serialization import serialize_message
    from ncs_core import wire
    p = np.random.default_rng(0).normal(size=shape)
    msg = wire.encode(7, 0.07, p, labels)
    k, t, q = wire.decode_cdr(serialize_message(msg))
    assert (k, t) == (7, 0.07) and q.shape == shape and np.array_equal(q, p)
    # big-endian CDR of the same message, written field by field from the CDR rules
    out = bytearray(b"\x00\x00\x00\x00")
    def align(n):
        out.extend(b"\x00" * (-(len(out) - 4) % n))
    out += struct.pack(">I", len(msg.layout.dim))
    for d in msg.layout.dim:
        align(4)
        out += struct.pack(">I", len(d.label) + 1) + d.label.encode() + b"\x00"
        align(4)
        out += struct.pack(">II", d.size, d.stride)
    align(4)
    out += struct.pack(">II", 0, len(msg.data))
    align(8)
    out += struct.pack(f">{len(msg.data)}d", *msg.data)
    k2, t2, q2 = wire.decode_cdr(bytes(out))
    assert (k2, t2) == (7, 0.07) and np.array_equal(q2, p)
    with pytest.raises(ValueError, match="expected a CDR encapsulation header"):
        wire.decode_cdr(b"\x01\x00" + bytes(out[2:]))


class _FakeExecutor:
    """Enough of an rclpy executor for the spin loop: counts wake-ups, never shuts down."""

    class _Ctx:
        def ok(self) -> bool:
            return True

    def __init__(self, stop_after: int, stop):
        self.context, self.woken, self.nodes = self._Ctx(), 0, []
        self.stop_after, self.stop = stop_after, stop

    def add_node(self, node):
        self.nodes.append(node)

    def remove_node(self, node):
        self.nodes.remove(node)

    def spin_once(self, timeout_sec=None):
        self.woken += 1
        if self.woken == self.stop_after:
            self.stop.set()  # what SIGTERM's handler does when its KeyboardInterrupt is swallowed


def test_spin_loop_ends_on_sigterm_flag_even_if_its_exception_was_swallowed():
    """A KeyboardInterrupt raised in a signal handler while a __del__ runs is dropped by Python (a
    recorder once spun on until SIGKILL that way); the loop also watches the flag the handler sets."""
    from ncs_core import rosnode
    rosnode._STOP.clear()
    ex = _FakeExecutor(3, rosnode._STOP)
    try:
        rosnode._spin("node", ex)
    finally:
        rosnode._STOP.clear()
    assert ex.woken == 3 and ex.nodes == []
