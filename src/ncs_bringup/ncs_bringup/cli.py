"""``ncs launch episode|tune`` and ``ncs replay``: the distributed testbed from the command line."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _loop_and_params(a):
    from ncs_engine.cli_common import loop_from_args
    from .params import loop_from_params
    if a.params_file:
        loop, P = loop_from_params(a.params_file)
    else:
        loop, P = loop_from_args(a), None
    if getattr(a, "params", None):
        P = np.atleast_2d(np.array(a.params + ([1.0, 1.0] if len(a.params) == 3 else []), float))
    if P is None:
        P = np.array([[2.598099, 1.329863, 0.049072, 1.0, 1.0]])
    return loop, P


def _scope(a: argparse.Namespace):
    from .dds import DdsScope
    if a.dds_scope == "localhost":
        if a.dds_interface or a.dds_peer:
            from ncs_core.errors import NCSValueError
            raise NCSValueError("--dds-interface/--dds-peer", "--dds-scope subnet with them", a.dds_scope)
        return DdsScope()
    return DdsScope("subnet", a.dds_interface, tuple(a.dds_peer))


def cmd_nodes(a: argparse.Namespace, scope, domain: int) -> int:
    """Start ``--nodes`` here and keep them running (the far side of a multi-host run)."""
    from .launch import Launcher, NodeFailed
    if not a.nodes or not a.params_file:
        print("ncs launch nodes: needs --nodes and --params-file (the file the episode host wrote)", file=sys.stderr)
        return 2
    try:
        with Launcher(Path(a.params_file), nodes=tuple(a.nodes), log_dir=Path(a.out) / "logs", scope=scope,
                      domain_id=domain) as L:
            print(f"started {', '.join(a.nodes)} (logs in {L.log_dir}); Ctrl-C stops them", flush=True)
            try:
                while True:
                    L.check()
                    time.sleep(0.5)
            except KeyboardInterrupt:
                pass
    except NodeFailed as exc:
        print(f"ncs launch nodes: {exc}", file=sys.stderr)
        return 1
    print(f"exit codes: {L.exit_codes}")
    return 0 if all(c == 0 for c in L.exit_codes.values()) else 1


def _block(text: str) -> int | str:
    """``--block``: 'auto' or a whole number (the driver checks it against the plant)."""
    if text == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise SystemExit(f"ncs launch: --block: expected 'auto' or a whole number of sampling periods, "
                         f"got {text!r}") from None


def tuner_params(a: argparse.Namespace, pf, out, loop=None) -> dict:
    if a.bounds and (len(a.bounds) % 2 or len(a.bounds) // 2 != (3 if a.controller == "pid" else 5)):
        from ncs_core.errors import NCSUsageError
        raise NCSUsageError("--bounds", f"{3 if a.controller == 'pid' else 5} LO HI pairs for a {a.controller} "
                                        "controller", f"{len(a.bounds)} numbers")
    """The tuner node's parameters for ``ncs launch tune`` (its ``block``: 0 = auto)."""
    block = _block(a.block or ("1" if a.real_time_factor > 0 else "auto"))
    import json  # the loop's cost (its divergence bound is the plant node's parameter)
    cost = {} if loop is None else {k: v for k, v in loop.cost.to_dict().items() if k != "divergence_bound"}
    return {"params_file": str(pf), "controller": a.controller, "algorithm": a.algorithm, "cost": json.dumps(cost),
            "generations": a.generations, "population": a.population, "repeats": a.repeats, "seed": a.seed0,
            "reeval_seeds": a.reeval_seeds, "out_dir": str(out), "block": 0 if block == "auto" else block,
            **({"bounds": [float(x) for x in a.bounds]} if a.bounds else {})}


#: Most lanes one testbed episode carries: a lane block of the actuation topic holds lanes x
#: block x ticks-per-period doubles (10,000 lanes, blocks of 21, 10 ticks: 17 MB a message).
MAX_LANES = 10_000
#: Largest relative difference between the testbed's J and the engine's that ``ncs launch episode``
#: accepts (both compute the same arithmetic; what differs is summation order in the scoring).
REL_TOL = 1e-9


def cmd_launch(a: argparse.Namespace) -> int:
    """``ncs launch``: checked inputs, then the run with ``--out`` locked for it (one writer per
    folder: a second launch on the same folder is refused, naming the first)."""
    from ncs_core.errors import NCSValueError
    from ncs_core.fileio import OutputLock
    if a.lanes is not None and not 1 <= a.lanes <= MAX_LANES:
        raise NCSValueError("--lanes", f"a whole number of lanes in [1, {MAX_LANES}] (one testbed episode's "
                                       "messages carry every lane)", a.lanes)
    with OutputLock(a.out, f"ncs launch {a.mode}"):
        return _cmd_launch(a)


