"""The paper's plants (``shared/seed/paper_tables.yaml``, ``plants``), by name."""
from __future__ import annotations

from .transfer_function import TransferFunction

_SPECS = {
    # name: (num factors, den factors, delay, description)
    "P1": ([1.0], [[1.0, -1.0]], 0.2, "FODUP e^{-0.2s}/(s-1), eq. (7)"),
    "P2_full": ([1.0], [[5.0, -1.0], [2.0, 1.0], [0.5, 1.0]], 0.5,
                "unstable 3rd order e^{-0.5s}/((5s-1)(2s+1)(0.5s+1)), eq. (8)"),
    "P2": ([1.0], [[5.0, -1.0], [2.07, 1.0]], 0.939, "SODUP e^{-0.939s}/((5s-1)(2.07s+1)), eq. (9)"),
    "lag_dominated": ([1.0], [[1.0, 1.0], [0.1, 1.0], [0.01, 1.0], [0.001, 1.0]], 0.0,
                      "lag-dominated 1/((s+1)(0.1s+1)(0.01s+1)(0.001s+1)), eq. (15)"),
    "delay_dominated": ([1.0], [[0.05, 1.0], [0.05, 1.0]], 1.0, "delay-dominated e^{-s}/(0.05s+1)^2, eq. (16)"),
}

PRESETS = tuple(_SPECS)


def preset(name: str) -> TransferFunction:
    """Return the paper plant ``name`` (one of :data:`PRESETS`)."""
    if name not in _SPECS:
        from ncs_core.errors import NCSValueError
        raise NCSValueError("plant", "one of " + ", ".join(PRESETS), name)
    num, den, delay, _ = _SPECS[name]
    return TransferFunction.from_factors(num, den, delay, name=name)


def describe(name: str) -> str:
    return _SPECS[name][3]
