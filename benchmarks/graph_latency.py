"""Per-graph latency: each graph of a bundle, each engine and precision, each thread count,
through the runtime's own graph runners (`fhtp.runtime.graph_runners.open_graph`: the engine's
session settings, outputs into preallocated buffers), on contract-shaped random inputs.

The encoder is timed at batch 1 and at the engine's micro-batch; the local and global
graphs run at B = 1 in the engine (one segment, one window), so that is what is timed.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from fhtp.runtime.bundle import Manifest
from fhtp.runtime.graph_spec import GRAPHS_BY_NAME, GraphSpec
from fhtp.runtime.graph_runners import GraphRunner, open_graph
from fhtp.runtime.sessions import SessionSettings

from .timing import Latency, TimingPlan, time_calls, time_interleaved


@dataclass
class GraphTiming:
    graph: str
    precision: str
    threads: int
    batch: int
    latency: Latency
    settings: dict  # the session settings used (SessionSettings.to_dict, plus what the engine reported)
    engine: str = "ort"

    @property
    def per_item_ms(self) -> float:
        """Median latency per item of the batch axis: the graph's unit of work (GraphSpec.unit)."""
        return self.latency.median_ms / self.batch

    def to_dict(self, with_samples: bool = False) -> dict:
        return {"graph": self.graph, "engine": self.engine, "precision": self.precision, "threads": self.threads,
                "batch": self.batch, **self.latency.to_dict(with_samples),
                "per_item_median_ms": round(self.per_item_ms, 4), "session": self.settings}


def contract_inputs(spec: GraphSpec, manifest: Manifest, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random inputs of the contract's names, dtypes and shapes (batch fixes N or B)."""
    rng = np.random.default_rng(seed)
    W, H = manifest.input.size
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


def graph_runner(folder: Path, manifest: Manifest, graph: str, precision: str, threads: int, batch: int,
                 spinning: bool = False, engine: str = "ort", cache_dir: str | None = None) -> GraphRunner:
    """A fresh runner of one graph at batch `batch` under the engine's session settings."""
    settings = SessionSettings(engine=engine, intra_op_threads=threads, spinning=spinning, cache_dir=cache_dir)
    return open_graph(GRAPHS_BY_NAME[graph], folder, manifest, settings, precision, {"N": batch, "B": batch})


def time_graph(folder: Path, manifest: Manifest, graph: str, precision: str, threads: int, batch: int,
               plan: TimingPlan, spinning: bool = False, engine: str = "ort") -> GraphTiming:
    """Median/p95/p99 of one graph through a fresh graph runner."""
    runner = graph_runner(folder, manifest, graph, precision, threads, batch, spinning, engine)
    feed = contract_inputs(GRAPHS_BY_NAME[graph], manifest, batch)
    latency = time_calls(lambda: runner.run(feed), plan)
    return GraphTiming(graph, precision, threads, batch, latency, session_record(runner), engine)


def session_record(runner: GraphRunner) -> dict:
    """The settings a runner's session got and what its engine reported, as printed in the report."""
    d = {**runner.settings.to_dict(), **runner.facts()}
    if runner.engine == "ort":
        d.update({"provider": "CPUExecutionProvider", "io_binding": True})
    return d


def bench_graphs(folder: Path, manifest: Manifest, precisions: list[str], threads_list: list[int], micro_batch: int,
                 plan: TimingPlan, spinning: bool = False, log: Callable[[str], None] = print,
                 extra_encoder_batches: tuple[int, ...] = (),
                 engine_precisions: dict[str, list[str]] | None = None) -> list[GraphTiming]:
    """Every engine x precision x graph at batch 1, per thread count; the encoder also at the
    micro-batch (and any extra batch sizes, e.g. the engine's). engine_precisions: the
    precisions per engine (default: ORT at `precisions`). All configurations of one thread
    count are timed together in interleaved rounds (time_interleaved), so that engines and
    precisions compared side by side saw the same machine load."""
    encoder_batches = sorted({1, micro_batch, *extra_encoder_batches})
    out = []
    for threads in threads_list:
        configs = [(engine, precision, graph, batch) for engine, chosen in (engine_precisions or {"ort": precisions}).items()
                   for precision in chosen for graph in GRAPHS_BY_NAME
                   for batch in (encoder_batches if graph == "encoder" else [1])]
        runners, calls = [], []
        for engine, precision, graph, batch in configs:
            runner = graph_runner(folder, manifest, graph, precision, threads, batch, spinning, engine)
            feed = contract_inputs(GRAPHS_BY_NAME[graph], manifest, batch)
            runners.append(runner)
            calls.append(lambda r=runner, f=feed: r.run(f))
        for (engine, precision, graph, batch), runner, latency in zip(configs, runners, time_interleaved(calls, plan)):
            t = GraphTiming(graph, precision, threads, batch, latency, session_record(runner), engine)
            log(f"  {engine:<8} {graph:<8} {precision} {threads} thr  batch {batch}: median "
                f"{t.latency.median_ms:8.2f} ms  p95 {t.latency.p95_ms:8.2f}  p99 {t.latency.p99_ms:8.2f}  "
                f"(n={t.latency.n})")
            out.append(t)
        del runners, calls
    return out
