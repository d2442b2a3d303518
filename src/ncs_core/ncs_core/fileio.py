"""Files the project writes and reads back: one writer per output folder, atomic writes, strict JSON.

* :class:`OutputLock`: a run holds ``fcntl.flock`` on ``<folder>/.ncs.lock`` for as long as it
  writes there; a second run on the folder is refused with the holder's pid and command. The
  kernel drops the lock when its process dies, so a lock file left by a killed run is no obstacle.
* :func:`atomic_write`: a temporary file in the same folder, written, fsync'd, renamed over the
  target, and the folder fsync'd, so a reader sees the old file or the new one, never a part;
  on any failure (a full disk, a signal) the temporary file is removed.
* :func:`dump_json` / :func:`load_json`: strict JSON (RFC 8259 has no NaN or infinity): a
  non-finite number is written as ``null`` and listed, with its value, under the top-level key
  ``"non_finite"``, from which :func:`load_json` restores it; a damaged file is refused with its
  name (:class:`~ncs_core.errors.NCSFileError`).
* :func:`check_output_dir`: an output folder is made and probed for writing before a command
  computes anything.
"""
from __future__ import annotations

import errno
import fcntl
import io
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .errors import NCSBusyError, NCSFileError, NCSValueError, one_line

#: Name of the lock file a run holds in its output folder.
LOCK_NAME = ".ncs.lock"
#: Suffix of the temporary files of :func:`atomic_write` (``.<name>.<random>.ncs-tmp``).
TMP_SUFFIX = ".ncs-tmp"
#: Top-level key listing the non-finite numbers written as null (JSON path -> "nan" / "inf" / "-inf").
NON_FINITE_KEY = "non_finite"

_UMASK = os.umask(0)
os.umask(_UMASK)


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync a folder, so that a rename in it survives a crash of the machine."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # pragma: no cover - not possible on this platform
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on folders
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, fsync, rename,
    fsync of the folder). The folder is created if needed.

    Raises
    ------
    OSError
        If the file cannot be written (``filename`` is ``path``); no temporary file is left.
    """
    path = Path(path)
    if isinstance(data, str):
        data = data.encode()
    folder = path.parent
    tmp = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~_UMASK)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    fsync_dir(folder)
    return path


def save_figure(fig, path: str | os.PathLike, **kw: Any) -> Path:
    """``fig.savefig`` through :func:`atomic_write` (the format from the suffix)."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", **kw)
    return atomic_write(path, buf.getvalue())


# ---- strict JSON -----------------------------------------------------------------------------------

def _plain(obj: Any, where: str, bad: dict[str, str]) -> Any:
    """``obj`` as plain JSON values; each non-finite float becomes None and is noted in ``bad``."""
    if isinstance(obj, dict):
        return {str(k): _plain(v, f"{where}.{k}" if where else str(k), bad) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, f"{where}.{i}" if where else str(i), bad) for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist(), where, bad)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if math.isfinite(x):
            return x
        bad[where] = "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
        return None
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{where or 'value'}: expected a JSON value, got {type(obj).__name__}")


def to_json(obj: Any, indent: int | None = 1) -> tuple[str, dict[str, str]]:
    """Strict JSON text of ``obj`` and the non-finite numbers written as null (path -> value).

    When ``obj`` is a mapping and some number was not finite, the text carries them under
    :data:`NON_FINITE_KEY` as well, so that :func:`load_json` gives back what was written.
    """
    bad: dict[str, str] = {}
    plain = _plain(obj, "", bad)
    if bad and isinstance(plain, dict):
        plain[NON_FINITE_KEY] = dict(bad)
    return json.dumps(plain, indent=indent, allow_nan=False), bad


def dump_json(path: str | os.PathLike, obj: Any, indent: int | None = 1) -> dict[str, str]:
    """Write ``obj`` to ``path`` as strict JSON, atomically; returns the non-finite numbers that
    were written as null (empty when none), for the caller to report."""
    text, bad = to_json(obj, indent)
    atomic_write(path, text + "\n")
    return bad


def _restore(obj: Any, where: list[str], value: float) -> None:
    for k in where[:-1]:
        obj = obj[int(k)] if isinstance(obj, list) else obj[k]
    last = where[-1]
    if isinstance(obj, list):
        obj[int(last)] = value
    else:
        obj[last] = value


