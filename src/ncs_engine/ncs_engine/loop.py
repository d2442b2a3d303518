"""The networked loop: plant, controller realisation, network, timing, set-point, disturbance, cost.

Order of events inside one sampling instant ``k`` (tick ``k*m``), identical in both runtimes:

1. the sensor samples ``y(k Ts)`` and sends packet ``k`` on the sensor->controller path;
2. the controller takes every packet that has arrived at or before this tick (TSO filtered),
   computes ``u[k]`` from the newest held measurement (``y = 0`` until the first arrives) and
   sends it on the controller->actuator path;
3. the actuator (event-driven) applies, at every plant tick, the newest accepted command that has
   arrived by then (0 until the first), held between arrivals;
4. the plant advances tick by tick with that input (plus the load disturbance), delayed by its
   transport delay.

A packet with zero delay is therefore used in the same instant it was sent.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from ncs_controller import FOPID, OustaloupOptions
from ncs_core import TimeGrid
from ncs_core import validate as v
from ncs_core.errors import NCSConfigError
from ncs_netem import NetworkSpec
from ncs_plant import TransferFunction, preset

from .cost import CostSpec


@dataclass(frozen=True)
class Disturbance:
    """A step load disturbance of ``size`` added at the plant input from ``start`` seconds on."""

    size: float = 0.0
    start: float = 0.0

    def __post_init__(self) -> None:
        v.real("disturbance size", self.size)
        v.nonneg("disturbance start", self.start)


@dataclass(frozen=True)
class ControllerOptions:
    """How every lane's PI^lambda D^mu is realised (gains and orders vary per lane)."""

    oustaloup: OustaloupOptions = field(default_factory=OustaloupOptions)
    fractional: str = "split"
    derivative_filter: float | None = None
    method: str = "zoh"

    def __post_init__(self) -> None:
        v.choice("fractional", self.fractional, ("split", "direct"))
        v.choice("discretisation method", self.method, ("zoh", "tustin"))

    def controller(self, x) -> FOPID:
        return FOPID.from_vector(x, oustaloup=self.oustaloup, fractional=self.fractional,
                                 derivative_filter=self.derivative_filter)

    def to_dict(self) -> dict:
        o = self.oustaloup
        return {"oustaloup": {"N": o.N, "wb": o.wb, "wh": o.wh}, "fractional": self.fractional,
                "derivative_filter": self.derivative_filter, "method": self.method}


@dataclass(frozen=True)
class LoopSpec:
    """Everything about an episode except the controller parameters and the seed.

    Parameters
    ----------
    plant : TransferFunction
    network : NetworkSpec
    grid : TimeGrid
        ``Ts`` (0.01 s), plant step ``h`` (1 ms) and horizon ``T`` (40 s).
    setpoint : float
        Size of the set-point step at ``t = 0``.
    disturbance : Disturbance
    cost : CostSpec
    controller : ControllerOptions
    """

    plant: TransferFunction
    network: NetworkSpec = field(default_factory=NetworkSpec)
    grid: TimeGrid = field(default_factory=TimeGrid)
    setpoint: float = 1.0
    disturbance: Disturbance = field(default_factory=Disturbance)
    cost: CostSpec = field(default_factory=CostSpec)
    controller: ControllerOptions = field(default_factory=ControllerOptions)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, TransferFunction):
            raise v.NCSTypeError("plant", "a TransferFunction", self.plant)
        v.real("setpoint", self.setpoint)
        for name, typ in (("network", NetworkSpec), ("grid", TimeGrid), ("disturbance", Disturbance),
                          ("cost", CostSpec), ("controller", ControllerOptions)):
            if not isinstance(getattr(self, name), typ):
                raise v.NCSTypeError(name, f"a {typ.__name__}", getattr(self, name))
        if self.disturbance.size != 0.0 and self.disturbance.start >= self.grid.T:
            raise v.NCSValueError("disturbance start", f"a time within the horizon [0, {self.grid.T:g}) s (a "
                                  "disturbance that starts later never acts)", self.disturbance.start)

    @classmethod
    def paper(cls, plant: str | TransferFunction = "P1", network: bool = True, **kw: Any) -> "LoopSpec":
        """The paper's tuning setting: ``Ts`` 0.01 s, T 40 s, uniform 0-0.1 s delay, 10% drop, TSO."""
        tf = preset(plant) if isinstance(plant, str) else plant
        return cls(tf, NetworkSpec.paper() if network else NetworkSpec.ideal(), **kw)

    def replace(self, **kw: Any) -> "LoopSpec":
        return replace(self, **kw)

    @property
    def disturbance_tick(self) -> int:
        if self.disturbance.size == 0.0:
            return -1
        return int(round(self.disturbance.start / self.grid.h))

    def to_dict(self) -> dict:
        return {"plant": self.plant.to_dict(), "network": self.network.to_dict(),
                "grid": {"Ts": self.grid.Ts, "h": self.grid.h, "T": self.grid.T}, "setpoint": self.setpoint,
                "disturbance": {"size": self.disturbance.size, "start": self.disturbance.start},
                "cost": self.cost.to_dict(), "controller": self.controller.to_dict()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "LoopSpec":
        known = {"plant", "network", "grid", "setpoint", "disturbance", "cost", "controller"}
        unknown = set(d) - known
        if unknown:
            raise NCSConfigError("loop", "keys " + ", ".join(sorted(known)), sorted(unknown))
        p = d["plant"]
        if isinstance(p, str):
            plant = preset(p)
        else:
            plant = TransferFunction(p["num"], p["den"], p.get("delay", 0.0), p.get("name", ""))
        g = d.get("grid", {})
        c = d.get("controller", {})
        o = c.get("oustaloup", {})
        return cls(plant=plant, network=NetworkSpec.from_dict(d.get("network", {})),
                   grid=TimeGrid(g.get("Ts", 0.01), g.get("h", 0.001), g.get("T", 40.0)),
                   setpoint=d.get("setpoint", 1.0), disturbance=Disturbance(**d.get("disturbance", {})),
                   cost=CostSpec(**d.get("cost", {})),
                   controller=ControllerOptions(OustaloupOptions(**o), c.get("fractional", "split"),
                                                c.get("derivative_filter"), c.get("method", "zoh")))
