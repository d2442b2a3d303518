"""Deterministic random streams for the network channels.

Each (seed, stream) pair owns an independent xoshiro256+ generator (Blackman & Vigna,
"Scrambled linear pseudorandom number generators", 2018) whose state is filled by
SplitMix64 from ``seed`` and ``stream``. Packet ``i`` of a path consumes draw ``i + 1`` of
its stream (draw 0 chooses a replay offset), so a packet's fate depends only on
(seed, stream, i): never on the batch it ran in, its lane position, or the runtime.

The functions are compiled with numba and are also valid plain Python (``.py_func``), which
is what the pure-Python reference loop and the tests use to check the two agree bit for bit.
"""
from __future__ import annotations

import numpy as np
from numba import njit

U64 = np.uint64
_GOLDEN = U64(0x9E3779B97F4A7C15)
_M1 = U64(0xBF58476D1CE4E5B9)
_M2 = U64(0x94D049BB133111EB)
_STREAM = U64(0xD1B54A32D192ED03)
TWO32 = 4294967296.0

#: Stream ids of the two paths of the loop.
STREAM_SC = 1
STREAM_CA = 2


@njit(cache=True)
def splitmix64(x):
    """One SplitMix64 output for state ``x`` (already advanced)."""
    z = x
    z = (z ^ (z >> U64(30))) * _M1
    z = (z ^ (z >> U64(27))) * _M2
    return z ^ (z >> U64(31))


@njit(cache=True)
def seed_state(seed, stream, state):
    """Fill ``state`` (4 x uint64) for (seed, stream)."""
    x = U64(seed) ^ (U64(stream) * _STREAM)
    for i in range(4):
        x = x + _GOLDEN
        state[i] = splitmix64(x)
    if state[0] == U64(0) and state[1] == U64(0) and state[2] == U64(0) and state[3] == U64(0):
        state[0] = U64(1)


@njit(cache=True)
def next_u64(state):
    """Advance xoshiro256+ and return its 64-bit output."""
    s0, s1, s2, s3 = state[0], state[1], state[2], state[3]
    r = s0 + s3
    t = s1 << U64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = (s3 << U64(45)) | (s3 >> U64(19))
    state[0], state[1], state[2], state[3] = s0, s1, s2, s3
    return r
