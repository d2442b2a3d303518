"""Keeping numba's on-disk cache honest across modules.

numba's cache (``@njit(cache=True)``) is keyed on the source file of the cached function only.
A compiled function that calls compiled functions of *another* file keeps running their old
machine code after that file changes, until its own file changes too: after an edit, or after an
upgrade that leaves ``__pycache__`` in place. So each such module carries ``CALLEES_SHA256``, a
digest of the files it calls into; when a callee changes, the digest must be renewed
(``python scripts/restamp_compiled.py``), which changes the caller's file and with it the cache
key. ``tests/test_compiled_cache.py`` fails until that is done.
"""
from __future__ import annotations

import hashlib
import importlib.util
import re
from pathlib import Path

#: Module with cached compiled code -> the modules its compiled code calls (transitively).
CALLEES: dict[str, tuple[str, ...]] = {
    "ncs_netem.channel": ("ncs_netem.rng",),
    "ncs_engine.kernel": ("ncs_netem.channel", "ncs_netem.rng"),
}
STAMP_LINE = re.compile(r'^CALLEES_SHA256 = "([0-9a-f]*)"$', re.MULTILINE)


def source_file(module: str) -> Path:
    """The source file of ``module``, found without importing it."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"{module}: expected an importable module with a source file, got none")
    return Path(spec.origin)


def callee_digest(module: str) -> str:
    """SHA-256 over the sources of the compiled callees of ``module`` (:data:`CALLEES`)."""
    h = hashlib.sha256()
    for callee in CALLEES[module]:
        h.update(hashlib.sha256(source_file(callee).read_bytes()).digest())
    return h.hexdigest()


def recorded_digest(module: str) -> str | None:
    """The ``CALLEES_SHA256`` written in ``module``'s source, or None if it has none."""
    m = STAMP_LINE.search(source_file(module).read_text())
    return m.group(1) if m else None


def restamp(module: str) -> bool:
    """Write the current digest into ``module``'s source; returns whether it changed."""
    path = source_file(module)
    text = path.read_text()
    new = STAMP_LINE.sub(f'CALLEES_SHA256 = "{callee_digest(module)}"', text, count=1)
    if new == text:
        return False
    from .fileio import atomic_write
    atomic_write(path, new)
    return True
