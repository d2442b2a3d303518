"""``ncs``: the testbed's command line.

``ncs simulate``  run a controller on a loop over N seeds: J with its 95% CI, packet counts, a PNG.
``ncs main``      the README's main job.
Further subcommands are registered by the tuner and the ROS packages when installed.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from ncs_core.errors import Interrupted, NCSError, NCSUsageError, NCSValueError, one_line
from ncs_core.fileio import OutputLock, command_line, dump_json

from .cli_common import LOOP_DESTS, add_loop_args, given, loop_from_args
from .engine import SEED_LIMIT, as_params, check_resources, controllers_for, simulate
from .result import mean_ci


def report_non_finite(path: Path, bad: dict) -> None:
    """Say which numbers of a JSON file were not finite and were written as null."""
    if bad:
        print(f"  note: {path}: not a finite number, written as null (listed under \"non_finite\"): "
              + ", ".join(f"{k} = {v}" for k, v in bad.items()))


def check_seed_range(first: int, n: int, first_opt: str = "--seed0", n_opt: str = "--seeds") -> None:
    """``n`` seeds from ``first``: at least one, all in [0, 2**63)."""
    if n < 1:
        raise NCSValueError(n_opt, "a positive number of seeds", n)
    if first < 0 or first + n > SEED_LIMIT:
        raise NCSValueError(f"{first_opt}/{n_opt}", "seeds in [0, 2**63)",
                            f"{first}..{first + n - 1}")


def cmd_simulate(a: argparse.Namespace) -> int:
    loop = loop_from_args(a)
    check_seed_range(a.seed0, a.seeds)
    check_resources(loop, a.seeds, record=bool(a.out))
    controllers_for(loop, as_params(a.params))  # a realisation that is not finite: refused now
    lock = OutputLock(a.out, command_line()).acquire() if a.out else None
    try:
        return _simulate(a, loop)
    finally:
        if lock is not None:
            lock.release()


def _simulate(a: argparse.Namespace, loop) -> int:
    seeds = np.arange(a.seed0, a.seed0 + a.seeds)
    t0 = time.perf_counter()
    b = simulate(loop, a.params, seeds, record=bool(a.out))
    dt = time.perf_counter() - t0
    s = b.summary()
    mu, lo, hi = mean_ci(b.J)
    print(f"plant {loop.plant.name or 'custom'}  params {a.params}  seeds {a.seed0}..{a.seed0 + a.seeds - 1}")
    ci = f"   95% CI [{lo:.4f}, {hi:.4f}]" if len(b) > 1 else "   (one seed: no CI)"
    print(f"J = {mu:.4f}{ci}   (ITAE {s['ITAE']:.4f}, ISCO {s['ISCO']:.4f}; "
          f"{s['diverged']} of {len(b)} diverged)")
    for p, name in (("sc", "sensor->controller"), ("ca", "controller->actuator")):
        c = s[f"{p}_counts"]
        print(f"  {name:22s} sent {c['sent']}, dropped {c['dropped']}, discarded {c['discarded']}, "
              f"delivered {c['delivered']}, in flight {c['in_flight']}")
    print(f"  {len(b)} episodes in {dt:.2f} s")
    if a.out:
        from .plot import plot_batches
        out = Path(a.out)
        png = plot_batches([b], [f"params {a.params}"], out / "response.png",
                           title=f"{loop.plant.name or 'custom'} over the network: J = {mu:.3f} "
                                 f"[{lo:.3f}, {hi:.3f}]",
                           caption=_caption(loop))
        bad = dump_json(out / "summary.json", {"loop": loop.to_dict(), "params": list(a.params),
                                               "seeds": seeds.tolist(), "J": b.J.tolist(), **s}, indent=2)
        print(f"  wrote {png} and {out / 'summary.json'}")
        report_non_finite(out / "summary.json", bad)
    return 0


def _caption(loop) -> str:
    n = loop.network
    return (f"Ts {loop.grid.Ts} s, h {loop.grid.h} s, T {loop.grid.T} s; SC delay {n.sc.delay!r}, drop "
            f"{n.sc.drop_probability}; CA delay {n.ca.delay!r}, drop {n.ca.drop_probability}; TSO "
            f"{n.sc.tso_buffer}/{n.ca.tso_buffer}; arrival {n.sc.arrival}")


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``ncs tune: error: <what>; see ncs tune --help`` (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="ncs", description="Networked control testbed (Pan, Das & Gupta).")
    ap.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    p = sub.add_parser("simulate", help="run a controller over N seeds and report J with a 95%% CI")
    add_loop_args(p)
    p.add_argument("--params", type=float, nargs="+", required=True, metavar="X",
                   help="Kp Ki Kd (PID) or Kp Ki Kd lambda mu (FOPID)")
    p.add_argument("--seeds", type=int, default=100, help="number of seeds (default 100)")
    p.add_argument("--seed0", type=int, default=0, help="first seed")
    p.add_argument("--out", help="folder for response.png and summary.json")
    p.set_defaults(func=cmd_simulate, resume_hint="nothing was written; re-run the command")
    for register in _plugins():
        register(sub)
    for name, sp in sub.choices.items():  # --debug after the subcommand as well (default: the top level's)
        if not any("--debug" in act.option_strings for act in sp._actions):
            sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                            help="show the traceback of an error")
    return ap


def _plugins():
    from ncs_netem.cli import register as netem
    from .main_job import register as main_job
    out = [main_job, netem]
    try:
        from ncs_tuner.cli import register
        out.append(register)
    except ImportError:
        pass
    try:
        from ncs_bringup.cli import register as reg2
        out.append(reg2)
    except ImportError:
        pass
    return out


class _Signals:
    """While active, SIGTERM raises :class:`~ncs_core.errors.Interrupted` (SIGINT already raises
    KeyboardInterrupt), so that a command ends through its ``finally`` clauses: locks released,
    temporary files removed, the last checkpoint kept."""

    def __enter__(self):
        self.old = signal.signal(signal.SIGTERM, self._raise)
        return self

    @staticmethod
    def _raise(signum, frame):
        raise Interrupted(signum)

    def __exit__(self, *exc):
        signal.signal(signal.SIGTERM, self.old)
        return False


def _check_params_file(a: argparse.Namespace) -> None:
    """A loop read from ``--params-file`` and loop options given beside it: refused (they would be
    ignored); the file is the whole loop."""
    if getattr(a, "params_file", None):
        extra = given(a, *LOOP_DESTS)
        if extra:
            raise NCSUsageError(extra[0], f"no loop option beside --params-file (the file {a.params_file} "
                                          "describes the whole loop; edit it, or drop --params-file)",
                                " ".join(extra) + " with --params-file")


def main(argv: list[str] | None = None) -> int:
    """Run ``ncs``; returns the exit code (0 done, 1 runtime failure, 2 usage or input error,
    130 / 143 interrupted by SIGINT / SIGTERM)."""
    ap = build_parser()
    a = ap.parse_args(argv)
    cmd = f"ncs {a.cmd}"
    debug = bool(getattr(a, "debug", False))
    try:
        with _Signals():
            if getattr(a, "params", None) is not None and len(a.params) not in (3, 5):
                raise NCSValueError("--params", "3 (Kp Ki Kd) or 5 (Kp Ki Kd lambda mu) numbers",
                                    f"{len(a.params)} numbers")
            _check_params_file(a)
            return a.func(a)
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM through Interrupted
        signum = exc.signum if isinstance(exc, Interrupted) else int(signal.SIGINT)
        if debug:
            traceback.print_exc()
        hint = getattr(a, "resume_hint", "re-run the same command")
        print(f"{cmd}: stopped by {signal.Signals(signum).name}; {hint}", file=sys.stderr)
        return 128 + signum
    except (NCSError, NCSValueError) as exc:
        if debug:
            traceback.print_exc()
        print(f"{cmd}: {exc}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2))
    except SystemExit as exc:  # a subcommand's own usage message (a string): an input error
        if isinstance(exc.code, str):
            print(one_line(exc.code), file=sys.stderr)
            return 2
        raise
    except BrokenPipeError:  # the reader of our output went away (e.g. | head)
        try:
            sys.stdout = open("/dev/null", "w")  # noqa: SIM115 - so that the exit's flush is quiet
        except OSError:
            pass
        return 1
    except OSError as exc:
        if debug:
            traceback.print_exc()
        what = f"{exc.filename}: " if exc.filename else ""
        print(f"{cmd}: {what}{exc.strerror or exc}" + (f" (errno {exc.errno})" if exc.errno else ""), file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - the last resort: one line, the traceback on request
        if debug:
            traceback.print_exc()
        kind = type(exc).__name__
        code = int(getattr(exc, "exit_code", 1))
        msg = one_line(exc) or kind
        if getattr(exc, "exit_code", None) is not None or type(exc).__module__.startswith("ncs"):
            print(f"{cmd}: {msg}", file=sys.stderr)
        else:
            print(f"{cmd}: internal error: {kind}: {msg} (run with --debug for the traceback)", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
