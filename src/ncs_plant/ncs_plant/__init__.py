"""Plants of the networked loop: rational transfer functions with transport delay."""
from .discrete import DiscretePlant
from .presets import PRESETS, describe, preset
from .simulator import PlantSimulator
from .transfer_function import TransferFunction

__all__ = ["DiscretePlant", "PRESETS", "PlantSimulator", "TransferFunction", "describe", "preset"]
