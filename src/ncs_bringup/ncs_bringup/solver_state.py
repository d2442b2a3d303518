"""Peek into a tuner checkpoint without loading the run (for orchestration and tests)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def checkpoint_generation(path: str | Path) -> int:
    """Last completed generation recorded in a checkpoint (-1 if unreadable)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return int(json.loads(bytes(z["__meta__"]).decode())["gen"])
    except Exception:
        return -1
