"""Where a graph's time goes: ONNX Runtime's own profiler, summed by operator type.

Each graph runs a few times in a session with profiling on (the engine's thread
settings otherwise); the trace's per-node kernel times are grouped by op type and
reported as milliseconds per call and share of the graph's kernel time. This is what
the report uses to say what dominates where a target is missed.
"""
from __future__ import annotations

import json
import os
import tempfile
from collections import defaultdict
from pathlib import Path

import onnxruntime as ort

from fhtp.runtime.bundle import Manifest, graph_file
from fhtp.runtime.graphs import ThreadSettings

from .graphs import SPECS, contract_inputs


def op_profile(path: Path, feed: dict, threads: int, runs: int, top: int = 8) -> dict:
    """{"kernel_ms_per_call", "ops": [{"op", "ms_per_call", "share", "nodes"}...]} for one graph."""
    with tempfile.TemporaryDirectory(prefix="fhtp-bench-prof-") as tmp:
        so = ThreadSettings(threads, False).session_options()
        so.enable_profiling = True
        so.profile_file_prefix = os.path.join(tmp, "ort")
        session = ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])
        session.run(None, feed)  # first run: allocations, excluded below by counting runs
        for _ in range(runs):
            session.run(None, feed)
        trace = Path(session.end_profiling())
        events = json.loads(trace.read_text(encoding="utf-8"))
    per_op: dict[str, float] = defaultdict(float)
    nodes: dict[str, set] = defaultdict(set)
    model_runs = 0
    for ev in events:
        if ev.get("cat") == "Session" and ev.get("name") == "model_run":
            model_runs += 1
        if ev.get("cat") != "Node" or not str(ev.get("name", "")).endswith("_kernel_time"):
            continue
        op = ev.get("args", {}).get("op_name", "?")
        per_op[op] += float(ev.get("dur", 0)) / 1e3
        nodes[op].add(ev["name"])
    calls = max(1, model_runs)
    total = sum(per_op.values())
    ops = sorted(per_op.items(), key=lambda kv: -kv[1])
    return {
        "kernel_ms_per_call": round(total / calls, 4),
        "ops": [{"op": op, "ms_per_call": round(ms / calls, 4), "share": round(ms / total, 4) if total else 0.0,
                 "nodes": len(nodes[op])} for op, ms in ops[:top]],
        "runs": calls,
    }


def profile_graphs(folder: Path, manifest: Manifest, precisions: list[str], threads: int, runs: int) -> dict:
    """Op-type profile of every graph and precision at batch 1."""
    out: dict[str, dict] = {}
    for precision in precisions:
        for graph, spec in SPECS.items():
            feed = contract_inputs(spec, manifest, 1)
            out[f"{graph}_{precision}"] = op_profile(folder / graph_file(graph, precision), feed, threads, runs)
    return out
