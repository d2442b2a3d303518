"""``ncs_interfaces/LaneBlock``: many lanes x a block of rows (sampling instants or plant ticks)."""
from __future__ import annotations

import array

import numpy as np

from ncs_core.errors import NCSValueError

from .stamps import time_msg


def encode(first: int, row_ns: int, data: np.ndarray, origin: np.ndarray | None = None, msg=None):
    """A LaneBlock of ``data`` (rows x lanes) whose first row is row ``first``, rows ``row_ns``
    apart (stamp = first x row_ns); ``origin`` (rows x lanes sampling indices) optional."""
    from ncs_interfaces.msg import LaneBlock
    data = np.ascontiguousarray(data, dtype=np.float64)
    msg = msg or LaneBlock()
    time_msg(first * row_ns, msg.header.stamp)
    msg.first = int(first)
    msg.row_period = row_ns * 1e-9
    msg.rows, msg.lanes = int(data.shape[0]), int(data.shape[1])
    msg.data = array.array("d", data.tobytes())
    if origin is not None:
        msg.origin = array.array("q", np.ascontiguousarray(origin, dtype=np.int64).tobytes())
    return msg


def decode(msg, lanes: int | None = None) -> tuple[int, np.ndarray, np.ndarray | None]:
    """``(first, data (rows x lanes), origin or None)``; a block of the wrong shape is refused."""
    rows, L = int(msg.rows), int(msg.lanes)
    data = np.frombuffer(msg.data, dtype=np.float64) if len(msg.data) else np.zeros(0)
    if data.size != rows * L or (lanes is not None and L != lanes):
        raise NCSValueError("LaneBlock", f"rows x lanes values ({rows} x {lanes if lanes is not None else L})",
                            f"{data.size} values of {L} lanes")
    origin = None
    if len(msg.origin):
        origin = np.frombuffer(msg.origin, dtype=np.int64).reshape(rows, L)
    return int(msg.first), data.reshape(rows, L), origin
