"""numba's cache sees only a function's own file: each module whose compiled code calls another
file's carries a digest of those files, so that a change in a callee changes the caller's cache key."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from ncs_core import compiled


@pytest.mark.parametrize("module", sorted(compiled.CALLEES))
def test_callee_digest_is_current(module):
    assert compiled.recorded_digest(module) == compiled.callee_digest(module), (
        f"{module}: a compiled callee changed; run .venv/bin/python scripts/restamp_compiled.py "
        "so that numba's cache of this module is not reused with the callee's old code")


def _jit_kind(dec: ast.expr) -> str | None:
    """"cached" for ``@njit(cache=True, ...)``, "jit" for another njit decorator, else None."""
    call = dec if isinstance(dec, ast.Call) else None
    func = call.func if call else dec
    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
    if name != "njit":
        return None
    cached = call is not None and any(k.arg == "cache" and getattr(k.value, "value", False) is True
                                      for k in call.keywords)
    return "cached" if cached else "jit"


def _compiled_modules() -> dict[str, set[str]]:
    """Every module under src/ with compiled (njit) code -> the modules it imports that also have some."""
    root = Path(__file__).resolve().parents[1] / "src"
    found: dict[str, tuple[str, str]] = {}
    for path in root.glob("ncs_*/ncs_*/*.py"):
        text = path.read_text()
        kinds = {_jit_kind(d) for node in ast.walk(ast.parse(text)) if isinstance(node, ast.FunctionDef)
                 for d in node.decorator_list} - {None}
        if kinds:
            found[f"{path.parent.name}.{path.stem}"] = (text, "cached" if "cached" in kinds else "")
    deps: dict[str, set[str]] = {}
    for name, (text, _) in found.items():
        pkg = name.split(".")[0]
        imported = set()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ImportFrom) and node.module is not None:
                mod = f"{pkg}.{node.module}" if node.level else node.module
                imported |= {mod} | {f"{mod}.{a.name}" for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level:  # from . import x
                imported |= {f"{pkg}.{a.name}" for a in node.names}
        deps[name] = {m for m in imported if m in found and m != name}
    return {name: deps[name] for name, (_, kind) in found.items() if kind == "cached"}


def test_every_cross_file_caller_is_listed():
    """Each module with cached compiled code that imports another module with compiled code lists
    it (and what that one calls) in :data:`ncs_core.compiled.CALLEES`."""
    cached = _compiled_modules()
    assert "ncs_engine.kernel" in cached and "ncs_netem.channel" in cached["ncs_engine.kernel"]
    for caller, callees in cached.items():
        closure, todo = set(), list(callees)
        while todo:
            c = todo.pop()
            if c not in closure:
                closure.add(c)
                todo.extend(cached.get(c, ()))
        assert closure <= set(compiled.CALLEES.get(caller, ())), (caller, sorted(closure))


def test_restamp_writes_the_digest(tmp_path, monkeypatch):
    pkg = tmp_path / "stamp_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "callee.py").write_text("X = 1\n")
    (pkg / "caller.py").write_text('"""doc"""\nCALLEES_SHA256 = ""\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(compiled.CALLEES, "stamp_pkg.caller", ("stamp_pkg.callee",))
    assert compiled.recorded_digest("stamp_pkg.caller") == ""
    assert compiled.restamp("stamp_pkg.caller") and not compiled.restamp("stamp_pkg.caller")
    first = compiled.recorded_digest("stamp_pkg.caller")
    assert first == compiled.callee_digest("stamp_pkg.caller")
    (pkg / "callee.py").write_text("X = 2\n")
    assert compiled.callee_digest("stamp_pkg.caller") != first
    assert not list(pkg.glob("*.tmp"))
