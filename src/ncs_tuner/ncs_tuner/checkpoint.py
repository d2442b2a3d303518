"""Atomic per-generation checkpoints: never half written, refused when they do not match the run."""
from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from ncs_core.errors import NCSValueError


class CheckpointError(NCSValueError):
    """A checkpoint is corrupt or belongs to another run."""


def config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def save(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write ``arrays`` and ``meta`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(buf.getvalue())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load(path: str | Path, expect_hash: str) -> tuple[dict[str, np.ndarray], dict]:
    """Read a checkpoint; raise :class:`CheckpointError` if corrupt or written for another run."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(bytes(arrays.pop("__meta__")).decode())
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError) as exc:
        raise CheckpointError("checkpoint", f"a readable checkpoint written by ncs tune ({path})",
                              f"a corrupt file ({type(exc).__name__}: {exc})") from None
    if meta.get("config_hash") != expect_hash:
        raise CheckpointError("checkpoint", f"one written for this run (config hash {expect_hash})",
                              f"{path} with config hash {meta.get('config_hash')}")
    return arrays, meta