def _cmd_launch(a: argparse.Namespace) -> int:
    from ncs_engine import mean_ci, simulate
    from .driver import EpisodeError, EpisodeSession, domain_id
    from .launch import TESTBED, NodeFailed, Launcher
    from .params import node_params, write_params
    from .score import score
    scope = _scope(a)
    domain = domain_id(a.domain_id)
    print(f"ROS_DOMAIN_ID={domain} (ros2 topic list, ros2 param and your own nodes need the same)", flush=True)
    if a.mode == "nodes":
        return cmd_nodes(a, scope, domain)
    loop, P = _loop_and_params(a)
    if a.real_time_factor > 0 and (a.block or "1") != "1":
        raise SystemExit(f"ncs launch: --real-time-factor {a.real_time_factor:g} paces every sample: it needs "
                         f"--block 1, got --block {a.block}")
    external = tuple(a.external or ())
    lanes = a.lanes if a.lanes is not None else (1 if external else 20)
    if external and (lanes != 1 or (a.block or "1") != "1"):
        raise SystemExit(f"ncs launch: --external {' '.join(external)} runs the single-lane protocol: it needs "
                         f"--lanes 1 and --block 1, got --lanes {lanes} --block {a.block or 1}")
    out = Path(a.out)
    seeds = np.arange(a.seed0, a.seed0 + lanes)
    P = np.repeat(P, lanes, axis=0) if P.shape[0] == 1 else P
    pf = write_params(out / "params.yaml", node_params(loop, P, str(out / "recordings"),
                                                        real_time_factor=a.real_time_factor))
    if a.mode == "tune":
        import yaml
        d = yaml.safe_load(Path(pf).read_text())
        d["/ncs/tuner"] = {"ros__parameters": tuner_params(a, pf, out, loop)}
        write_params(pf, d)
        try:
            with Launcher(pf, nodes=tuple(n for n in TESTBED if n not in a.remote) + ("tuner",),
                          log_dir=out / "logs", scope=scope, domain_id=domain) as L:
                tuner = L.proc("tuner")
                while tuner.popen.poll() is None:
                    L.check(allow_exit=("tuner",))
                    time.sleep(0.2)
                code = tuner.popen.returncode
                if code not in (0, 3):  # 3: ran to the end and found no stabilising controller
                    raise NodeFailed("tuner", code, tuner.tail())
        except NodeFailed as exc:
            print(f"ncs launch tune: {exc}", file=sys.stderr)
            return 1
        said = [ln for ln in (out / "logs" / "tuner.log").read_text(errors="replace").splitlines()
                if ln.startswith("tuner: ")]
        if code == 3:
            print(f"ncs launch tune: {said[-1][len('tuner: '):] if said else 'no stabilising controller found'}",
                  file=sys.stderr)
            return 1
        print(said[-1] if said else "tuner: finished")
        print(f"exit codes: {L.exit_codes}; result: {out / 'result.json'}")
        return 0 if all(c == 0 for c in L.exit_codes.values()) else 1
    try:
        with EpisodeSession(pf, log_dir=out / "logs", nodes=tuple(n for n in TESTBED if n not in a.remote),
                            domain=domain, external=external, scope=scope) as s:
            started = ", ".join(p.name for p in s.launcher.procs)
            print(f"started {started} (logs in {s.launcher.log_dir})", flush=True)
            if external:
                s.wait_external(timeout=a.wait, say=lambda t: print(t, flush=True))
            else:
                s.driver.set_controller(P)
            rec = s.driver.run_episode(seeds, loop.to_dict(), P, name="episode", block=_block(a.block or "1"),
                                       timeout=max(600.0, 4 * loop.grid.T / max(a.real_time_factor, 1e-9))
                                       if a.real_time_factor > 0 else 600.0)
    except (NodeFailed, EpisodeError) as exc:
        print(f"ncs launch episode: {exc}", file=sys.stderr)
        return 1
    codes = s.launcher.exit_codes
    sc = score(rec["path"])
    mu, lo, hi = mean_ci(sc["J"])
    print(f"episode over DDS: {lanes} lanes, {loop.grid.T:g} s simulated in {rec['wall_s']:.2f} s wall "
          f"({loop.grid.T / rec['wall_s']:.1f}x real time)")
    if a.real_time_factor > 0 or rec["overruns"]:
        per = ", ".join(f"{n} {c}" for n, c in rec["overrun_nodes"].items()) or "none"
        print(f"overruns: {rec['overruns']} of {rec['instants']} instants (per node: {per})")
    ci = f"  95% CI [{lo:.6f}, {hi:.6f}]" if lanes > 1 else ""
    print(f"J from the MCAP recording: {mu:.6f}{ci}   ({rec['path']}; seeds {a.seed0}..{a.seed0 + lanes - 1})")
    from ncs_engine.result import format_response, response_summary
    print(format_response(response_summary(sc["metrics"], sc["loop"])))
    b = simulate(loop, P, seeds)
    rel = float(np.max(np.abs(sc["J"] - b.J) / np.abs(b.J)))
    same = bool(np.array_equal(sc["counts"], b.counts))
    print(f"in-process engine, same seeds and gains {P[0].tolist()}: max relative difference in J {rel:.2e}; "
          f"packet counts {'identical' if same else 'DIFFER'}")
    print(f"exit codes: {codes}")
    if not all(c == 0 for c in codes.values()):
        print("ncs launch episode: a node did not exit cleanly (exit codes above)", file=sys.stderr)
        return 1
    if external:
        # an outside node's arithmetic need not be the project's: the engine's J is a reference
        yours = " and ".join(external)
        verdict = ("the same J" if rel <= REL_TOL else
                   "a different J: expected unless your node computes the same difference equations "
                   "(docs/ros2.md, \"Your own node\")")
        print(f"your {yours} against the project's model with the same seeds: {verdict}")
        return 0
    if rel > REL_TOL or not same:
        print(f"ncs launch episode: the testbed disagrees with the in-process engine (relative difference "
              f"{rel:.2e}, expected at most {REL_TOL:g}; packet counts {'identical' if same else 'differ'})",
              file=sys.stderr)
        return 1
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    from .replay import recover, replay
    from .score import score
    path = Path(a.recording)
    if a.recover:
        path, n = recover(path)
        print(f"recovered {n} messages into {path}")
    if not a.no_publish:
        from .dds import apply_local_env
        apply_local_env()
        n = replay(path, a.rate)
        print(f"re-published {n} messages from {path}")
    sc = score(path)
    from ncs_engine import mean_ci
    if len(sc["J"]) == 1:
        print(f"J re-scored from {path}: {sc['J'][0]:.4f} (1 lane)")
        return 0
    mu, lo, hi = mean_ci(sc["J"])
    print(f"J re-scored from {path}: {mu:.4f}  95% CI [{lo:.4f}, {hi:.4f}] over {len(sc['J'])} lanes")
    return 0


