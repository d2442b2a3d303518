"""Command-line vocabulary shared by every ``ncs`` subcommand: plant, controller, network, timing."""
from __future__ import annotations

import argparse

from ncs_controller import OustaloupOptions
from ncs_core import TimeGrid
from ncs_netem import ChannelSpec, NetworkSpec
from ncs_netem import delay as dl
from ncs_plant import PRESETS, TransferFunction, preset

from .cost import CostSpec
from .loop import ControllerOptions, Disturbance, LoopSpec


def add_loop_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("plant")
    g.add_argument("--plant", default="P1", choices=PRESETS, help="paper plant preset (default P1)")
    g.add_argument("--num", type=float, nargs="+", help="numerator coefficients, highest power first")
    g.add_argument("--den", type=float, nargs="+", help="denominator coefficients (with --num)")
    g.add_argument("--plant-delay", type=float, help="transport delay L [s] (with --num/--den)")
    g.add_argument("--disturbance", metavar="SIZE@T", help="step load disturbance at the plant input, e.g. 1@20")
    g = p.add_argument_group("controller realisation")
    g.add_argument("--oustaloup-N", type=int, default=2, help="Oustaloup filters of order 2N+1 (default 2)")
    g.add_argument("--band", type=float, nargs=2, default=(1e-2, 1e2), metavar=("WB", "WH"),
                   help="Oustaloup band [rad/s] (default 0.01 100)")
    g.add_argument("--fractional", choices=("split", "direct"), default="split",
                   help="split: exact integer parts + Oustaloup remainder (default); direct: all Oustaloup")
    g.add_argument("--derivative-filter", type=float, help="pole of an integer derivative [rad/s] (default WH)")
    g.add_argument("--method", choices=("zoh", "tustin"), default="zoh", help="controller discretisation")
    g = p.add_argument_group("network (both paths unless --*-sc / --*-ca given)")
    g.add_argument("--no-network", action="store_true", help="ideal paths: no delay, no loss")
    g.add_argument("--delay", default="uniform:0:0.1",
                   help="delay law: 0.05 | uniform:LO:HI | normal:MEAN:STD:LO:HI | exponential:SCALE:LO:HI | "
                        "gamma:K:THETA:LO:HI | weibull:K:LAMBDA:LO:HI | lognormal:MU:SIGMA:LO:HI | trace:FILE")
    g.add_argument("--delay-sc", help="sensor->controller delay law")
    g.add_argument("--delay-ca", help="controller->actuator delay law")
    g.add_argument("--drop", type=float, default=0.1, help="packet drop probability (default 0.1)")
    g.add_argument("--drop-sc", type=float)
    g.add_argument("--drop-ca", type=float)
    g.add_argument("--no-tso", action="store_true", help="no time-stamp ordered buffers at the receivers")
    g.add_argument("--arrival", choices=("exclusive", "inclusive"), default="exclusive",
                   help="when a packet counts as arrived relative to the grid (docs/modelling.md)")
    g = p.add_argument_group("timing and cost")
    g.add_argument("--Ts", type=float, default=0.01, help="sampling period [s]")
    g.add_argument("--h", type=float, default=0.001, help="plant internal step [s]")
    g.add_argument("--horizon", type=float, default=40.0, help="horizon T [s]")
    g.add_argument("--setpoint", type=float, default=1.0)
    g.add_argument("--w1", type=float, default=1.0, help="ITAE weight")
    g.add_argument("--w2", type=float, default=1.0, help="ISCO weight")
    g.add_argument("--isco-signal", choices=("commanded", "applied"), default="commanded")


def loop_from_args(a: argparse.Namespace) -> LoopSpec:
    if a.num is not None or a.den is not None:
        if a.num is None or a.den is None:
            raise SystemExit("ncs: --num and --den go together")
        plant = TransferFunction(a.num, a.den, a.plant_delay or 0.0, name="custom")
    else:
        plant = preset(a.plant)
    if a.no_network:
        net = NetworkSpec(ChannelSpec(arrival=a.arrival), ChannelSpec(arrival=a.arrival))
    else:
        def ch(d, p):
            return ChannelSpec(dl.parse(d), p, not a.no_tso, a.arrival)
        net = NetworkSpec(ch(a.delay_sc or a.delay, a.drop if a.drop_sc is None else a.drop_sc),
                          ch(a.delay_ca or a.delay, a.drop if a.drop_ca is None else a.drop_ca))
    dist = Disturbance()
    if a.disturbance:
        try:
            size, at = a.disturbance.split("@")
            dist = Disturbance(float(size), float(at))
        except ValueError:
            raise SystemExit(f"ncs: --disturbance expects SIZE@TIME (e.g. 1@20), got {a.disturbance!r}") from None
    return LoopSpec(plant, net, TimeGrid(a.Ts, a.h, a.horizon), a.setpoint, dist,
                    CostSpec(a.w1, a.w2, a.isco_signal),
                    ControllerOptions(OustaloupOptions(a.oustaloup_N, a.band[0], a.band[1]), a.fractional,
                                      a.derivative_filter, a.method))
