"""PID and fractional-order PI^lambda D^mu controllers realised with Oustaloup filters."""
from .fopid import FOPID, PARAMETER_NAMES, ControllerBank, DiscreteController, OustaloupOptions
from .oustaloup import OustaloupFilter

__all__ = ["FOPID", "PARAMETER_NAMES", "ControllerBank", "DiscreteController", "OustaloupFilter",
           "OustaloupOptions"]
