"""Process lifetimes: nothing the project starts outlives the command that started it.

Plain process plumbing, used by the testbed's launcher and nodes and by the study's workers
(this module knows nothing of ROS 2):

* :func:`die_with_parent`: the kernel sends this process a signal when its parent dies
  (``PR_SET_PDEATHSIG``), so a launcher killed with SIGKILL still takes its children with it;
* :func:`private_dir`: a per-user runtime folder created ``0700`` and checked to be ours, for
  files that must not be shared with, or pre-created by, another user;
* :func:`shm_snapshot` / :func:`clean_shm`: shared-memory segments (``/dev/shm``) that processes
  of a run created and left behind when they were killed, removed once no live process maps or
  holds them;
* :func:`loopback_ok`: whether this network namespace can send to itself on an address (a DDS
  participant whose interfaces are all down waits forever and says so only in a log line).
"""
from __future__ import annotations

import os
import signal
import socket
import stat
import sys
import time
from pathlib import Path

from .errors import NCSRuntimeError

PR_SET_PDEATHSIG = 1

#: Exit codes of a command ended by a signal, as a shell reports them (128 + the signal number).
EXIT_SIGINT = 128 + int(signal.SIGINT)
EXIT_SIGTERM = 128 + int(signal.SIGTERM)


def die_with_parent(parent: int | None = None, sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux only).

    Parameters
    ----------
    parent : int, optional
        The parent's pid as the parent knew it. If the process's parent is already another
        process (the parent died before the request), ``sig`` is sent at once. Default: the
        current parent.
    sig : int
        The signal to receive (SIGTERM by default: the process can stop cleanly).

    Returns
    -------
    bool
        Whether the request was made (False off Linux or without ``prctl``).
    """
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    parent = os.getppid() if parent is None else int(parent)
    try:
        if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent:
        os.kill(os.getpid(), sig)
    return True


def die_with_launcher(variable: str = "NCS_PARENT_PID") -> bool:
    """:func:`die_with_parent` for a process started by the project's launcher, which names
    itself in the environment variable ``variable``; nothing where the variable is not set (a
    node started by hand). Returns whether the request was made."""
    pid = os.environ.get(variable, "")
    return die_with_parent(int(pid)) if pid.isdigit() else False


def private_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and its parents) if needed, mode ``0700``, and check that it is a folder
    of this user that nobody else can write to.

    Raises
    ------
    NCSRuntimeError
        If the path exists as a file, belongs to another user, or is writable by others.
    """
    p = Path(path)
    try:
        p.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(p)
    except OSError as exc:
        raise NCSRuntimeError(f"runtime folder {p}: expected a folder this user can create, got {exc.strerror}") \
            from None
    if not stat.S_ISDIR(st.st_mode):
        raise NCSRuntimeError(f"runtime folder {p}: expected a folder, got another kind of file")
    if st.st_uid != os.geteuid():
        raise NCSRuntimeError(f"runtime folder {p}: expected a folder of uid {os.geteuid()}, got one of uid "
                              f"{st.st_uid} (another user created it first)")
    if st.st_mode & 0o022:
        os.chmod(p, 0o700)
    return p


def runtime_root() -> Path:
    """This user's runtime folder for the project: ``$XDG_RUNTIME_DIR/ncs`` where the session
    has one, else ``$TMPDIR/ncs-<uid>`` (``/tmp`` by default); created private."""
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and os.path.isdir(xdg):
        return private_dir(Path(xdg) / "ncs")
    return private_dir(Path(os.environ.get("TMPDIR", "/tmp")) / f"ncs-{os.geteuid()}")


SHM = Path("/dev/shm")
#: Name prefixes of Fast DDS's shared-memory files (segments, port queues, their locks).
SHM_PREFIXES = ("fastrtps_", "fast_datasharing_", "sem.fastrtps_", "sem.fast_datasharing_")


def shm_snapshot(root: Path = SHM) -> set[str]:
    """Names of the DDS shared-memory files present now (empty where there is no ``/dev/shm``)."""
    try:
        return {n for n in os.listdir(root) if n.startswith(SHM_PREFIXES)}
    except OSError:
        return set()


