"""Per-graph latency: each graph of a bundle, each precision, each thread count, through
the runtime's own GraphRunner (the engine's sessions: same ORT settings, IOBinding into
preallocated outputs), on contract-shaped random inputs.

The encoder is timed at batch 1 and at the engine's micro-batch; the local and global
graphs run at B = 1 in the engine (one segment, one window), so that is what is timed.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from fhtp.runtime.bundle import ENCODER, GLOBAL, LOCAL, GraphSpec, Manifest, graph_file
from fhtp.runtime.graphs import GraphRunner, ThreadSettings

from .timing import Latency, TimingPlan, time_calls

SPECS = {"encoder": ENCODER, "local": LOCAL, "global": GLOBAL}


@dataclass
class GraphTiming:
    graph: str
    precision: str
    threads: int
    batch: int
    latency: Latency
    settings: dict  # the ORT session settings used

    @property
    def per_item_ms(self) -> float:
        """Median latency per frame (encoder), per segment (local), per window (global)."""
        return self.latency.median_ms / self.batch

    def to_dict(self, with_samples: bool = False) -> dict:
        return {"graph": self.graph, "precision": self.precision, "threads": self.threads, "batch": self.batch,
                **self.latency.to_dict(with_samples), "per_item_median_ms": round(self.per_item_ms, 4),
                "ort": self.settings}


def contract_inputs(spec: GraphSpec, manifest: Manifest, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random inputs of the contract's names, dtypes and shapes (batch fixes N or B)."""
    rng = np.random.default_rng(seed)
    W, H = int(manifest.input["width"]), int(manifest.input["height"])
    out = {}
    for t in spec.inputs:
        shape = manifest.resolve_shape(t, N=batch, B=batch)
        if t.name == "intrinsics":
            f = 0.8 * W
            value = np.tile(np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], np.float32), (batch, 1, 1))
        elif t.dtype == "uint8":
            value = rng.integers(0, 256, shape, dtype=np.uint8)
        elif t.dtype == "bool":
            value = np.ones(shape, dtype=bool)
        else:
            value = rng.standard_normal(shape, dtype=np.float32)
        out[t.name] = np.ascontiguousarray(value)
    return out


def time_graph(folder: Path, manifest: Manifest, graph: str, precision: str, threads: int, batch: int,
               plan: TimingPlan, spinning: bool = False) -> GraphTiming:
    """Median/p95/p99 of one graph through a fresh GraphRunner."""
    spec = SPECS[graph]
    settings = ThreadSettings(threads, spinning)
    runner = GraphRunner(spec, folder / graph_file(graph, precision), manifest, settings, {"N": batch, "B": batch})
    feed = contract_inputs(spec, manifest, batch)
    latency = time_calls(lambda: runner.run(feed), plan)
    return GraphTiming(graph, precision, threads, batch, latency, ort_settings(settings))


def ort_settings(settings: ThreadSettings) -> dict:
    """The ORT settings a GraphRunner session gets, as printed in the report."""
    so = settings.session_options()
    return {**settings.to_dict(), "graph_optimization_level": str(so.graph_optimization_level).split(".")[-1],
            "execution_mode": str(so.execution_mode).split(".")[-1], "provider": "CPUExecutionProvider",
            "io_binding": True}


def bench_graphs(folder: Path, manifest: Manifest, precisions: list[str], threads_list: list[int], micro_batch: int,
                 plan: TimingPlan, spinning: bool = False, log: Callable[[str], None] = print,
                 extra_encoder_batches: tuple[int, ...] = ()) -> list[GraphTiming]:
    """Every graph x precision x thread count at batch 1; the encoder also at the
    micro-batch (and any extra batch sizes, e.g. the engine's)."""
    encoder_batches = sorted({1, micro_batch, *extra_encoder_batches})
    out = []
    for precision in precisions:
        for threads in threads_list:
            for graph in SPECS:
                for batch in (encoder_batches if graph == "encoder" else [1]):
                    # Slow configurations (big batches) keep their run count, not their time.
                    t = time_graph(folder, manifest, graph, precision, threads, batch, plan.scaled(batch), spinning)
                    log(f"  {graph:<8} {precision} {threads} thr  batch {batch}: median {t.latency.median_ms:8.2f} ms  "
                        f"p95 {t.latency.p95_ms:8.2f}  p99 {t.latency.p99_ms:8.2f}  (n={t.latency.n})")
                    out.append(t)
    return out
