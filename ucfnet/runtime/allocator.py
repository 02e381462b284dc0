"""Memory-allocator settings for CPU training: keep freed memory in the process.

glibc's malloc serves every request above 32 MiB (a training step's volumes are 20–140 MB each)
with a fresh ``mmap`` and returns it to the OS on free, so every step faults in and zeroes
gigabytes of new pages: on the 2-core reference machine a third of the paper-size training
step (``benchmarks/train_step.py``). With ``mmap`` off and a high trim threshold, freed blocks
stay in the heap and the next step reuses them. The peak resident memory is the same live
memory plus some fragmentation; it is not returned to the OS until the process exits.

Set ``UCFNET_KEEP_FREED_MEMORY=0`` to leave malloc as it is.
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys

log = logging.getLogger(__name__)

# mallopt parameters (glibc malloc.h)
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_MAX = -4
TRIM_THRESHOLD = 2**31 - 1  # the largest value mallopt takes (a C int): trim only above 2 GiB free
TOP_PAD = 64 << 20  # grow the heap 64 MiB beyond each request


def keep_freed_memory() -> bool:
    """Tune glibc malloc to keep freed memory for reuse; True when the settings were applied.

    A no-op (False) off Linux/glibc or with ``UCFNET_KEEP_FREED_MEMORY=0``. Affects allocations
    made after the call, in this process and in processes forked from it (data-loader workers).
    """
    if os.environ.get("UCFNET_KEEP_FREED_MEMORY", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl, for one)
        return False
    applied = all(mallopt(param, value) == 1 for param, value in (
        (M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_TOP_PAD, TOP_PAD)))
    if not applied:
        log.warning("glibc mallopt refused the allocator settings; freed memory goes back to the OS")
    return applied
