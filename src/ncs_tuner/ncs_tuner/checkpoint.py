"""Atomic per-generation checkpoints: never half written, refused when they do not match the run."""
from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import numpy as np

from ncs_core.errors import NCSValueError
from ncs_core.fileio import atomic_write


class CheckpointError(NCSValueError):
    """A checkpoint is corrupt or belongs to another run (the message names the file)."""

    describes = True


def config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def save(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write ``arrays`` and ``meta`` to ``path`` atomically (temporary file, fsync, rename)."""
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    atomic_write(path, buf.getvalue())


def load(path: str | Path, expect_hash: str) -> tuple[dict[str, np.ndarray], dict]:
    """Read a checkpoint; raise :class:`CheckpointError` if corrupt or written for another run."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(bytes(arrays.pop("__meta__")).decode())
    except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes numpy or zipfile raise
        raise CheckpointError(f"checkpoint {path}", "a readable checkpoint written by ncs tune (delete it, or "
                              "pass --fresh, to start this run over)",
                              f"a damaged file ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("config_hash") != expect_hash:
        got = meta.get("config_hash") if isinstance(meta, dict) else None
        raise CheckpointError(f"checkpoint {path}", f"one written for this run (config hash {expect_hash}; another "
                              "run's settings? --fresh starts over)", f"config hash {got}")
    return arrays, meta
