"""Shared core of the NCS testbed.

Everything here is plain Python/numpy and knows nothing of ROS 2: errors and
argument validation used by every model package, the deterministic random
streams that drive the network channels, and the time grid that both runtimes
share.
"""
from .errors import NCSConfigError, NCSTypeError, NCSValueError
from .grid import TimeGrid

__all__ = ["NCSConfigError", "NCSTypeError", "NCSValueError", "TimeGrid"]
