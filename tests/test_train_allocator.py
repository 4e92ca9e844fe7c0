"""fhtp.train.allocator: after keep_freed_memory, glibc serves a large block from the heap (kept
for the next step) instead of fresh pages mapped from the kernel (returned on free)."""
from __future__ import annotations

import ctypes
import subprocess
import sys

import pytest

# A fresh interpreter each: the settings are process-wide, and fit() applies them in this one.
PROBE = """
import ctypes, sys
from fhtp.train.allocator import keep_freed_memory
if sys.argv[1] == "kept":
    assert keep_freed_memory()
class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
before = libc.mallinfo2().hblkhd
block = libc.malloc(30 << 20)
print(libc.mallinfo2().hblkhd - before)
"""


def mapped_bytes_of_a_30_mib_block(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not hasattr(ctypes.CDLL(None), "mallinfo2"), reason="needs glibc 2.33+ (mallinfo2)")
def test_a_large_block_comes_from_the_heap_after_keep_freed_memory():
    assert mapped_bytes_of_a_30_mib_block("default") >= 30 << 20  # glibc's default: its own mapping
    assert mapped_bytes_of_a_30_mib_block("kept") == 0
