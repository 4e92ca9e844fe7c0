"""What the benchmark ran on: CPU model, cores, the instruction-set flags that decide
which kernels ONNX Runtime and PyTorch pick, library versions, and the load average
(other work on the same cores makes every number worse, so it is recorded and, before
a measurement that is reported, waited out)."""
from __future__ import annotations

import os
import platform
import sys
import time
from importlib import metadata
from typing import Callable

# The flags that select kernels: FP32 FMA width, the INT8 dot-product paths, BF16.
KERNEL_FLAGS = ("avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "avx_vnni", "avx512_bf16",
                "avx512_fp16", "amx_tile", "amx_int8", "amx_bf16")


def _cpuinfo() -> dict[str, str]:
    info: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                key, sep, value = line.partition(":")
                if sep and key.strip() not in info:
                    info[key.strip()] = value.strip()
    except OSError:
        pass
    return info


def load_average() -> tuple[float, float, float]:
    """(1, 5, 15)-minute load averages; zeros where the OS does not report them."""
    try:
        return tuple(round(x, 2) for x in os.getloadavg())  # type: ignore[return-value]
    except OSError:
        return (0.0, 0.0, 0.0)


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def describe_machine() -> dict:
    """The machine section of the report."""
    info = _cpuinfo()
    flags = set(info.get("flags", "").split())
    return {
        "cpu_model": info.get("model name") or platform.processor() or "unknown",
        "cores": usable_cores(),
        "cpu_mhz": float(info["cpu MHz"]) if info.get("cpu MHz") else None,
        "kernel_flags": {f: f in flags for f in KERNEL_FLAGS},
        "hypervisor": "hypervisor" in flags,
        "os": f"{platform.system()} {platform.release()}",
        "python": sys.version.split()[0],
        "versions": {name: _version(name) for name in ("onnxruntime", "numpy", "opencv-python-headless", "torch", "onnx")},
        "load_average_at_start": list(load_average()),
    }


def wait_for_quiet(max_load: float, timeout_s: float, log: Callable[[str], None], poll_s: float = 60.0) -> dict:
    """Wait until the 1-minute load average is at most max_load, polling every poll_s,
    for at most timeout_s. Returns what was seen: {"load_average", "waited_s", "quiet"}."""
    start = time.monotonic()
    load = load_average()
    while load[0] > max_load and time.monotonic() - start < timeout_s:
        log(f"load average {load[0]:.2f} > {max_load:.2f}: waiting for a quieter machine "
            f"({time.monotonic() - start:.0f}/{timeout_s:.0f} s)")
        time.sleep(min(poll_s, max(1.0, timeout_s - (time.monotonic() - start))))
        load = load_average()
    return {"load_average": list(load), "waited_s": round(time.monotonic() - start, 1), "quiet": load[0] <= max_load}
