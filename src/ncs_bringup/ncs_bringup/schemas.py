"""ros2msg schema texts for MCAP, built from the installed interface definitions (.msg files).

The text is what ``ros2 bag record`` stores: the type's own definition, then every type it uses
(depth first, each once) after a line of 80 ``=`` and ``MSG: pkg/Name``. Definitions are looked
up in the ``share/`` folder of every prefix in ``AMENT_PREFIX_PATH`` and of this Python's prefix
(where the set-up installs the wheels' and the project's interface packages).
"""
from __future__ import annotations

import os
import re
import sys
from functools import lru_cache
from pathlib import Path

SEP = "=" * 80

_PRIMS = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
          "int64", "uint64", "string", "wstring"}


def _share_dirs() -> list[Path]:
    dirs = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return dirs + [Path(sys.prefix) / "share"]


def _msg_text(pkg: str, name: str) -> str:
    for d in _share_dirs():
        f = d / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            return f.read_text()
    raise FileNotFoundError(f"interface definition {pkg}/msg/{name}.msg not found under "
                            f"{', '.join(map(str, _share_dirs()))}")


def _deps(pkg: str, text: str) -> list[tuple[str, str]]:
    """The message types a definition uses, in order (constants and primitive fields skipped)."""
    out = []
    for line in text.splitlines():
        words = line.split("#", 1)[0].split()
        if len(words) < 2 or "=" in words[1] or "=" in words[0]:
            continue                              # blank, comment, or a constant (``uint8 OK=0``)
        typ = re.sub(r"(<=\d+)?(\[[^\]]*\])?$", "", words[0])
        typ = re.sub(r"<=\d+$", "", typ)          # bounded string
        if typ in _PRIMS:
            continue
        if "/" in typ:
            parts = typ.split("/")
            out.append((parts[0], parts[-1]))
        elif typ == "Header":
            out.append(("std_msgs", "Header"))
        else:
            out.append((pkg, typ))
    return out


@lru_cache(maxsize=None)
def schema(full: str) -> str:
    """``"std_msgs/msg/Header"`` -> its concatenated ros2msg definition."""
    pkg, _, name = full.split("/")
    main = _msg_text(pkg, name)
    seen: list[tuple[str, str]] = []
    todo = _deps(pkg, main)
    while todo:
        dep = todo.pop(0)
        if dep in seen:
            continue
        seen.append(dep)
        todo = _deps(dep[0], _msg_text(*dep)) + todo
    parts = [main.rstrip("\n")]
    for p, n in seen:
        parts += [SEP, f"MSG: {p}/{n}", _msg_text(p, n).rstrip("\n")]
    return "\n".join(parts) + "\n"
