"""Keep freed memory in the process instead of handing it back to the kernel (glibc ``malloc`` only).

Why: glibc serves allocations above its mmap threshold (128 KiB at first, adjusted upwards up to 32 MiB
as large blocks are freed) with fresh ``mmap`` pages and gives them back on ``free``; every new block is
then zero-filled by the kernel on first touch, one page fault per 4 KiB page. The planners allocate
tables of ``weights x states`` floats on every Bellman update and message-passing step, so on this
project's machines (2-core VMs) most of a street learned plan without the settings below is spent in the
kernel, zero-filling pages (the timings with and without: CHANGELOG.md, 2026-12-25). Tables above 32 MiB
are still mapped afresh: glibc's ceiling for the threshold.

:func:`keep_freed_memory` sets, with ``mallopt`` (glibc's documented tunables, ``man 3 mallopt``):
``M_MMAP_THRESHOLD`` = 32 MiB (blocks below it come from the heap, whose pages are reused), ``M_TRIM_THRESHOLD``
= 1 GiB (free memory at the heap's top is kept up to that) and ``M_TOP_PAD`` = 256 MiB (the heap grows in
steps of that, touched only when used). Only allocation changes, never a value. The ``cred`` command,
``train/train_meta_policy.py``, ``evaluate/learned_planner/quality.py`` and the test suite call it; a library
user may too. It is a no-op where the C library has no ``mallopt`` (macOS, musl) or with ``CREDTORCH_MALLOC=default``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

#: glibc's ``mallopt`` parameter numbers (``malloc.h``)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
SETTINGS: dict[int, int] = {M_MMAP_THRESHOLD: 32 << 20, M_TRIM_THRESHOLD: 1 << 30, M_TOP_PAD: 256 << 20}

_done: bool | None = None


def keep_freed_memory() -> bool:
    """Apply :data:`SETTINGS` once per process (module docstring); ``True`` if glibc accepted every one."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if os.environ.get("CREDTORCH_MALLOC", "") == "default":
        return _done
    try:
        name = ctypes.util.find_library("c")
        mallopt = getattr(ctypes.CDLL(name), "mallopt", None) if name else None
    except OSError:
        return _done
    if mallopt is None:
        return _done
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    _done = all(mallopt(param, value) == 1 for param, value in SETTINGS.items())
    return _done
