"""What fhtp-bench measures and how: BenchOptions (its command line as data), Plans (how
long each section times, quick or full) and BenchError (bad input, one line)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fhtp.runtime.errors import FhtpError, FhtpUsageError

from .machine import usable_cores
from .timing import TimingPlan


class BenchError(FhtpError, RuntimeError):
    """Bad input to the benchmark (bundle, preset, options); the message is one line."""


@dataclass
class BenchOptions:
    """What to benchmark and how.

    model: a bundle folder, or preset: a preset name exported random-init (needs torch).
    checkpoint: weights for the PyTorch baselines (default: random init of the bundle's config).
    threads: intra-op threads of the end-to-end, baseline and scaling runs (default
    min(2, cores)); the per-graph tables are timed at 1, 2 and this.
    micro_batch: the encoder's second batch size in the per-graph table; engine_micro_batch:
    the engine's micro-batch in the end-to-end runs. precisions: None = every one the
    bundle has. clip: a video for the end-to-end runs (default: one rendered at twice the
    input size, 30 fps). engines: "ort" and/or "openvino", measured side by side (OpenVINO
    at fp32, bf16 and, where the bundle has INT8 graphs, int8). max_load / wait_quiet_s: wait (at most wait_quiet_s; default 0 in quick mode,
    600 s otherwise) for the 1-minute load average to fall to max_load before starting.
    """

    out: Path
    model: Path | None = None
    preset: str | None = None
    checkpoint: Path | None = None
    quick: bool = False
    threads: int | None = None
    micro_batch: int = 4
    engine_micro_batch: int = 1
    precisions: tuple[str, ...] | None = None
    int8: bool = True
    spinning: bool = False
    clip: Path | None = None
    engines: tuple[str, ...] = ("ort",)
    max_load: float = 0.7
    wait_quiet_s: float | None = None
    command: str = "fhtp-bench"

    def __post_init__(self):
        if (self.model is None) == (self.preset is None):
            raise FhtpUsageError("give exactly one of --model BUNDLE or --preset NAME")

    @property
    def main_threads(self) -> int:
        return self.threads or min(2, usable_cores())

    @property
    def threads_list(self) -> list[int]:
        return sorted({1, 2, self.main_threads})


@dataclass
class Plans:
    graphs: TimingPlan
    reference: TimingPlan
    window: TimingPlan
    scaling: TimingPlan
    clip_seconds: float
    profile_runs: int

    @classmethod
    def for_mode(cls, quick: bool) -> "Plans":
        if quick:
            return cls(TimingPlan(2, 10, 60, 0.15), TimingPlan(1, 5, 30, 0.1), TimingPlan(1, 2, 3, 0.0),
                       TimingPlan(2, 8, 40, 0.1), 2.0, 3)
        return cls(TimingPlan(5, 30, 300, 3.0), TimingPlan(3, 20, 200, 2.0), TimingPlan(1, 3, 5, 0.0),
                   TimingPlan(3, 20, 200, 2.0), 20.0, 20)
