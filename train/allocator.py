"""glibc's allocator set for a training step's large, short-lived tensors.

A step of the tiny model allocates and frees tensors of 10-35 MB many times over: the (Na, K) action
logits and their gradient, the (B, H, T, T) attention weights. glibc serves an allocation that large with
a fresh mmap and unmaps it when it is freed, so every step pays again the page faults of touching new
memory: most of a step's page faults, and a large share of its time (docs/notebook/2026-12-17-performance-log.md, "Training on 2
cores"). With mmap off and the heap never trimmed, freed memory stays in the process for the next step: the
peak is what it was, but resident memory no longer falls back between steps.

This is a setting of the C library, not of torch, so it applies where the C library is glibc (Linux); on
another platform `keep_freed_memory` says so and training runs as before, only slower.
"""

from __future__ import annotations

import ctypes
import ctypes.util

# mallopt's parameter numbers, from glibc's <malloc.h>
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
TRIM_NEVER = 2**31 - 1  # an int: mallopt's value argument; 2 GiB of free heap top before glibc trims it


def keep_freed_memory() -> str | None:
    """Turn glibc's mmap of large blocks and heap trimming off for this process. Returns None when done,
    otherwise why it was not (no glibc here)."""
    name = ctypes.util.find_library("c")
    if name is None:
        return "no C library found to set"
    libc = ctypes.CDLL(name)
    if not hasattr(libc, "mallopt"):  # musl, macOS: other allocators, other settings
        return f"{name} has no mallopt (not glibc)"
    if libc.mallopt(M_MMAP_MAX, 0) != 1 or libc.mallopt(M_TRIM_THRESHOLD, TRIM_NEVER) != 1:
        return f"{name} refused mallopt(M_MMAP_MAX, 0) or mallopt(M_TRIM_THRESHOLD, {TRIM_NEVER})"
    return None
