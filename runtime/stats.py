"""Run statistics in constant memory: latency percentiles from a log-spaced histogram,
resident memory and CPU time of the process, and the cores it may run on."""
from __future__ import annotations

import math
import os
import resource
import time
from dataclasses import dataclass, field

import numpy as np


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


_MIN_MS, _MAX_MS, _BINS_PER_DECADE = 1e-3, 1e6, 200  # 1.2 % bin width, 1 us .. 17 min


class LatencyStats:
    """Latency samples (milliseconds) summarised without keeping them: count, mean, min,
    max and percentiles within about 1 % (the width of a histogram bin)."""

    def __init__(self) -> None:
        decades = math.log10(_MAX_MS / _MIN_MS)
        self._counts = np.zeros(int(decades * _BINS_PER_DECADE) + 2, dtype=np.int64)
        self.count = 0
        self.total_ms = 0.0
        self.min_ms = math.inf
        self.max_ms = 0.0

    def add(self, ms: float) -> None:
        self.count += 1
        self.total_ms += ms
        self.min_ms = min(self.min_ms, ms)
        self.max_ms = max(self.max_ms, ms)
        b = 0 if ms <= _MIN_MS else int(math.log10(ms / _MIN_MS) * _BINS_PER_DECADE) + 1
        self._counts[min(b, len(self._counts) - 1)] += 1

    def percentile(self, q: float) -> float:
        """q in [0, 100] -> latency in ms (the geometric centre of the bin holding it,
        clamped to the observed min and max)."""
        if self.count == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * self.count))
        b = int(np.searchsorted(np.cumsum(self._counts), rank))
        value = _MIN_MS if b == 0 else _MIN_MS * 10 ** ((b - 0.5) / _BINS_PER_DECADE)
        return float(min(max(value, self.min_ms), self.max_ms))

    def summary(self) -> dict:
        if self.count == 0:
            return {"count": 0}
        return {"count": self.count, "total_ms": round(self.total_ms, 3), "mean_ms": round(self.total_ms / self.count, 4),
                "p50_ms": round(self.percentile(50), 4), "p95_ms": round(self.percentile(95), 4),
                "p99_ms": round(self.percentile(99), 4), "min_ms": round(self.min_ms, 4),
                "max_ms": round(self.max_ms, 4)}


def rss_mb() -> float:
    """Current resident set size of this process in MiB (Linux /proc; peak elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return peak_rss_mb()


def peak_rss_mb() -> float:
    """Peak resident set size of this process image in MiB.

    Linux: VmHWM, which exec resets. ru_maxrss is carried over from the parent across
    fork + exec, so a runtime started by a large process (a benchmark with torch loaded)
    would report the parent's size. Elsewhere ru_maxrss is all there is."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if os.uname().sysname == "Darwin" else peak / 1024


def cpu_seconds() -> float:
    """User + system CPU time of this process (all threads) in seconds."""
    t = os.times()
    return t.user + t.system


@dataclass
class Stopwatch:
    """Wall and CPU time since start; cpu_percent is of one core (200 = two cores busy)."""

    wall_start: float = field(default_factory=time.perf_counter)
    cpu_start: float = field(default_factory=cpu_seconds)

    def wall_s(self) -> float:
        return time.perf_counter() - self.wall_start

    def cpu_percent(self) -> float:
        wall = self.wall_s()
        return 100.0 * (cpu_seconds() - self.cpu_start) / wall if wall > 0 else 0.0


def process_age_s() -> float | None:
    """Seconds since this process started (Linux /proc), for cold-start figures; None elsewhere."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime_s = float(f.read().split()[0])
        return uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None