def register(sub) -> None:
    """Add ``ncs launch`` and ``ncs replay`` to the ``ncs`` subparsers ``sub`` (the ``ncs.commands``
    entry point ``testbed`` of this package's setup.py)."""
    from ncs_engine.cli import check_loop_options
    from ncs_engine.cli_common import add_loop_args
    p = sub.add_parser("launch", help="run the distributed ROS 2 testbed (nodes over DDS, recorded to MCAP)")
    p.add_argument("mode", choices=("episode", "tune", "nodes"),
                   help="nodes: start only --nodes (with --params-file) and keep them running, for the far "
                        "host of a multi-host run")
    add_loop_args(p)
    p.add_argument("--params-file", help="ROS 2 parameter file (e.g. ros2_ws/config/paper.yaml)")
    p.add_argument("--params", type=float, nargs="+", help="Kp Ki Kd [lambda mu] for every lane")
    p.add_argument("--lanes", type=int, default=None, help="lanes (episodes at once; default 20, 1 with --external)")
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--controller", choices=("pid", "fopid"), default="fopid")
    p.add_argument("--algorithm", default="DE/rand/1")
    p.add_argument("--generations", type=int, default=3)
    p.add_argument("--population", type=int, default=6)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--reeval-seeds", type=int, default=10)
    p.add_argument("--bounds", type=float, nargs="+", metavar="LO HI",
                   help="tune: search bounds, one LO HI pair per parameter (Kp Ki Kd [lambda mu]); "
                        "default the tuner's (ncs tune --help)")
    p.add_argument("--block", help="sampling periods per message: a number, or 'auto' for as many as the "
                                   "plant's dead time allows (default: 1 for an episode, auto for tune)")
    p.add_argument("--out", default="out/launch")
    p.add_argument("--real-time-factor", type=float, default=0.0,
                   help="0: as fast as the lock-step allows (default); 1: wall-clock pacing (overruns are "
                        "counted and printed per node)")
    p.add_argument("--external", nargs="+", choices=("controller", "plant"), default=[],
                   help="episode: your own node takes this role (single-lane protocol, docs/ros2.md); everything "
                        "else is started here and the episode runs when your node appears")
    p.add_argument("--wait", type=float, default=600.0, help="--external: seconds to wait for your node")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the graph (default: $ROS_DOMAIN_ID, else 42)")
    g = p.add_argument_group("multi-host (explicit opt-in; the default keeps DDS on this machine)")
    g.add_argument("--dds-scope", choices=("localhost", "subnet"), default="localhost")
    g.add_argument("--dds-interface", help="subnet: this host's IPv4 address to use, and no other interface")
    g.add_argument("--dds-peer", nargs="+", default=[], help="subnet: other hosts' addresses (unicast discovery)")
    g.add_argument("--remote", nargs="+", default=[], choices=("plant", "controller", "netem", "recorder"),
                   help="episode: nodes started on another host (ncs launch nodes there), not here")
    g.add_argument("--nodes", nargs="+", default=[], choices=("plant", "controller", "netem", "recorder"),
                   help="nodes mode: the nodes to start here")
    p.set_defaults(func=cmd_launch, precheck=check_loop_options)
    p = sub.add_parser("replay", help="re-publish a recording on its own clock and re-score it")
    p.add_argument("recording")
    p.add_argument("--rate", type=float, default=0.0, help="times real time (0: as fast as possible)")
    p.add_argument("--recover", action="store_true", help="rebuild a cut-short recording first")
    p.add_argument("--no-publish", action="store_true", help="only (recover and) re-score")
    p.set_defaults(func=cmd_replay)
