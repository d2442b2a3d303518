"""How the loop's data travel as ROS 2 messages (std_msgs/Float64MultiArray, std_msgs/String).

Every data message is a ``std_msgs/msg/Float64MultiArray`` whose first dimension is a 2-element
header ``[index, t]`` (the first sampling instant ``k`` it covers and its simulated time in
seconds), followed by the payload as further dimensions. A message covers a block of ``B``
sampling periods (the episode's ``block``; 1 by default, the last block of an episode may be
shorter):

================  ============================================  ===================================
topic             payload dims                                   meaning
================  ============================================  ===================================
``sensor``        ``instants (B)`` x ``lanes (L)``               y of every lane at instants k ..
``command``       ``instants (B)`` x ``lanes (L)``               u of every lane at instants k ..
``sc_delivered``  ``field (4: lane, stamp, tick, value)`` x n     accepted measurement packets
``ca_delivered``  ``field (4)`` x n                              accepted command packets
``plant_ticks``   ``lanes (L)`` x ``ticks (m per period)``       y at every plant tick from period k
================  ============================================  ===================================

The last ``plant_ticks`` message (index ``K``, one tick) holds the final sample.

Control messages (``episode``, ``ack``, ``go``, ``done``) are ``std_msgs/msg/String`` holding JSON.
Only ROS nodes import this module (it needs std_msgs); the models never do.
"""
from __future__ import annotations

import json

import numpy as np

HEADER = 2


def encode(index: int, t: float, payload: np.ndarray, labels: tuple[str, ...]):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    payload = np.ascontiguousarray(payload, dtype=np.float64)
    msg = Float64MultiArray()
    dims = [MultiArrayDimension(label="header", size=HEADER, stride=HEADER + payload.size)]
    stride = payload.size
    for lab, n in zip(labels, payload.shape):
        dims.append(MultiArrayDimension(label=lab, size=int(n), stride=int(stride)))
        stride = stride // max(int(n), 1) if n else 0
    msg.layout.dim = dims
    import array
    buf = np.concatenate([[float(index), float(t)], payload.ravel()])
    msg.data = array.array("d", buf.tobytes())
    return msg


def decode(msg) -> tuple[int, float, np.ndarray]:
    """``(index, t, payload)`` with the payload reshaped to its dims."""
    data = np.asarray(msg.data, dtype=np.float64)
    shape = tuple(int(d.size) for d in msg.layout.dim[1:])
    return int(data[0]), float(data[1]), data[HEADER:].reshape(shape)


def decode_cdr(data: bytes) -> tuple[int, float, np.ndarray]:
    """:func:`decode` straight from a ``Float64MultiArray``'s serialized CDR bytes (as a recording
    holds them), without building the message: the layout's sizes, then the doubles as one numpy
    view. Little- and big-endian CDR (OMG DDS-XTypes, plain CDR encapsulation) are both read."""
    buf, end, sizes, n, pos = _cdr_layout(data)
    flat = np.frombuffer(buf, dtype=end + "f8", count=n, offset=pos).astype(np.float64)
    return int(flat[0]), float(flat[1]), flat[HEADER:].reshape(tuple(sizes[1:]))


def stamp_cdr(data: bytes) -> tuple[int, float]:
    """The ``(index, t)`` header of a serialized ``Float64MultiArray`` (cheaper than
    :func:`decode_cdr`: no payload)."""
    import struct
    buf, end, _sizes, _n, pos = _cdr_layout(data)
    k, t = struct.unpack_from(end + "dd", buf, pos)
    return int(k), t


def _cdr_layout(data: bytes):
    """Parse a serialized Float64MultiArray up to its doubles: (buffer, byte order, dim sizes,
    number of doubles, offset of the first double)."""
    import math
    import struct
    buf = memoryview(data)
    if len(buf) < 8 or buf[0] != 0 or buf[1] not in (0, 1):
        raise ValueError(f"Float64MultiArray CDR: expected a CDR encapsulation header, got {bytes(buf[:4])!r}")
    end = "<" if buf[1] == 1 else ">"
    unpack = struct.Struct(end + "I").unpack_from
    pos = 4                                   # offsets below are from the header's end: pos - 4
    (n_dims,) = unpack(buf, pos)
    pos += 4
    sizes = []
    for _ in range(n_dims):
        (label_len,) = unpack(buf, pos)       # counts the label's NUL
        pos += 4 + label_len
        pos += -(pos - 4) % 4
        size, _stride = struct.unpack_from(end + "II", buf, pos)
        sizes.append(size)
        pos += 8
    pos += 4                                  # data_offset (aligned: every field so far is 4-aligned)
    (n,) = unpack(buf, pos)
    pos += 4
    pos += -(pos - 4) % 8
    if pos + 8 * n > len(buf) or not sizes or sizes[0] != HEADER or HEADER + math.prod(sizes[1:]) != n:
        raise ValueError(f"Float64MultiArray CDR: layout {sizes} does not match {n} doubles in {len(buf)} bytes")
    return buf, end, sizes, n, pos


def control(obj: dict):
    from std_msgs.msg import String
    return String(data=json.dumps(obj))


def uncontrol(msg) -> dict:
    return json.loads(msg.data)
