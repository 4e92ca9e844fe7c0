"""glibc's malloc, set up for a training or evaluation process.

A training step allocates and frees the same large activation and gradient buffers every
step. With glibc's defaults, buffers above its mmap threshold get fresh pages from the kernel
on every allocation and free returns them (or trims the heap's top), so every step
page-faults its working set in again: the tiny preset's step spent 20-32 % of its CPU time in
the kernel. Raising the mmap threshold to glibc's largest (32 MiB), and the trim threshold
and top pad far above a step's working set, keeps freed memory in the process for the next
step (the resident size stays at the step's peak instead of falling between steps). The
arithmetic is untouched: the weights after a few steps are bit-identical with and without.
Evaluation's forward passes page-faulted the same way: fhtp-eval applies it too.
"""
from __future__ import annotations

import ctypes

M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3  # glibc's malloc.h
SETTINGS = ((M_MMAP_THRESHOLD, 32 << 20), (M_TRIM_THRESHOLD, (1 << 31) - 1), (M_TOP_PAD, 1 << 30))


def keep_freed_memory() -> bool:
    """Apply SETTINGS through mallopt; False where the C library has no mallopt (not glibc:
    nothing changes) or refuses a setting."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in SETTINGS)
