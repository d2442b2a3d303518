"""Network channels of the loop: random delay, loss, and the time-stamp ordered receive buffer."""
from . import delay
from .channel import COUNT_FIELDS, ChannelSpec, NetworkSpec, PathArrays, PathSchedule, path_arrays, schedule
from .delay import (Constant, DelayDistribution, Exponential, Gamma, LogNormal, Trace, TruncNormal, Uniform,
                    Weibull)

__all__ = ["COUNT_FIELDS", "ChannelSpec", "Constant", "DelayDistribution", "Exponential", "Gamma", "LogNormal",
           "NetworkSpec", "PathArrays", "PathSchedule", "Trace", "TruncNormal", "Uniform", "Weibull", "delay",
           "path_arrays", "schedule"]
