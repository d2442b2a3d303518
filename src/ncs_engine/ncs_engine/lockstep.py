"""The lock-step kernel (``lockstep.c``): four lanes per AVX2 vector for the paper's common case.

It is an accelerator, not a second model: :func:`run` computes exactly what the numba kernel
(:mod:`ncs_engine.kernel`) computes, bit for bit, for the batches :func:`accepts` admits (a
modal plant of one or two states whose modes have equilibria, modal controllers of up to twelve
states, TSO buffers on both paths, no load disturbance, J only, nothing recorded);
``tests/test_lockstep.py`` checks the equality. Anything else, or a machine without a C compiler or AVX2, runs on the numba
kernel, with the same results.

The C source is compiled on first use with the system's C compiler (``$CC`` or ``cc``) and
:data:`FLAGS` (``-ffp-contract=off``: no fused multiply-add, so every operation rounds as numba's
does), into the first writable of :func:`cache_dirs`, named by a digest of source, flags and
compiler. The build goes to a temporary file that is renamed when complete, so a killed or
failed build leaves nothing behind, and processes building at once do not clash.
``NCS_LOCKSTEP=0`` turns the accelerator off.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("lockstep.c")
FLAGS = ("-O3", "-mavx2", "-ffp-contract=off", "-shared", "-fPIC")
#: Lanes per call of the C kernel (one thread's share is split into calls of this size at most).
CALL_LANES = 256
_P = ctypes.c_void_p
_I = ctypes.c_int64


def _has_avx2() -> bool:
    try:
        from llvmlite import binding
        return bool(binding.get_host_cpu_features().get("avx2", False))
    except Exception:  # pragma: no cover - llvmlite always comes with numba
        return False


def cache_dirs() -> list[Path]:
    """Where the built kernel is kept, first writable one wins: ``$NCS_LOCKSTEP_CACHE`` if set,
    else ``__pycache__`` beside the source, else ``$XDG_CACHE_HOME/ncs-testbed``."""
    if os.environ.get("NCS_LOCKSTEP_CACHE"):
        return [Path(os.environ["NCS_LOCKSTEP_CACHE"])]
    dirs = [SOURCE.parent / "__pycache__"]
    try:
        dirs.append(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ncs-testbed")
    except RuntimeError:  # no home directory: only the folder beside the source
        pass
    return dirs


def _compiler() -> tuple[str, str] | None:
    """``(command, its first line of --version)``, or None if there is no working C compiler."""
    cc = os.environ.get("CC", "cc")
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return cc, (out.stdout.splitlines() or [""])[0]


def _build(cc: str, lib: Path) -> bool:
    """Compile into a temporary file beside ``lib``, then rename it: a build that is killed or
    fails leaves nothing behind."""
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".lockstep-", suffix=".so", dir=lib.parent)
        os.close(fd)
    except OSError:
        return False
    try:
        r = subprocess.run([cc, *FLAGS, "-o", tmp, str(SOURCE), "-lm"], capture_output=True, text=True,
                           timeout=300)
        if r.returncode != 0:
            return False
        os.replace(tmp, lib)
        return True
    except (OSError, subprocess.SubprocessError):
        return False
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@functools.lru_cache(maxsize=1)
def library() -> ctypes.CDLL | None:
    """The compiled kernel, building it on first use; None where it cannot be had (then the numba
    kernel runs: ``NCS_LOCKSTEP=0``, no AVX2, no C compiler, or the build failed)."""
    if os.environ.get("NCS_LOCKSTEP", "1") == "0" or not _has_avx2():
        return None
    cc = _compiler()
    if cc is None:
        return None
    tag = hashlib.sha256(SOURCE.read_bytes() + " ".join(FLAGS).encode() + cc[1].encode()).hexdigest()[:16]
    for d in cache_dirs():
        lib = d / f"lockstep-{tag}.so"
        if not lib.exists() and not _build(cc[0], lib):
            continue
        try:
            dll = ctypes.CDLL(str(lib))
        except OSError:
            continue
        fn = dll.ncs_lockstep_run
        fn.argtypes = [_I] + [_P] * 17
        fn.restype = ctypes.c_int
        return dll
    return None


#: Numbers per controller in the kernel's table (lockstep.c, CTL_ROW).
CTL_ROW = 50
#: Controller kinds, as the numba kernel's period loop distinguishes them.
SMALL, DIAGONAL, BIDIAGONAL = 0, 1, 2


def controller_rows(Ad: np.ndarray, Bd: np.ndarray, Cd: np.ndarray,
                    Dd: np.ndarray) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Each (modal, lower bidiagonal) controller as the kernel's :data:`CTL_ROW` numbers (D, the
    diagonal, B and C padded to 12, A[1, 0], the subdiagonal padded to 12) and its kind: every
    one :data:`SMALL` when the batch's controllers have at most two states, else
    :data:`DIAGONAL` or :data:`BIDIAGONAL` each (the numba kernel's three loops, whose sums run in
    different orders), and the batch's number of controller states. None if they have more than
    twelve states."""
    n_ctl, nc = Bd.shape
    if nc > 12:
        return None
    rows = np.zeros((n_ctl, CTL_ROW))
    rows[:, 0] = Dd
    idx = np.arange(nc)
    rows[:, 1:1 + nc] = Ad[:, idx, idx]
    rows[:, 13:13 + nc] = Bd
    rows[:, 25:25 + nc] = Cd
    if nc > 1:
        rows[:, 37] = Ad[:, 1, 0]
        rows[:, 39:38 + nc] = Ad[:, idx[1:], idx[:-1]]
    if nc <= 2:
        return rows, np.full(n_ctl, SMALL), nc
    diagonal = np.all(rows[:, 39:38 + nc] == 0.0, axis=1)
    return rows, np.where(diagonal, DIAGONAL, BIDIAGONAL), nc


