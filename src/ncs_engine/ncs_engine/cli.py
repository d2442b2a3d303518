"""``ncs``: the testbed's command line.

``ncs simulate``  run a controller on a loop over N seeds: J with its 95% CI, packet counts, a PNG.
``ncs main``      the README's main job.
Further subcommands are registered by the tuner and the ROS packages when installed.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ncs_core.errors import NCSTypeError, NCSValueError

from .cli_common import add_loop_args, loop_from_args
from .engine import simulate
from .result import mean_ci


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=float))
    tmp.replace(path)


def cmd_simulate(a: argparse.Namespace) -> int:
    loop = loop_from_args(a)
    seeds = np.arange(a.seed0, a.seed0 + a.seeds)
    t0 = time.perf_counter()
    b = simulate(loop, a.params, seeds, record=bool(a.out))
    dt = time.perf_counter() - t0
    s = b.summary()
    mu, lo, hi = mean_ci(b.J)
    print(f"plant {loop.plant.name or 'custom'}  params {a.params}  seeds {a.seed0}..{a.seed0 + a.seeds - 1}")
    print(f"J = {mu:.4f}   95% CI [{lo:.4f}, {hi:.4f}]   (ITAE {s['ITAE']:.4f}, ISCO {s['ISCO']:.4f}; "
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
        _write_json(out / "summary.json", {"loop": loop.to_dict(), "params": list(a.params), "seeds": seeds.tolist(),
                                           "J": b.J.tolist(), **{k: v for k, v in s.items()}})
        print(f"  wrote {png} and {out / 'summary.json'}")
    return 0


def _caption(loop) -> str:
    n = loop.network
    return (f"Ts {loop.grid.Ts} s, h {loop.grid.h} s, T {loop.grid.T} s; SC delay {n.sc.delay!r}, drop "
            f"{n.sc.drop_probability}; CA delay {n.ca.delay!r}, drop {n.ca.drop_probability}; TSO "
            f"{n.sc.tso_buffer}/{n.ca.tso_buffer}; arrival {n.sc.arrival}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ncs", description="Networked control testbed (Pan, Das & Gupta).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("simulate", help="run a controller over N seeds and report J with a 95% CI")
    add_loop_args(p)
    p.add_argument("--params", type=float, nargs="+", required=True, metavar="X",
                   help="Kp Ki Kd (PID) or Kp Ki Kd lambda mu (FOPID)")
    p.add_argument("--seeds", type=int, default=100, help="number of seeds (default 100)")
    p.add_argument("--seed0", type=int, default=0, help="first seed")
    p.add_argument("--out", help="folder for response.png and summary.json")
    p.set_defaults(func=cmd_simulate)
    for register in _plugins():
        register(sub)
    return ap


def _plugins():
    from .main_job import register as main_job
    out = [main_job]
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


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    if getattr(a, "params", None) is not None and len(a.params) not in (3, 5):
        ap.error(f"--params: expected 3 (Kp Ki Kd) or 5 (Kp Ki Kd lambda mu) numbers, got {len(a.params)}")
    try:
        return a.func(a)
    except (NCSValueError, NCSTypeError) as exc:
        print(f"ncs {a.cmd}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
