"""Where a graph's time goes: ONNX Runtime's own profiler.

Each graph runs a few times in a session with profiling on (the engine's thread
settings otherwise). From the trace's per-node kernel times this reports
  ops:   time per operator type, as ms per call and share of the graph's kernel time;
  convs: for the convolutions (Conv, FusedConv, QLinearConv), grouped by kernel shape
         (7x7/s2, 3x3, 1x1 ...), the time share and the throughput they reach, computed
         from the weight and output shapes ORT records for every node (2 ops per MAC;
         the work ORT executes: its blocked NCHWc layout pads channel counts below a
         multiple of 16, which inflates small models' counts, not ResNet-18's).
This is what the report uses to say what dominates where a target is missed.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from collections import defaultdict
from pathlib import Path

import onnxruntime as ort

from fhtp.runtime.bundle import Manifest
from fhtp.runtime.graph_spec import GRAPHS, GRAPHS_BY_NAME, graph_file
from fhtp.runtime.sessions import SessionSettings

from .graph_latency import contract_inputs

CONV_WEIGHT_INPUT = {"Conv": 1, "FusedConv": 1, "QLinearConv": 3}


def significant(x: float, figures: int = 3) -> float:
    """x to `figures` significant figures: a small kernel's rate or FLOP count stays above 0,
    where rounding to one decimal gave 0 GOP/s for a small convolution slowed by other work."""
    return float(f"{x:.{figures}g}")


def _shapes(entries) -> list[list[int]]:
    return [next(iter(e.values())) for e in entries or []]


def _conv_weights(optimized: Path) -> dict[str, tuple[list[int], int]]:
    """Node name -> (weight dims, groups) of every convolution in ORT's optimized graph
    (needed for QLinearConv, whose prepacked weight the profiler does not record; empty
    when the onnx package is not there to read the graph)."""
    try:
        import onnx
    except ImportError:
        return {}
    proto = onnx.load(str(optimized), load_external_data=False)
    dims = {init.name: list(init.dims) for init in proto.graph.initializer}
    out = {}
    for node in proto.graph.node:
        i = CONV_WEIGHT_INPUT.get(node.op_type)
        if i is not None and len(node.input) > i and len(dims.get(node.input[i], [])) == 4:
            group = next((a.i for a in node.attribute if a.name == "group"), 1) or 1
            out[node.name] = (dims[node.input[i]], group)
    return out


def _conv_flops(op: str, args: dict, weights: tuple[list[int], int] | None) -> tuple[float, str] | None:
    """(FLOPs, kernel label) of one convolution node. Weight (Cout, Cin/g, kh, kw) from the
    optimized graph or the profiler's record; input and output sizes from the profiler
    (in whichever layout ORT ran it: NCHW, blocked NCHWc or NHWC; only element counts are used)."""
    inputs, outputs = _shapes(args.get("input_type_shape")), _shapes(args.get("output_type_shape"))
    i = CONV_WEIGHT_INPUT[op]
    if weights is None and len(inputs) > i and len(inputs[i]) == 4:
        weights = (inputs[i], 1)
    if weights is None or not inputs or not outputs:
        return None
    (cout, cin_g, kh, kw), group = weights
    out_pixels = math.prod(outputs[0]) / cout
    in_pixels = math.prod(inputs[0]) / (cin_g * group)
    stride = round(math.sqrt(in_pixels / out_pixels)) if out_pixels else 1
    label = (f"{kh}x{kw}" + (f"/s{stride}" if stride > 1 else "") + (" depthwise" if group > 1 and cin_g == 1 else "")
             + (" stem" if cin_g * group <= 4 else ""))
    return 2.0 * cout * cin_g * kh * kw * out_pixels, label


def op_profile(path: Path, feed: dict, threads: int, runs: int, top: int = 8) -> dict:
    """{"kernel_ms_per_call", "ops": [...], "convs": [...]} for one graph (see the module doc)."""
    with tempfile.TemporaryDirectory(prefix="fhtp-bench-prof-") as tmp:
        so = SessionSettings(intra_op_threads=threads).ort_options()
        so.enable_profiling = True
        so.profile_file_prefix = os.path.join(tmp, "ort")
        so.optimized_model_filepath = os.path.join(tmp, "optimized.onnx")
        session = ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])
        weights = _conv_weights(Path(so.optimized_model_filepath))
        for _ in range(runs + 1):  # the first run (allocations, lazy init) is left out below
            session.run(None, feed)
        events = json.loads(Path(session.end_profiling()).read_text(encoding="utf-8"))
    per_op: dict[str, float] = defaultdict(float)
    nodes: dict[str, set] = defaultdict(set)
    conv_ms: dict[str, float] = defaultdict(float)
    conv_flops: dict[str, float] = defaultdict(float)
    model_runs = sorted((ev["ts"], ev["ts"] + ev.get("dur", 0)) for ev in events
                        if ev.get("cat") == "Session" and ev.get("name") == "model_run")
    first_end = model_runs[0][1] if model_runs else -1
    calls = runs
    for ev in events:
        if ev.get("cat") != "Node" or not str(ev.get("name", "")).endswith("_kernel_time"):
            continue
        if ev.get("ts", 0) <= first_end:
            continue
        args = ev.get("args", {})
        op = args.get("op_name", "?")
        ms = float(ev.get("dur", 0)) / 1e3
        per_op[op] += ms
        nodes[op].add(ev["name"])
        if op in CONV_WEIGHT_INPUT:
            found = _conv_flops(op, args, weights.get(ev["name"][: -len("_kernel_time")]))
            if found is not None:
                conv_ms[found[1]] += ms
                conv_flops[found[1]] += found[0]
    total = sum(per_op.values())
    ops = sorted(per_op.items(), key=lambda kv: -kv[1])
    convs = sorted(conv_ms.items(), key=lambda kv: -kv[1])
    return {
        "kernel_ms_per_call": round(total / calls, 4),
        "ops": [{"op": op, "ms_per_call": round(ms / calls, 4), "share": round(ms / total, 4) if total else 0.0,
                 "nodes": len(nodes[op])} for op, ms in ops[:top]],
        "convs": [{"kernel": label, "ms_per_call": round(ms / calls, 4), "share": round(ms / total, 4) if total else 0.0,
                   "gflop_per_call": significant(conv_flops[label] / calls / 1e9),
                   "achieved_gops": significant(conv_flops[label] / (ms / 1e3) / 1e9) if ms > 0 else None}
                  for label, ms in convs],
        "runs": calls,
    }


def profile_graphs(folder: Path, manifest: Manifest, precisions: list[str], threads: int, runs: int,
                   openvino_precisions: list[str] = ()) -> dict:
    """Profile of every graph and precision at batch 1 (ORT's profiler); with
    openvino_precisions also OpenVINO's per-layer counters (keys "openvino encoder_int8" ...)."""
    out: dict[str, dict] = {}
    for precision in precisions:
        for spec in GRAPHS:
            feed = contract_inputs(spec, manifest, 1)
            out[f"{spec.name}_{precision}"] = op_profile(folder / spec.file_for(precision), feed, threads, runs)
    for precision in openvino_precisions:
        for graph in GRAPHS_BY_NAME:
            out[f"openvino {graph}_{precision}"] = openvino_profile(folder, manifest, graph, precision, threads, runs)
    return out


def openvino_profile(folder: Path, manifest: Manifest, graph: str, precision: str, threads: int, runs: int,
                     top: int = 8) -> dict:
    """Where a graph's time goes on OpenVINO, from its per-layer performance counters (the
    kernel each layer ran, e.g. brgconv_avx512_amx_I8): time per layer type, per kernel,
    the share spent in AMX kernels, and the slowest layers that are not on AMX."""
    from fhtp.runtime.sessions import GRAPH_PRECISION, SessionSettings, openvino_compile

    spec = GRAPHS_BY_NAME[graph]
    shapes = {t.name: list(manifest.resolve_shape(t, N=1, B=1)) for t in spec.inputs}
    compiled = openvino_compile(folder / graph_file(graph, GRAPH_PRECISION[precision]),
                                SessionSettings(engine="openvino", intra_op_threads=threads, compile_cache=False),
                                precision, shapes, perf_counters=True).model
    request = compiled.create_infer_request()
    feed = contract_inputs(spec, manifest, 1)
    request.infer(feed)  # the first run (lazy init) is left out
    per_type: dict[str, float] = defaultdict(float)
    per_kernel: dict[str, float] = defaultdict(float)
    per_layer: dict[tuple[str, str, str], float] = defaultdict(float)
    for _ in range(runs):
        request.infer(feed)
        for p in request.profiling_info:
            ms = p.real_time.total_seconds() * 1e3
            if ms <= 0:
                continue
            per_type[p.node_type] += ms
            per_kernel[p.exec_type] += ms
            per_layer[(p.node_name, p.node_type, p.exec_type)] += ms
    total = sum(per_type.values())
    amx = sum(ms for kernel, ms in per_kernel.items() if "amx" in kernel.lower())
    slow = sorted(((k, ms) for k, ms in per_layer.items() if "amx" not in k[2].lower()), key=lambda kv: -kv[1])
    return {
        "kernel_ms_per_call": round(total / runs, 4),
        "ops": [{"op": op, "ms_per_call": round(ms / runs, 4), "share": round(ms / total, 4) if total else 0.0}
                for op, ms in sorted(per_type.items(), key=lambda kv: -kv[1])[:top]],
        "kernels": [{"kernel": k, "ms_per_call": round(ms / runs, 4), "share": round(ms / total, 4) if total else 0.0,
                     "amx": "amx" in k.lower()} for k, ms in sorted(per_kernel.items(), key=lambda kv: -kv[1])[:top]],
        "amx_share": round(amx / total, 4) if total else 0.0,
        "slowest_not_amx": [{"layer": name, "op": op, "kernel": kernel, "ms_per_call": round(ms / runs, 4)}
                            for (name, op, kernel), ms in slow[:5]],
        "runs": runs,
        "source": "OpenVINO per-layer performance counters (PERF_COUNT)",
    }
