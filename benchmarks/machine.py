"""What the benchmark ran on: CPU model, cores, the instruction-set flags that decide
which kernels ONNX Runtime and PyTorch pick, library versions, and the load average
(other work on the same cores makes every number worse, so it is recorded and, before
a measurement that is reported, waited out)."""
from __future__ import annotations

import contextlib
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from importlib import metadata
from typing import Callable

from fhtp.runtime.stats import usable_cores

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


# ---------------------------------------------------------------------- load while measuring
def _system_busy_s() -> float | None:
    """CPU seconds all cores spent busy since boot (/proc/stat; steal counts as busy)."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


@dataclass
class LoadMonitor:
    """Per section: the load average when it began and the cores other processes kept
    busy while it ran (system busy time minus this process and its finished children)."""

    sections: list[dict] = field(default_factory=list)

    @contextlib.contextmanager
    def section(self, name: str, log: Callable[[str], None]):
        log(f"[{name}]")
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
        busy0, own0, t0 = _system_busy_s(), _own_cpu_s(), time.monotonic()
        try:
            yield
        finally:
            wall = time.monotonic() - t0
            busy1 = _system_busy_s()
            foreign = None
            if busy0 is not None and busy1 is not None and wall > 0:
                foreign = max(0.0, ((busy1 - busy0) - (_own_cpu_s() - own0)) / wall)
            self.sections.append({"section": name, "load_average_1min": round(load, 2), "wall_s": round(wall, 2),
                                  "foreign_busy_cores": None if foreign is None else round(foreign, 2)})

    def to_dict(self) -> dict:
        foreign = [s["foreign_busy_cores"] for s in self.sections if s["foreign_busy_cores"] is not None]
        return {"sections": self.sections, "max_foreign_cores": max(foreign) if foreign else None}
