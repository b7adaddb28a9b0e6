"""Process-wide settings for inference on a CPU, applied by the ``pureacl`` commands, never at import.

glibc's ``malloc`` serves every block above its mmap threshold (128 KiB at first, raised dynamically up to
32 MiB) with a fresh ``mmap`` and hands it back on ``free``. A frame's tensors are a few hundred KiB to a
few MiB each, allocated and freed every frame, so many of them are mapped, zero-filled by the kernel and
page-faulted anew each time: on one core that put 20-25 % on the median of the 256-px satellite pass and of a
4-camera pass (docs/BENCHMARKS.md "Round 8: the allocator", ``benchmarks/bench_malloc.py``). This is
what the PyTorch performance guides suggest jemalloc or tcmalloc for; :func:`tune_malloc` gets the same
effect from glibc itself. Freed memory up to ``trim_mb`` stays with the process instead of going back to
the system.

``$PUREACL_MALLOC_TUNE=0`` leaves the allocator alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1   # glibc <malloc.h>
M_MMAP_THRESHOLD = -3

_applied: dict[str, int] = {}


def tune_malloc(mmap_mb: int = 64, trim_mb: int = 256) -> bool:
    """Serve blocks below ``mmap_mb`` MiB from the heap and keep up to ``trim_mb`` MiB of freed heap (glibc
    ``mallopt``). Returns whether the settings are in force (False: not glibc, ``$PUREACL_MALLOC_TUNE=0``,
    or ``mallopt`` refused). Idempotent."""
    if os.environ.get("PUREACL_MALLOC_TUNE", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, int(mmap_mb) << 20) == 1 and mallopt(M_TRIM_THRESHOLD, int(trim_mb) << 20) == 1
    if ok:
        _applied.update(mmap_mb=int(mmap_mb), trim_mb=int(trim_mb))
        log.debug("malloc tuned: mmap threshold %d MiB, trim threshold %d MiB", mmap_mb, trim_mb)
    return ok


def malloc_settings() -> dict[str, int]:
    """The settings :func:`tune_malloc` put in force (empty: none)."""
    return dict(_applied)
