"""Process memory: the resident set size, its peak, and giving freed heap memory back to the system.

glibc keeps memory that large tensors and arrays freed in its arenas; a batch of a thousand agents left
the process gigabytes larger for good. :func:`release_memory` collects garbage and calls
``malloc_trim(0)`` where the C library has it (glibc), which returns those free pages.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
import resource
import sys
from collections.abc import Callable

__all__ = ["peak_rss_bytes", "release_memory", "rss_bytes"]


@functools.lru_cache(maxsize=1)
def _malloc_trim() -> Callable[[int], int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim: Callable[[int], int] = libc.malloc_trim
    except (OSError, AttributeError):  # not glibc (musl has no malloc_trim)
        return None
    return trim


def release_memory() -> None:
    """Collect garbage and return the allocator's free memory to the system (glibc only)."""
    gc.collect()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def rss_bytes() -> int:
    """Current resident set size of this process (Linux ``/proc``; else the peak)."""
    try:
        with open("/proc/self/statm", "rb") as f:
            pages = int(f.read().split()[1])
    except OSError:
        return peak_rss_bytes()
    return pages * resource.getpagesize()


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak if sys.platform == "darwin" else peak * 1024  # bytes on macOS, KiB on Linux