def load_json(path: str | os.PathLike, what: str = "a JSON file written by ncs") -> Any:
    """Read a file written by :func:`dump_json` (non-finite numbers restored).

    Raises
    ------
    NCSFileError
        If the file cannot be read or is not valid JSON; the message names the file.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise NCSFileError(str(path), what, f"an unreadable file ({getattr(exc, 'strerror', None) or exc})") \
            from None
    if not text.strip():
        raise NCSFileError(str(path), what, f"an empty file ({len(text.encode())} bytes)")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise NCSFileError(str(path), what, f"a damaged file (invalid JSON at line {exc.lineno}, column "
                                            f"{exc.colno}: {exc.msg})") from None
    if isinstance(obj, dict) and isinstance(obj.get(NON_FINITE_KEY), dict):
        for where, v in obj.pop(NON_FINITE_KEY).items():
            try:
                _restore(obj, where.split("."), float(v))
            except (KeyError, IndexError, ValueError, TypeError):
                raise NCSFileError(str(path), what, f"a damaged file ({NON_FINITE_KEY} names {where!r}, "
                                                    "which it does not hold)") from None
    return obj


# ---- output folders --------------------------------------------------------------------------------

def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """Make ``path`` (with its parents) and check that files can be created in it.

    Raises
    ------
    NCSValueError
        If ``path`` names a file, or the folder cannot be made or written to (read-only, no
        permission, no space for even an empty file).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NCSValueError(option, "a folder (or a path where one can be made)", f"{p}: an existing file")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NCSValueError(option, "a folder that can be made", f"{p}: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(dir=p, prefix=".ncs-probe.", suffix=TMP_SUFFIX)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise NCSValueError(option, "a folder this user can write to", f"{p}: {exc.strerror or exc}") from None
    return p


def clean_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove what :func:`atomic_write` left behind in ``folder`` (and two levels below: a study's
    ``runs/``, ``seed_k/runs/``) when a process was killed between writing and renaming; call it
    only while holding the folder's lock."""
    gone = []
    folder = Path(folder)
    found = [p for depth in range(3) for p in folder.glob("*/" * depth + f".*{TMP_SUFFIX}")]
    for p in found:
        try:
            p.unlink()
            gone.append(p)
        except OSError:
            pass
    return gone


class OutputLock:
    """One writer per output folder: ``fcntl.flock`` on ``<folder>/.ncs.lock`` while held.

    Parameters
    ----------
    folder : path
        The output folder (made and probed for writing first: :func:`check_output_dir`).
    command : str
        What holds it, written into the lock file for the message a second run shows.
    option : str
        The option that named the folder, for messages.

    Use as a context manager; :meth:`acquire` raises :class:`~ncs_core.errors.NCSBusyError` naming
    the holder when another process holds the lock. The lock file stays (removing it would let a
    third run lock a new file while the second still holds the old one); its content is only
    informative.
    """

    def __init__(self, folder: str | os.PathLike, command: str = "ncs", option: str = "--out"):
        self.folder = Path(folder)
        self.command = command
        self.option = option
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> "OutputLock":
        check_output_dir(self.folder, self.option)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise NCSValueError(self.option, "a folder this user can write to",
                                f"{self.path}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = ""
            try:
                holder = one_line(os.pread(fd, 4096, 0).decode(errors="replace"))
            except OSError:
                pass
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise NCSValueError(self.option, "a folder on a file system with file locks",
                                    f"{self.folder}: {exc.strerror or exc}") from None
            raise NCSBusyError(self.option, "a folder no other ncs run is writing to (wait for it, or choose "
                                            "another folder)",
                               f"{self.folder}, held by {holder or 'another process'}") from None
        self._fd = fd
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()} ({self.command})\n".encode(), 0)
        except OSError:  # the lock holds; the note in the file is only for messages
            pass
        clean_temporaries(self.folder)
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:
                pass
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def command_line() -> str:
    """This process's command line, shortened to the program's name and arguments."""
    return " ".join([Path(sys.argv[0]).name] + sys.argv[1:]) if sys.argv and sys.argv[0] else "python"