def _in_use(root: Path, exclude: frozenset = frozenset()) -> set[str]:
    """Names under ``root`` that a live process (other than the pids in ``exclude``) maps or holds
    open (from ``/proc``)."""
    used: set[str] = set()
    prefix = str(root) + "/"
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) in exclude:
            continue
        try:
            with open(f"/proc/{pid}/maps", "rb") as f:
                for line in f:
                    i = line.find(prefix.encode())
                    if i >= 0:
                        used.add(line[i + len(prefix):].split()[0].decode(errors="replace"))
        except OSError:
            pass
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                try:
                    target = os.readlink(f"/proc/{pid}/fd/{fd}")
                except OSError:
                    continue
                if target.startswith(prefix):
                    used.add(target[len(prefix):])
        except OSError:
            pass
    return used


def clean_shm(before: set[str], root: Path = SHM) -> list[str]:
    """Remove the DDS shared-memory files that appeared since ``before`` (a :func:`shm_snapshot`)
    and that no live process maps or holds open: what killed processes of a run left behind.
    Files that were there before the run, or are still in use, are left alone. Returns the
    names removed."""
    new = shm_snapshot(root) - set(before)
    if not new:
        return []
    return _unlink_unused(new, root)


def _unlink_unused(names: set[str], root: Path, exclude: frozenset = frozenset()) -> list[str]:
    """Remove the files ``names`` under ``root`` that no live process (but ``exclude``) maps or
    holds open; returns the names removed."""
    used = _in_use(root, exclude)
    removed = []
    for name in sorted(set(names) - used):
        try:
            os.unlink(root / name)
            removed.append(name)
        except OSError:  # gone meanwhile, or not ours to remove: left as it is
            pass
    return removed


def mapped_shm(root: Path = SHM) -> set[str]:
    """The DDS shared-memory files this process maps now (its own and its peers' segments)."""
    prefix = str(root) + "/"
    try:
        lines = Path("/proc/self/maps").read_text(errors="replace").splitlines()
    except OSError:
        return set()
    names = {ln.split(prefix, 1)[1].split()[0] for ln in lines if prefix in ln}
    return {n for n in names if n.startswith(SHM_PREFIXES)}


def _siblings(variable: str, value: str) -> list[int]:
    """Pids of the other live processes whose environment has ``variable=value``."""
    tag = f"{variable}={value}".encode()
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            if tag in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0"):
                out.append(int(pid))
        except OSError:
            pass
    return out


def reap_orphaned_shm(files: set[str], variable: str = "NCS_PARENT_PID", wait: float = 5.0,
                      root: Path = SHM) -> list[str]:
    """After a launcher died without cleaning up (SIGKILL): the last of its nodes removes the
    DDS shared-memory files in ``files`` (what it mapped, :func:`mapped_shm`) that no other live
    process uses. Fast DDS removes a port file only when the last participant using it closes,
    and nodes that stop together can each see another still open, leaving the files behind.
    Nothing happens while the launcher lives (it cleans up itself), or in every node but the
    one with the highest pid, which waits up to ``wait`` s for its siblings to end."""
    parent = os.environ.get(variable, "")
    if not parent.isdigit() or not files:
        return []
    try:
        os.kill(int(parent), 0)
        return []  # the launcher is alive: it cleans up
    except ProcessLookupError:
        pass
    except OSError:
        return []
    sib = _siblings(variable, parent)
    if any(p > os.getpid() for p in sib):
        return []
    t0 = time.monotonic()
    while _siblings(variable, parent) and time.monotonic() - t0 < wait:
        time.sleep(0.05)
    return _unlink_unused(set(files) & shm_snapshot(root), root, frozenset({os.getpid()}))


def loopback_ok(address: str = "127.0.0.1", timeout: float = 0.5) -> str | None:
    """``None`` if a UDP datagram sent to ``address`` from ``address`` comes back, else the reason.

    Only ``address`` itself is ever sent to: this checks that the interface holding it is up (a
    private network namespace whose ``lo`` was not brought up fails here at once, where a DDS
    participant would wait and log "All whitelist interfaces were filtered out")."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(timeout)
            s.bind((address, 0))
            s.sendto(b"ncs", s.getsockname())
            s.recvfrom(16)
    except OSError as exc:
        return f"{address}: {exc.strerror or exc}"
    return None
