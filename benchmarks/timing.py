"""Timing one callable: warm-up, then repeated calls until a run count and a time budget
are met, summarised as exact percentiles of the kept samples (milliseconds)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class TimingPlan:
    """How long to time one configuration.

    warmup: calls discarded first (session arenas, caches, thread pools settle);
    min_runs / max_runs: bounds on the kept calls; min_time_s: keep calling until this much
    time was spent in kept calls (or max_runs is reached)."""

    warmup: int = 5
    min_runs: int = 30
    max_runs: int = 300
    min_time_s: float = 3.0

    def scaled(self, factor: float) -> "TimingPlan":
        """The same plan with its time budget scaled (for slow configurations)."""
        return TimingPlan(self.warmup, self.min_runs, self.max_runs, self.min_time_s * factor)


@dataclass
class Latency:
    """Summary of n timed calls (ms). samples_ms keeps every kept call for plots."""

    n: int
    median_ms: float
    p95_ms: float
    p99_ms: float
    mean_ms: float
    min_ms: float
    max_ms: float
    samples_ms: list[float] = field(default_factory=list, repr=False)

    @classmethod
    def from_samples(cls, samples_ms) -> "Latency":
        s = np.asarray(samples_ms, dtype=np.float64)
        if s.size == 0:
            raise ValueError("no timing samples")
        p50, p95, p99 = np.percentile(s, [50, 95, 99])
        return cls(int(s.size), float(p50), float(p95), float(p99), float(s.mean()), float(s.min()),
                   float(s.max()), [float(x) for x in s])

    def to_dict(self, with_samples: bool = False) -> dict:
        d = {"n": self.n, "median_ms": round(self.median_ms, 4), "p95_ms": round(self.p95_ms, 4),
             "p99_ms": round(self.p99_ms, 4), "mean_ms": round(self.mean_ms, 4), "min_ms": round(self.min_ms, 4),
             "max_ms": round(self.max_ms, 4)}
        if with_samples:
            d["samples_ms"] = [round(x, 4) for x in self.samples_ms]
        return d


def time_interleaved(fns: list[Callable[[], object]], plan: TimingPlan, seed: int = 0) -> list[Latency]:
    """Time several callables in rounds: each round calls every one once, in a fresh random
    order, so machine load (another job, a thermal step) falls on all of them alike. Warm-up
    as in time_calls; then at least plan.min_runs rounds and until the kept calls of the
    slowest callable add up to plan.min_time_s (at most plan.max_runs rounds)."""
    for fn in fns:
        for _ in range(plan.warmup):
            fn()
    rng = np.random.default_rng(seed)
    samples: list[list[float]] = [[] for _ in fns]
    order = list(range(len(fns)))
    while True:
        rng.shuffle(order)
        for i in order:
            t0 = time.perf_counter()
            fns[i]()
            samples[i].append((time.perf_counter() - t0) * 1e3)
        rounds = len(samples[0])
        slowest_s = max(sum(s) for s in samples) / 1e3
        if rounds >= plan.max_runs or (rounds >= plan.min_runs and slowest_s >= plan.min_time_s):
            break
    return [Latency.from_samples(s) for s in samples]


def time_calls(fn: Callable[[], object], plan: TimingPlan) -> Latency:
    """Call fn() plan.warmup times, then at least plan.min_runs times and until
    plan.min_time_s of kept calls (at most plan.max_runs). Each call is timed alone
    with perf_counter."""
    for _ in range(plan.warmup):
        fn()
    samples: list[float] = []
    spent = 0.0
    while len(samples) < plan.max_runs and (len(samples) < plan.min_runs or spent < plan.min_time_s):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        samples.append(dt * 1e3)
        spent += dt
    return Latency.from_samples(samples)
