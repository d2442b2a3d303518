"""Exception types. Each says which parameter was wrong, what was expected and what came."""
from __future__ import annotations

from typing import Any


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


class NCSValueError(ValueError):
    """A parameter has the right type but an unacceptable value.

    Parameters
    ----------
    name : str
        The parameter's name as the user spelled it (``"drop_probability"``).
    expected : str
        What would have been accepted (``"a number in [0, 1]"``).
    got : object
        The value that came.
    """

    def __init__(self, name: str, expected: str, got: Any):
        self.name, self.expected, self.got = name, expected, got
        super().__init__(f"{name}: expected {expected}, got {_show(got)}")


class NCSTypeError(TypeError):
    """A parameter has the wrong type."""

    def __init__(self, name: str, expected: str, got: Any):
        self.name, self.expected, self.got = name, expected, got
        super().__init__(f"{name}: expected {expected}, got {type(got).__name__} {_show(got)}")


class NCSConfigError(NCSValueError):
    """A configuration file or mapping is malformed (unknown key, bad structure)."""
