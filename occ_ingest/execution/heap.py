"""The C heap's policy for large blocks (glibc ``mallopt``): the one module that sets it.

glibc maps a block of at least its *mmap threshold* on its own pages, so freeing it returns the
memory at once; smaller blocks come from the heap. The threshold starts at 128 KiB and rises to the
size of every mapped block freed (up to 32 MiB). A conversion frees a 12.6 MB vote table after its
first frame, so from then on every frame's large temporaries (the vote's counts, visibility's walk
stamps, the hidden list) come from the heap, where the long-lived scans of the window settle in
their holes: with two worker threads the heap grew 40-60 MB past what was alive (peak RSS 499-538
MB on the 160-scan bench sequence against 455-480 MB with a fixed threshold). A fixed threshold of
:data:`LARGE_BLOCK_BYTES` keeps those temporaries mapped; the price is their page faults, ~3.5 k
per output frame (under 0.5 % of a frame's CPU; at 1 MiB it was 25 k and ~3 %).

Other C libraries (macOS, musl) are left as they are.
"""

from __future__ import annotations

import ctypes
import functools
import platform

LARGE_BLOCK_BYTES = 4 * 2**20
"""Blocks of this size and more are mapped on their own pages (and unmapped when freed)."""
_M_MMAP_THRESHOLD = -3  # glibc's malloc.h


@functools.cache  # two first calls at once would both set the same value: harmless
def map_large_blocks() -> bool:
    """Fix glibc's mmap threshold at :data:`LARGE_BLOCK_BYTES` for this process (once; later calls
    return the first one's outcome). Returns False where the C library is not glibc or refuses.

    Process-wide: it also applies to the caller's own allocations, which then return memory to the
    system as soon as a large block is freed.
    """
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, LARGE_BLOCK_BYTES))
