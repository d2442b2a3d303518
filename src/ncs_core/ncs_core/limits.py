"""Stated limits on what one command may ask of the machine, checked before any of it is done.

Two budgets, each overridable by an environment variable:

* memory: :func:`max_memory` bytes for the arrays a computation needs at once (default: half of
  the machine's physical memory, at most 16 GiB; ``NCS_MAX_MEMORY``, e.g. ``8G`` or ``500M``);
* work: :func:`max_ticks` plant ticks (steps of the plant's internal grid ``h``, summed over every
  episode) for one command (default 1e12, about an hour on one core of the machine the project is
  measured on; ``NCS_MAX_TICKS``).

A request over a limit is refused with :class:`~ncs_core.errors.NCSResourceError`, whose message
gives the estimate, the limit and what to change.
"""
from __future__ import annotations

import os

from .errors import NCSResourceError, NCSValueError

DEFAULT_MAX_TICKS = 1e12
DEFAULT_MAX_MEMORY_CAP = 16 * 2**30
_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def fmt_bytes(n: float) -> str:
    """``n`` bytes as ``12.3 GiB`` (binary units)."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} B"


def _physical_memory() -> int:
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 8 * 2**30


def _env_number(var: str, units: bool) -> float | None:
    text = os.environ.get(var, "").strip()
    if not text:
        return None
    mult = 1
    if units and text[-1:].upper() in _UNITS and not text[-1:].isdigit():
        mult = _UNITS[text[-1].upper()]
        text = text[:-1]
        if text[-1:].upper() == "I":  # "8Gi"
            text = text[:-1]
    try:
        x = float(text) * mult
    except ValueError:
        x = float("nan")
    if not x > 0:
        raise NCSValueError(var, "a positive number" + (" of bytes (e.g. 8G)" if units else ""),
                            os.environ[var])
    return x


def max_memory() -> float:
    """Bytes one computation may hold at once (``NCS_MAX_MEMORY`` or half the physical memory,
    at most 16 GiB)."""
    env = _env_number("NCS_MAX_MEMORY", units=True)
    return env if env is not None else float(min(_physical_memory() // 2, DEFAULT_MAX_MEMORY_CAP))


def max_ticks() -> float:
    """Plant ticks one command may run (``NCS_MAX_TICKS`` or 1e12)."""
    env = _env_number("NCS_MAX_TICKS", units=False)
    return env if env is not None else DEFAULT_MAX_TICKS


def check_memory(what: str, nbytes: float, hint: str = "") -> None:
    """Refuse ``what`` if its estimated ``nbytes`` exceed :func:`max_memory`."""
    limit = max_memory()
    if nbytes > limit:
        raise NCSResourceError(what, f"at most {fmt_bytes(limit)} of memory (NCS_MAX_MEMORY)"
                                     + (f"; {hint}" if hint else ""), f"an estimated {fmt_bytes(nbytes)}")


def check_ticks(what: str, ticks: float, hint: str = "") -> None:
    """Refuse ``what`` if its ``ticks`` (plant steps over every episode) exceed :func:`max_ticks`."""
    limit = max_ticks()
    if ticks > limit:
        raise NCSResourceError(what, f"at most {limit:.3g} plant ticks (NCS_MAX_TICKS)"
                                     + (f"; {hint}" if hint else ""), f"{ticks:.3g} plant ticks")
