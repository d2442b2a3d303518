"""ros2msg schema texts for MCAP, built from the installed interface definitions (.msg files)."""
from __future__ import annotations

import re
import sys
from functools import lru_cache
from pathlib import Path

SEP = "=" * 80


def _share_dirs() -> list[Path]:
    import os
    dirs = [Path(sys.prefix) / "share"]
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if p:
            dirs.append(Path(p) / "share")
    return dirs


def _msg_text(pkg: str, name: str) -> str:
    for d in _share_dirs():
        f = d / pkg / "msg" / f"{name}.msg"
        if f.exists():
            return f.read_text()
    raise FileNotFoundError(f"interface definition {pkg}/msg/{name}.msg not found under {_share_dirs()}")


_PRIMS = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
          "int64", "uint64", "string", "wstring"}


def _deps(pkg: str, text: str) -> list[tuple[str, str]]:
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ = re.split(r"\s+", line)[0]
        typ = re.sub(r"\[.*\]$", "", typ)
        typ = re.sub(r"<=\d+$", "", typ)
        if typ in _PRIMS or "=" in line.split()[1] if len(line.split()) > 1 else False:
            continue
        if typ in _PRIMS:
            continue
        if "/" in typ:
            p, n = typ.split("/")[0], typ.split("/")[-1]
        else:
            p, n = pkg, typ
        out.append((p, n))
    return out


@lru_cache(maxsize=None)
def schema(full: str) -> str:
    """``"std_msgs/msg/Float64MultiArray"`` -> the concatenated ros2msg definition."""
    pkg, _, name = full.split("/")
    main = _msg_text(pkg, name)
    seen: list[tuple[str, str]] = []
    todo = _deps(pkg, main)
    while todo:
        dep = todo.pop(0)
        if dep in seen:
            continue
        seen.append(dep)
        todo.extend(_deps(dep[0], _msg_text(*dep)))
    parts = [main.rstrip("\n")]
    for p, n in seen:
        parts += [SEP, f"MSG: {p}/{n}", _msg_text(p, n).rstrip("\n")]
    return "\n".join(parts) + "\n"
