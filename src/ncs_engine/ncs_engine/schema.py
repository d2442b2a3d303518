"""The loop's parameters as the testbed's nodes take them: one typed table, written once.

:data:`NODES` lists, for every node of the distributed testbed, each parameter's type, range and
default. :func:`check_node` checks one node's parameters against it (the YAML parameter files,
``ros2_ws/config/*.yaml``, read by :mod:`ncs_bringup.params`); :func:`loop_from_nodes` turns the
checked parameters of a whole file into a :class:`~ncs_engine.LoopSpec` and the lanes' controller
parameters. A value of the wrong type is refused, naming the node, the key, the expected type and
what came (``controller.oustaloup_N: expected an integer, got float 2.7``): a YAML string
``"false"`` is not a boolean, a float is not an integer, a number is not a list of two. A
parameter that several nodes carry (``Ts``, ``h``, ``horizon``) must have one value.

The table knows nothing of ROS 2; a key it does not list passes through unchecked (which keys a
node accepts at all is the parameter file reader's rule).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ncs_controller import OustaloupOptions
from ncs_core import TimeGrid
from ncs_core.errors import NCSConfigError, NCSTypeError, NCSValueError
from ncs_netem import ChannelSpec, NetworkSpec
from ncs_netem import delay as dl
from ncs_plant import PRESETS, TransferFunction, preset

from .cost import CostSpec
from .loop import ControllerOptions, Disturbance, LoopSpec

KINDS = ("real", "integer", "bool", "text", "choice", "reals", "pair", "delay")


@dataclass(frozen=True)
class Param:
    """One parameter: its kind, default and range.

    Parameters
    ----------
    kind : str
        ``real`` (a number), ``integer``, ``bool``, ``text``, ``choice`` (one of ``choices``),
        ``reals`` (a number or a list of numbers, one per lane), ``pair`` (a list of two
        numbers) or ``delay`` (a delay law, as ``--delay`` takes it).
    default : object
        The value when the key is absent (None: no default, or "absent" means something).
    lo, hi : float, optional
        Range of a number (of each number of a list); ``lo_open`` excludes ``lo``.
    choices : tuple of str
        For ``choice``.
    doc : str
        What it is.
    """

    kind: str
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple = ()
    doc: str = ""

    def expected(self) -> str:
        what = {"real": "a real number", "integer": "an integer", "bool": "true or false (a YAML boolean)",
                "text": "a string", "choice": "one of " + ", ".join(map(repr, self.choices)),
                "reals": "a real number or a list of real numbers", "pair": "a list of two real numbers",
                "delay": "a delay law such as 0.05 or 'uniform:0:0.1'"}[self.kind]
        if self.kind in ("real", "integer", "reals", "pair") and (self.lo is not None or self.hi is not None):
            lo = "-inf" if self.lo is None else format(self.lo, "g")
            hi = "inf" if self.hi is None else format(self.hi, "g")
            what += f" in {'(' if self.lo_open else '['}{lo}, {hi}]"
        return what


def _pos(default, doc, **kw):
    return Param("real", default, lo=0.0, lo_open=True, doc=doc, **kw)


_TS = _pos(0.01, "sampling period [s]")
_H = _pos(0.001, "plant step [s]")
_T = _pos(40.0, "horizon [s]")
_SIM = Param("bool", True, doc="ROS 2: follow /clock")

#: node -> key -> Param: every parameter of the loop the testbed's nodes take.
NODES: dict[str, dict[str, Param]] = {
    "plant": {
        "plant": Param("choice", "P1", choices=PRESETS + ("custom",), doc="paper preset, or custom with num/den"),
        "num": Param("reals", doc="numerator, highest power first (custom)"),
        "den": Param("reals", doc="denominator (custom)"),
        "delay": Param("real", 0.0, lo=0.0, doc="transport delay [s] (custom)"),
        "Ts": _TS, "h": _H, "horizon": _T,
        "disturbance_size": Param("real", 0.0, doc="step load disturbance at the plant input"),
        "disturbance_start": Param("real", 0.0, lo=0.0, doc="when it starts [s]"),
        "divergence_bound": _pos(1e3, "|y| beyond which an episode has diverged"),
        "real_time_factor": Param("real", 0.0, lo=0.0, doc="0: as fast as possible; 1: wall-clock pacing"),
        "use_sim_time": _SIM,
    },
    "controller": {
        "kp": Param("reals", lo=0.0, doc="proportional gain, one per lane (or one for all)"),
        "ki": Param("reals", lo=0.0, doc="integral gain"),
        "kd": Param("reals", lo=0.0, doc="derivative gain"),
        "lambda": Param("reals", lo=0.0, hi=2.0, doc="integral order"),
        "mu": Param("reals", lo=0.0, hi=2.0, doc="derivative order"),
        "oustaloup_N": Param("integer", 2, lo=0, hi=20, doc="Oustaloup filters of order 2N+1"),
        "band": Param("pair", [1e-2, 1e2], lo=0.0, lo_open=True, doc="Oustaloup band [rad/s]"),
        "fractional": Param("choice", "split", choices=("split", "direct")),
        "derivative_filter": Param("real", 0.0, lo=0.0, doc="pole of an integer derivative [rad/s] (0: WH)"),
        "method": Param("choice", "zoh", choices=("zoh", "tustin")),
        "Ts": _TS,
        "setpoint": Param("real", 1.0),
        "use_sim_time": _SIM,
    },
    "netem": {
        "delay_sc": Param("delay", "uniform:0:0.1"), "delay_ca": Param("delay", "uniform:0:0.1"),
        "drop_sc": Param("real", 0.1, lo=0.0, hi=1.0), "drop_ca": Param("real", 0.1, lo=0.0, hi=1.0),
        "tso_sc": Param("bool", True), "tso_ca": Param("bool", True),
        "arrival": Param("choice", "exclusive", choices=("exclusive", "inclusive")),
        "Ts": _TS, "h": _H, "horizon": _T,
        "real_time_factor": Param("real", 0.0, lo=0.0, doc="0: as fast as possible; 1: wall-clock pacing"),
        "wait_timeout": _pos(60.0, "how long to wait for a participant [s]"),
        "feedback_every": Param("integer", 100, lo=1, doc="instants between action feedbacks"),
        "use_sim_time": _SIM,
    },
    "recorder": {"out_dir": Param("text", "recordings"), "use_sim_time": _SIM},
    "tuner": {
        "params_file": Param("text"), "controller": Param("choice", "fopid", choices=("pid", "fopid")),
        "algorithm": Param("text", "DE/rand/1"), "generations": Param("integer", 3, lo=1),
        "population": Param("integer", 6, lo=2), "repeats": Param("integer", 2, lo=1),
        "seed": Param("integer", 0, lo=0, hi=2**63 - 1), "reeval_seeds": Param("integer", 10, lo=2),
        "out_dir": Param("text"), "bounds": Param("reals", lo=0.0), "block": Param("integer", 0, lo=0),
        "use_sim_time": _SIM,
    },
}

#: Parameters that several nodes carry: one value for the loop.
SHARED = {"Ts": ("plant", "controller", "netem"), "h": ("plant", "netem"), "horizon": ("plant", "netem")}
GAINS = ("kp", "ki", "kd", "lambda", "mu")


def _number(where: str, p: Param, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise NCSTypeError(where, "a real number", x)
    v = float(x)
    ok = math.isfinite(v) and (p.lo is None or v > p.lo or (v == p.lo and not p.lo_open)) \
        and (p.hi is None or v <= p.hi)
    if not ok:
        raise NCSValueError(where, p.expected() if p.kind == "real" else
                            Param("real", lo=p.lo, hi=p.hi, lo_open=p.lo_open).expected(), x)
    return v


def check_value(where: str, p: Param, x: Any) -> Any:
    """``x`` checked against ``p`` and converted (lists of numbers to float arrays)."""
    k = p.kind
    if k == "real":
        return _number(where, p, x)
    if k == "integer":
        if isinstance(x, bool) or not isinstance(x, int):
            raise NCSTypeError(where, p.expected(), x)
        if (p.lo is not None and x < p.lo) or (p.hi is not None and x > p.hi):
            raise NCSValueError(where, p.expected(), x)
        return int(x)
    if k == "bool":
        if not isinstance(x, bool):
            raise NCSTypeError(where, p.expected(), x)
        return x
    if k == "text":
        if not isinstance(x, str):
            raise NCSTypeError(where, p.expected(), x)
        return x
    if k == "choice":
        if not isinstance(x, str):
            raise NCSTypeError(where, p.expected(), x)
        if x not in p.choices:
            raise NCSValueError(where, p.expected(), x)
        return x
    if k in ("reals", "pair"):
        if k == "reals" and not isinstance(x, (list, tuple)):
            return np.array([_number(where, p, x)])
        if not isinstance(x, (list, tuple)):
            raise NCSTypeError(where, p.expected(), x)
        if k == "pair" and len(x) != 2:
            raise NCSValueError(where, p.expected(), x)
        if len(x) == 0:
            raise NCSValueError(where, "at least one number", x)
        return np.array([_number(f"{where}[{i}]", p, e) for i, e in enumerate(x)])
    if k == "delay":
        if isinstance(x, bool) or not isinstance(x, (str, int, float)):
            raise NCSTypeError(where, p.expected(), x)
        try:
            return dl.parse(str(x))
        except NCSValueError as exc:
            raise NCSValueError(where, exc.expected, x) from None
    raise AssertionError(k)  # pragma: no cover - KINDS is closed


def check_node(node: str, prm: Mapping[str, Any], source: str = "") -> dict[str, Any]:
    """The given parameters of ``node`` checked and converted; keys the table does not list pass
    through as they are. ``source`` (a file name) prefixes the messages."""
    table = NODES.get(node, {})
    if not isinstance(prm, Mapping):
        raise NCSConfigError(_where(source, node), "a mapping of parameter names to values", prm)
    return {key: (check_value(_where(source, node, key), table[key], x) if key in table else x)
            for key, x in prm.items()}


def _where(source: str, node: str, key: str | None = None) -> str:
    w = node if key is None else f"{node}.{key}"
    return f"{source}: {w}" if source else w


def check_nodes(nodes: Mapping[str, Mapping[str, Any]], source: str = "") -> dict[str, dict[str, Any]]:
    """Every node's parameters checked (:func:`check_node`), and the shared ones (``Ts``, ``h``,
    ``horizon``) checked to agree wherever they are given."""
    out = {node: check_node(node, prm or {}, source) for node, prm in nodes.items()}
    for key, owners in SHARED.items():
        seen = {n: out[n][key] for n in owners if n in out and key in out[n]}
        if len(set(seen.values())) > 1:
            raise NCSConfigError(_where(source, "/".join(seen), key), "the same value in every node that sets it",
                                 ", ".join(f"{n} {x:g}" for n, x in seen.items()))
    return out


def _get(d: dict, node: str, key: str) -> Any:
    return d.get(node, {}).get(key, NODES[node][key].default)


def _shared(d: dict, key: str) -> Any:
    for n in SHARED[key]:
        if key in d.get(n, {}):
            return d[n][key]
    return NODES[SHARED[key][0]][key].default


def loop_from_nodes(nodes: Mapping[str, Mapping[str, Any]], source: str = "") -> tuple[LoopSpec, np.ndarray | None]:
    """The :class:`LoopSpec` the nodes' parameters describe, and the lanes' controller parameters
    ``(L, 5)`` if the controller's gains are given (else None).

    Raises
    ------
    NCSTypeError, NCSValueError, NCSConfigError
        A value of the wrong type or out of range, a custom plant without ``num``/``den``, a
        preset whose ``num``/``den``/``delay`` are given but differ from it, gain lists of
        different lengths, or shared parameters that disagree.
    """
    d = check_nodes(nodes, source)
    pl = d.get("plant", {})
    name = pl.get("plant", NODES["plant"]["plant"].default)
    if name == "custom":
        missing = [k for k in ("num", "den") if k not in pl]
        if missing:
            raise NCSConfigError(_where(source, "plant", missing[0]), "num and den with plant: custom",
                                 "no " + " and no ".join(missing))
        tf = TransferFunction(pl["num"], pl["den"], pl.get("delay", 0.0), "custom")
    else:
        tf = preset(name)
        for key, ref in (("num", tf.num), ("den", tf.den), ("delay", tf.delay)):
            if key in pl:
                given = TransferFunction(pl.get("num", tf.num), pl.get("den", tf.den), pl.get("delay", tf.delay))
                mine = getattr(given, key)
                if np.shape(mine) != np.shape(ref) or not np.allclose(mine, ref, rtol=1e-12, atol=1e-15):
                    raise NCSConfigError(_where(source, "plant", key), f"the preset {name}'s "
                                         f"{np.asarray(ref).tolist()} (or plant: custom)", np.asarray(mine).tolist())
    grid = TimeGrid(_shared(d, "Ts"), _shared(d, "h"), _shared(d, "horizon"))
    arrival = _get(d, "netem", "arrival")

    def law(key):
        x = d.get("netem", {}).get(key)
        return x if x is not None else dl.parse(NODES["netem"][key].default)

    net = NetworkSpec(ChannelSpec(law("delay_sc"), _get(d, "netem", "drop_sc"), _get(d, "netem", "tso_sc"), arrival),
                      ChannelSpec(law("delay_ca"), _get(d, "netem", "drop_ca"), _get(d, "netem", "tso_ca"), arrival))
    band = _get(d, "controller", "band")
    wf = _get(d, "controller", "derivative_filter")
    opts = ControllerOptions(OustaloupOptions(_get(d, "controller", "oustaloup_N"), float(band[0]), float(band[1])),
                             _get(d, "controller", "fractional"), float(wf) if wf else None,
                             _get(d, "controller", "method"))
    loop = LoopSpec(tf, net, grid, _get(d, "controller", "setpoint"),
                    Disturbance(_get(d, "plant", "disturbance_size"), _get(d, "plant", "disturbance_start")),
                    CostSpec(divergence_bound=_get(d, "plant", "divergence_bound")), opts)
    ct = d.get("controller", {})
    gains = [k for k in GAINS if k in ct]
    if not gains:
        return loop, None
    if "kp" not in ct:
        raise NCSConfigError(_where(source, "controller", "kp"), f"kp with {', '.join(gains)}", "no kp")
    cols = {k: ct.get(k, np.array([1.0 if k in ("lambda", "mu") else 0.0])) for k in GAINS}
    L = max(c.size for c in cols.values())
    for k, c in cols.items():
        if c.size not in (1, L):
            longest = max(cols, key=lambda q: cols[q].size)
            raise NCSConfigError(_where(source, "controller", k), f"one value or as many as {longest} ({L})",
                                 f"{c.size} values")
    return loop, np.stack([np.broadcast_to(cols[k], (L,)) for k in GAINS], axis=1).astype(float)
