"""flight-app: plain-language navigation for a PX4 drone (STMR map + LLM planner behind a safety gate)."""

import ctypes
import os
import sys

__version__ = "0.1.0"

# Before numpy loads (here and in every child process, which inherits it): OpenBLAS's worker thread
# spins between calls and took half a core of the app's process during a mission, for matrix
# products of 3x3 by N that one thread does as fast. An operator's setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _keep_freed_blocks() -> None:
    """Let glibc reuse the blocks of freed frame-sized arrays instead of unmapping them.

    Every frame allocates and frees arrays of 0.3-8 MB (rays, depths, points, voxel keys). Above
    glibc's mmap threshold each one is a fresh mapping whose pages fault in on first touch and go
    back to the kernel at free; in worker threads' arenas a freed top is trimmed the same way. Two
    complex evaluation episodes (270 s of simulated flight) took 237,000 minor page faults and about
    a fifth of their time on them; 19,000 with this, at the same peak memory (113 MB). Blocks up to
    32 MiB now come from the heap, and up to 128 MiB of free heap stays mapped for the next frame.
    An operator's ``MALLOC_*`` setting wins; other C libraries are left alone."""
    if sys.platform != "linux" or any(k.startswith("MALLOC_") for k in os.environ):
        return
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's <malloc.h>
    mallopt(m_mmap_threshold, 32 << 20)
    mallopt(m_trim_threshold, 128 << 20)


_keep_freed_blocks()
