"""Build the engine's C kernel now (``python -m ncs_engine.build``; scripts/setup.sh runs it).

Prints where the library is and whether it has the lock-step (AVX2) path; without a C compiler,
or when the build fails, prints one line saying what is needed and exits with status 1.
"""
from __future__ import annotations

import sys
import time

from ncs_core.errors import NCSRuntimeError

from . import kernel


def main(argv: list[str] | None = None) -> int:
    t0 = time.perf_counter()
    try:
        lib = kernel.library()
    except NCSRuntimeError as e:
        print(f"ncs_engine.build: {e}", file=sys.stderr)
        return 1
    path = "lock-step (AVX2) and general paths" if lib.has_lockstep else "general path only (no AVX2 here)"
    print(f"engine kernel: {lib.path} ({path}; {time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