def accepts(plant, pr, grid, sc, ca, dist_tick: int, full: bool, record: bool, c_modal: np.ndarray) -> bool:
    """Whether the lock-step kernel covers this batch (module docstring)."""
    nx = pr.Pm.shape[0]
    return (nx in (1, 2) and bool(plant.modal) and pr.Mres == 0.0 and bool(np.all(c_modal))
            and sc.tso and ca.tso and dist_tick < 0 and not full and not record
            and grid.n_samples < 2**31 - 1 and grid.m < 2**31 - 1)


def run(plant, pr, grid, sc, ca, loop, seeds: np.ndarray, by_seed: np.ndarray, cidx: np.ndarray,
        controllers: tuple[np.ndarray, np.ndarray, int], threads: int, metrics: np.ndarray,
        counts: np.ndarray) -> None:
    """Run every lane on the lock-step kernel; fills ``metrics`` (L x 8) and ``counts`` (L x 2 x 5).

    ``controllers`` is :func:`controller_rows`' answer; lanes of each kind run in their own
    groups of four, in seed order (so that lanes of one seed share a drawn schedule)."""
    ctl_rows, kinds, nc = controllers
    lane_kind = kinds[cidx]
    for kind in np.unique(lane_kind):
        _run_kind(plant, pr, grid, sc, ca, loop, seeds, by_seed[lane_kind[by_seed] == kind], cidx, ctl_rows,
                  int(kind), nc, threads, metrics, counts)


def _run_kind(plant, pr, grid, sc, ca, loop, seeds, by_seed, cidx, ctl_rows, kind, nc, threads, metrics, counts):
    lib = library()
    assert lib is not None
    m, K = grid.m, grid.n_samples
    nx = pr.Pm.shape[0]
    c = loop.cost
    ip = np.array([m, K, plant.d, nx == 2, kind, c.isco_signal == "applied",
                   sc.drop_threshold, sc.stream, sc.exclusive, sc.qtable.shape[0] - 1, sc.trace.shape[0],
                   ca.drop_threshold, ca.stream, ca.exclusive, ca.qtable.shape[0] - 1, ca.trace.shape[0], nc],
                  dtype=np.int64)
    dp = np.array([grid.h, grid.Ts, float(loop.setpoint), c.divergence_bound, c.penalty, c.w1, c.w2,
                   float(plant.D), pr.W0ab, pr.W1ab])
    sp = np.zeros((2, 8))
    for j in range(nx):
        sp[j] = (plant.C[j], pr.CP[0, j], pr.MP[j], pr.Xeq[j], pr.W0P[j], pr.W1P[j], pr.Pm[j, j], pr.Sab_m[j])
    CP = np.zeros((m, 2))
    CP[:, :nx] = pr.CP
    rows = np.zeros((m + 1, 8))
    rows[:, 0] = pr.CYoff[:, 0]
    rows[:, 1] = pr.Moff
    rows[:, 2] = pr.W0off
    rows[:, 3] = pr.W1off
    rows[:, 4:4 + nx] = pr.Send[:, :nx]
    keep = [ip, dp, sp, np.ascontiguousarray(pr.CYab, dtype=float), np.ascontiguousarray(pr.CYoff, dtype=float),
            CP, rows, np.ascontiguousarray(ctl_rows), sc.qtable, sc.trace if sc.trace.size else np.zeros(1),
            ca.qtable, ca.trace if ca.trace.size else np.zeros(1)]
    order = np.ascontiguousarray(by_seed, dtype=np.int64)
    seeds = np.ascontiguousarray(seeds, dtype=np.int64)
    cidx = np.ascontiguousarray(cidx, dtype=np.int64)
    L = order.size
    n_parts = max(1, min(threads, -(-L // 16)))
    bounds = np.linspace(0, L, n_parts + 1).astype(int)
    calls = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        calls += [(s, min(s + CALL_LANES, b)) for s in range(a, b, CALL_LANES)]
    ptr = [x.ctypes.data for x in keep]

    def call(part: tuple[int, int]) -> int:
        a, b = part
        return lib.ncs_lockstep_run(b - a, order[a:].ctypes.data, seeds.ctypes.data, cidx.ctypes.data,
                                    *ptr, metrics.ctypes.data, counts.ctypes.data)

    if n_parts == 1:
        status = [call(p) for p in calls]
    else:
        per = -(-len(calls) // n_parts)
        groups = [calls[i:i + per] for i in range(0, len(calls), per)]
        with ThreadPoolExecutor(len(groups)) as ex:
            status = [s for g in ex.map(lambda g: [call(p) for p in g], groups) for s in g]
    if any(s != 0 for s in status):
        raise MemoryError("the lock-step kernel could not allocate its work buffers")
