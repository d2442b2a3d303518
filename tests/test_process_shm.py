"""The last node of a launcher killed by SIGKILL removes the shared-memory files Fast DDS left
(tests/test_lifetimes.py shows it with real nodes; here the rule, on files in a temporary folder)."""
from __future__ import annotations

import os
import subprocess

import pytest

from ncs_core.process import reap_orphaned_shm


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


@pytest.mark.parametrize("parent, removed", [("dead", True), ("alive", False), ("unset", False)],
                         ids=["launcher-dead", "launcher-alive", "not-launched"])
def test_orphaned_files_are_removed_only_when_the_launcher_is_gone(tmp_path, monkeypatch, parent, removed):
    f = tmp_path / "fastrtps_port7400"
    f.write_bytes(b"x")
    other = tmp_path / "fastrtps_notmine"
    other.write_bytes(b"x")
    if parent == "unset":
        monkeypatch.delenv("NCS_PARENT_PID", raising=False)
    else:
        monkeypatch.setenv("NCS_PARENT_PID", str(_dead_pid() if parent == "dead" else os.getpid()))
    got = reap_orphaned_shm({f.name}, wait=0.1, root=tmp_path)
    assert got == ([f.name] if removed else [])
    assert f.exists() is not removed
    assert other.exists()  # a file this process did not map is never touched
