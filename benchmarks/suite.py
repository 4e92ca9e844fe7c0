"""The whole benchmark: machine limit, per-graph latency, end to end, PyTorch baselines,
scaling, then ratios and targets, written as bench.json + bench.md + plots. Its parts:
options.py (what to run), bundle_source.py (the bundle under test), machine.py (the
machine and its load per section), targets.py (the targets table and its rows), report.py.

    report = run_benchmark(BenchOptions(model=Path("bundle/"), out=Path("bench/")))

Sections that need torch (the PyTorch baselines, scaling, FLOP counting when the
manifest lacks costs, --preset) are skipped without it, and the report says so.
"""
from __future__ import annotations

import datetime as dt
import tempfile
from pathlib import Path
from typing import Callable

from fhtp.runtime.bundle import Manifest, graph_file

from .bundle_source import BenchBundle, have_torch
from .graph_flops import bench_costs
from .endtoend import EngineRun, EngineRunError, pipeline_bounds, render_clip, run_engine
from .graph_latency import GraphTiming, bench_graphs
from .machine import LoadMonitor, describe_machine, wait_for_quiet
from .options import BenchError, BenchOptions, Plans
from .peak import peak_section, run_kernels
from .profile import profile_graphs
from .report import write_report
from .targets import finite, targets
from .timing import TimingPlan

REPORT_VERSION = 1
ENGINE_LABELS = {"ort": "ORT", "openvino": "OpenVINO"}
LIVE_FPS = 30.0
INT8_OPS = frozenset({"QLinearConv", "QLinearMatMul", "MatMulInteger", "ConvInteger", "DynamicQuantizeLinear",
                      "QuantizeLinear", "MatMulIntegerToFloat", "QGemm"})


# ---------------------------------------------------------------------- helpers
def _graph_is_quantized(path: Path) -> bool | None:
    """Whether a graph holds integer ops (None: the onnx package is not there to look)."""
    try:
        import onnx
    except ImportError:
        return None
    proto = onnx.load(str(path), load_external_data=False)
    return any(node.op_type in INT8_OPS for node in proto.graph.node)


# ---------------------------------------------------------------------- the run
def run_benchmark(options: BenchOptions, log: Callable[[str], None] = print) -> dict:
    """Run every section and write the report into options.out; returns the report."""
    plans = Plans.for_mode(options.quick)
    if options.clip is not None:
        probe_clip(options.clip)  # refuse a bad clip before minutes of measuring
    wait = options.wait_quiet_s if options.wait_quiet_s is not None else (0.0 if options.quick else 600.0)
    quiet = wait_for_quiet(options.max_load, wait, log)
    machine = describe_machine()
    bundle = BenchBundle(options, log)
    try:
        return _run(options, plans, machine, quiet, bundle, log)
    finally:
        bundle.close()


def _run(options: BenchOptions, plans: Plans, machine: dict, quiet: dict, bundle: BenchBundle,
         log: Callable[[str], None]) -> dict:
    manifest: Manifest = bundle.manifest
    folder = bundle.folder
    cfg = manifest.config
    precisions = list(options.precisions or manifest.precisions)
    missing = [p for p in precisions if p not in manifest.precisions]
    if missing:
        raise BenchError(f"--precision {', '.join(missing)}: the bundle {folder} has only {', '.join(manifest.precisions)}")
    T = options.main_threads
    engine_precisions = engine_precision_plan(options.engines, precisions)
    monitor = LoadMonitor()
    skipped: list[str] = []
    samples: dict[str, list[float]] = {}
    torch_ok = have_torch()
    if not torch_ok:
        skipped.append("PyTorch baselines, scaling and FLOP counting (when the manifest has no costs): torch is not installed")

    from fhtp.runtime.sessions import SessionSettings

    ort = {**SessionSettings(intra_op_threads=T, spinning=options.spinning).to_dict(),
           "provider": "CPUExecutionProvider", "io_binding": True}
    log(f"fhtp-bench: {bundle.description}, precisions {', '.join(precisions)}, threads {options.threads_list} "
        f"(main {T}), {'quick' if options.quick else 'full'} run")
    log(f"ORT settings: {ort}")

    model = bundle.model
    if torch_ok and model is None:
        from .reference import reference_model

        from fhtp.models.checkpoint import CheckpointError

        try:
            model = reference_model(cfg, str(options.checkpoint) if options.checkpoint else None)
        except CheckpointError as e:
            raise BenchError(f"--checkpoint: {e}") from None

    # -- machine limit (measured again after the per-graph tables in a full run; the best counts)
    with monitor.section("machine limit", log):
        peak_run = run_kernels(options.threads_list, options.quick, log=log, openvino="openvino" in options.engines)

    # -- costs
    cost = bench_costs(manifest, model if torch_ok else None)
    if cost.get("skipped"):
        skipped.append(f"shares of the limit: {cost['skipped']}")

    # -- per graph
    with monitor.section("per graph", log):
        timings = bench_graphs(folder, manifest, precisions, options.threads_list,
                               options.micro_batch, plans.graphs, options.spinning, log=log,
                               extra_encoder_batches=(options.engine_micro_batch,), engine_precisions=engine_precisions)
    measurements = 1
    if not options.quick:
        with monitor.section("machine limit, again", log):
            peak_run = peak_run.best_with(run_kernels(options.threads_list, options.quick, log=log,
                                                      openvino="openvino" in options.engines))
        measurements = 2
    limits = peak_section(peak_run, machine["kernel_flags"], measurements)
    skipped += limits["skipped"]
    quantized = {(g, p): (_graph_is_quantized(folder / graph_file(g, p)) if p != "fp32" else False)
                 for p in precisions for g in ("encoder", "local", "global")}
    quantized.update({(g, "bf16"): False for g in ("encoder", "local", "global")})
    graphs = [_graph_entry(t, cost, limits["limits"], quantized) for t in timings]
    for t in timings:
        if t.threads == T and t.batch == 1:
            samples[f"{'' if t.engine == 'ort' else t.engine + ' '}{t.graph} {t.precision}"] = t.latency.samples_ms
    with monitor.section("profile", log):
        profile = {"threads": T, "graphs": profile_graphs(folder, manifest, precisions, T, plans.profile_runs,
                                                          engine_precisions.get("openvino", []))}
    for name, prof in profile["graphs"].items():
        top = ", ".join(f"{o['op']} {100 * o['share']:.0f} %" for o in prof["ops"][:3])
        amx = f"; AMX kernels {100 * prof['amx_share']:.0f} % of it" if "amx_share" in prof else ""
        log(f"  {name:<14} kernel time {prof['kernel_ms_per_call']:.2f} ms/call: {top}{amx}")

    # -- end to end
    with monitor.section("end to end", log):
        end_to_end, file_runs, live_runs = _end_to_end(options, folder, manifest, engine_precisions, T, plans, log)
    for r in live_runs:
        key = f"live {'' if r.engine == 'ort' else r.engine + ' '}{r.precision} {r.pose_mode}"
        if r.frame_to_pose:
            samples[f"frame→pose {key}"] = r.frame_to_pose.samples_ms
        if r.frame_to_action:
            samples[f"frame→action {key}"] = r.frame_to_action.samples_ms
    k = manifest.stream.segment_length
    end_to_end["file"] = [_run_entry(r, timings, T, k) for r in file_runs]
    end_to_end["live"] = [_run_entry(r, timings, T, k) for r in live_runs]

    # -- PyTorch baselines
    reference = None
    if torch_ok:
        from .reference import bench_reference

        with monitor.section("PyTorch baselines", log):
            reference = bench_reference(model, T, options.engine_micro_batch, plans.reference, plans.window)
        log(f"  whole window: {reference.whole_window.median_ms:.1f} ms per update; "
            f"eager streaming: {reference.streaming_update_ms:.1f} ms per update")
    baselines = _baselines(reference, timings, file_runs, manifest, T, options.engine_micro_batch,
                           "checkpoint " + str(options.checkpoint) if options.checkpoint else "random init of the bundle's config",
                           engine_precisions)

    # -- MediaPipe Hands as a peer (optional: only where mediapipe is importable)
    from .peers import mediapipe_hands

    with tempfile.TemporaryDirectory(prefix="fhtp-bench-peer-") as tmp:
        clip_info, clip_path = _clip(options.clip, manifest, min(plans.clip_seconds, 5.0), Path(tmp))
        peers = {"mediapipe_hands": mediapipe_hands(clip_path, T, quick=options.quick)}
    if peers["mediapipe_hands"].get("skipped"):
        skipped.append(f"MediaPipe Hands peer row: {peers['mediapipe_hands']['skipped']}")

    # -- scaling
    if torch_ok:
        from .scaling import bench_scaling

        with monitor.section("scaling", log):
            points = bench_scaling(folder, cfg, T, plans.scaling, options.quick, log=log)
        scaling = {"threads": T, "points": [_scaling_entry(p, timings, manifest, T) for p in points],
                   "note": "FP32; each point exported from a random-init model of the bundle's config with one "
                           "field changed (the bundle's own graph at its size and K)"}
    else:
        scaling = {"threads": T, "points": [], "skipped": "torch is not installed (each point is an export)"}

    report = {
        "run": {"tool": "fhtp-bench", "version": REPORT_VERSION, "mode": "quick" if options.quick else "full",
                "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), "command": options.command},
        "machine": {**machine, "quiet_wait": quiet},
        "settings": {"engines": list(options.engines), "engine_precisions": engine_precisions,
                     "threads": options.threads_list, "main_threads": T, "micro_batch": options.micro_batch,
                     "engine_micro_batch": options.engine_micro_batch, "precisions": precisions,
                     "spinning": options.spinning, "ort": ort,
                     "timing": {k: v.__dict__ for k, v in plans.__dict__.items() if isinstance(v, TimingPlan)}},
        "bundle": {"path": str(options.model) if options.model else None, "preset": options.preset,
                   "description": bundle.description, "export_s": finite(bundle.export_s),
                   "input": f"{manifest.input.width}x{manifest.input.height}",
                   "k": manifest.stream.segment_length, "K": manifest.stream.clip_length,
                   "spacing": manifest.stream.spacing, "precisions": manifest.precisions,
                   "graph_mb": {p: round(sum((folder / graph_file(g, p)).stat().st_size for g in
                                             ("encoder", "local", "global")) / 2**20, 2) for p in manifest.precisions},
                   "quantized_graphs": {f"{g}_{p}": q for (g, p), q in quantized.items() if p != "fp32"}},
        "load": monitor.to_dict(),
        "limits": limits,
        "cost": cost,
        "graphs": graphs,
        "profile": profile,
        "end_to_end": end_to_end,
        "baselines": baselines,
        "peers": peers,
        "agreement": _agreement_section(manifest, engine_precisions),
        "scaling": scaling,
        "skipped": skipped,
    }
    report["targets"] = targets(report, T)
    write_report(report, samples, options.out)
    for t in report["targets"]:
        log(f"  target {t['name']}: {t['measured']} (wanted {t['wanted']}) -> "
            f"{'met' if t['met'] else 'MISSED' if t['met'] is False else 'n/a'}")
    for line in report["skipped"]:
        log(f"  skipped: {line}")
    log(f"report: {options.out}")
    return report


def engine_precision_plan(engines: tuple[str, ...], precisions: list[str]) -> dict[str, list[str]]:
    """The precisions timed per engine: ORT at the bundle's (or the chosen) precisions,
    OpenVINO at the same plus bf16 (its inference precision on the FP32 graphs)."""
    plan = {}
    for engine in engines:
        if engine == "ort":
            plan["ort"] = list(precisions)
        else:
            plan[engine] = [p for p in ("fp32", "bf16", "int8") if p in precisions or (p == "bf16" and "fp32" in precisions)]
    return plan


def _agreement_section(manifest: Manifest, engine_precisions: dict[str, list[str]]) -> dict:
    """Per engine and precision: the agreement with FP32 the export recorded and whether the
    runtime would refuse it (the benchmark runs it regardless, with --allow-low-agreement)."""
    from fhtp.runtime.agreement import engine_agreement, precision_refusal

    out = {}
    for engine, chosen in engine_precisions.items():
        for precision in chosen:
            if precision == "fp32":
                continue
            figures = engine_agreement(manifest, engine, precision) or {}
            out[f"{engine} {precision}"] = {
                "figures": {k: figures.get(k) for k in ("action_agreement", "hand_type_agreement", "object_agreement",
                                                        "joints_mean_diff_mm", "precision_used") if k in figures},
                "refused_at_run_time": precision_refusal(manifest, engine, precision)}
    return out


def _end_to_end(options: BenchOptions, folder: Path, manifest: Manifest, engine_precisions: dict[str, list[str]],
                T: int, plans: Plans, log: Callable[[str], None]) -> tuple[dict, list[EngineRun], list[EngineRun]]:
    """Per engine: file runs (throughput, nothing dropped) and live 30 fps runs of every
    precision, plus a live run in sliding pose mode of its fastest precision; each in a
    fresh process. OpenVINO's file run of a precision starts with an empty compile cache
    (first start) and its live run reuses it (cached start)."""
    file_runs: list[EngineRun] = []
    live_runs: list[EngineRun] = []
    with tempfile.TemporaryDirectory(prefix="fhtp-bench-clip-") as tmp:
        clip, clip_path = _clip(options.clip, manifest, plans.clip_seconds, Path(tmp))
        for engine, precisions in engine_precisions.items():
            plan = [(p, "segment", False, options.engine_micro_batch) for p in precisions]
            plan += [(p, "segment", True, options.engine_micro_batch) for p in precisions]
            plan.append((precisions[-1], "sliding", True, 1))  # int8 where the bundle has it
            for precision, pose_mode, live, micro_batch in plan:
                cache = Path(tmp) / f"cache-{engine}-{precision}" if engine == "openvino" else None
                try:
                    run = run_engine(folder, clip_path, precision=precision, threads=T, micro_batch=micro_batch,
                                     pose_mode=pose_mode, live=live, fps=LIVE_FPS if live else None, engine=engine,
                                     cache_dir=cache, allow_low_agreement=True)
                except EngineRunError as e:
                    raise BenchError(str(e)) from None
                _log_run(run, log)
                (live_runs if live else file_runs).append(run)
    runs = file_runs + live_runs
    summary = {"clip": clip,
               "cold_start": [{"engine": r.engine, "precision": r.precision, "run": _run_name(r),
                               "compile_cache": r.compile_cache, **r.cold_start} for r in runs],
               "torch_imported_by_engine": any(r.torch_imported for r in runs)}
    return summary, file_runs, live_runs


def probe_clip(path: Path) -> dict:
    """Size, rate and length of a given video (BenchError when OpenCV cannot read it)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    ok = cap.isOpened() and cap.grab()
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps, frames = cap.get(cv2.CAP_PROP_FPS) or LIVE_FPS, int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    if not ok or width <= 0 or frames <= 0:
        raise BenchError(f"--clip {path}: OpenCV cannot read it as a video")
    return {"path": str(path), "width": width, "height": height, "fps": fps, "seconds": frames / fps,
            "note": "given with --clip"}


def _clip(given: Path | None, manifest: Manifest, seconds: float, tmp: Path) -> tuple[dict, Path]:
    """The clip of the end-to-end runs: a given video file, or one rendered at twice the
    input size (so decode, crop and resize are part of every run)."""
    if given is not None:
        return probe_clip(given), given
    W, H = manifest.input.size
    path = render_clip(tmp / "clip.mp4", 2 * W, 2 * H, LIVE_FPS, seconds)
    return ({"path": None, "width": 2 * W, "height": 2 * H, "fps": LIVE_FPS, "seconds": seconds,
             "note": "generated (fhtp.benchmarks.endtoend.render_clip), mp4v, 2x the input size: decode, "
                     "crop and resize are part of every run"}, path)


def _run_name(r: EngineRun) -> str:
    return f"live {r.fps:.0f} fps, {r.pose_mode}" if r.live else f"file, {r.pose_mode}"


def _log_run(r: EngineRun, log: Callable[[str], None]) -> None:
    kind = f"live {r.fps:.0f} fps" if r.live else "file"
    cache = f", compile cache {r.compile_cache}" if r.compile_cache else ""
    log(f"  {r.engine} {r.precision} {kind} {r.pose_mode}{cache}: {r.sampled_fps:.1f} sampled fps, dropped "
        f"{r.frames['dropped']}/{r.frames['sampled']}, CPU {r.cpu_percent:.0f} % of a core, "
        f"peak RSS {r.peak_rss_mb:.0f} MB, first result {r.cold_start['first_result']} s")


def _timing(timings: list[GraphTiming], graph: str, precision: str, threads: int, batch: int = 1,
            engine: str = "ort") -> GraphTiming | None:
    return next((t for t in timings
                 if (t.engine, t.graph, t.precision, t.threads, t.batch) == (engine, graph, precision, threads, batch)), None)


def _graph_entry(t: GraphTiming, cost: dict, limits: dict, quantized: dict) -> dict:
    d = t.to_dict()
    c = cost["graphs"].get(t.graph)
    lim = limits.get(str(t.threads), {})
    if not c:
        return d
    is_int8 = bool(quantized.get((t.graph, t.precision)))
    if t.engine == "openvino" and (t.precision == "bf16" or is_int8):
        # OpenVINO's own kernel of that precision and kind: conv for the encoder, matmul for the rest
        key = f"openvino_{'int8' if is_int8 else 'bf16'}_{'conv' if t.graph == 'encoder' else 'matmul'}"
    else:
        key = ("int8_conv" if t.graph == "encoder" else "int8") if is_int8 else "fp32"
    achieved = c["flops"] * t.batch / (t.latency.median_ms / 1e3) / 1e9
    d["gflop_per_call"] = round(c["flops"] * t.batch / 1e9, 4)
    d["achieved_gops"] = round(achieved, 2)
    if key in lim:
        d["limit_kernel"] = lim[key]["kernel"]
        d["limit_gops"] = lim[key]["gops"]
        d["share_of_limit"] = round(achieved / lim[key]["gops"], 4)
    if is_int8 and "int8" in lim and key != "int8":
        d["share_of_best_int8"] = round(achieved / lim["int8"]["gops"], 4)
        d["best_int8_kernel"] = lim["int8"]["kernel"]
    return d


def _run_entry(r: EngineRun, timings: list[GraphTiming], threads: int, k: int = 0) -> dict:
    d = r.to_dict()
    if r.live:
        d.pop("update_ms", None)  # paced by the source, not a cost
        return d
    enc = _timing(timings, "encoder", r.precision, threads, r.micro_batch, r.engine)
    if enc is not None:
        bound = 1e3 * r.micro_batch / enc.latency.median_ms
        d["encoder_bound_fps"] = round(bound, 2)
        d["bound_share"] = round(r.sampled_fps / bound, 4)
    # The bound of the whole pipeline: inference (encoder per frame + the transformers once per
    # k frames, per-graph medians) or decoding (the reader thread's time per sampled frame),
    # whichever is lower; the target is a share of that, with the bound named.
    loc = _timing(timings, "local", r.precision, threads, 1, r.engine)
    glo = _timing(timings, "global", r.precision, threads, 1, r.engine)
    decode = (r.summary.get("latency_ms", {}).get("decode") or {}).get("p50_ms")
    if enc is not None and loc is not None and glo is not None and k:
        bounds = pipeline_bounds(enc.latency.median_ms, loc.latency.median_ms, glo.latency.median_ms, k,
                                 r.micro_batch, decode)
        name = min(bounds, key=bounds.get)
        d["pipeline_bound"] = {"fps": round(bounds[name], 2), "bound_by": name,
                               **{f"{n}_fps": round(v, 2) for n, v in bounds.items()}}
        d["pipeline_bound_share"] = round(r.sampled_fps / bounds[name], 4)
    # The same bound from the engine's own encoder calls in this run (same window of machine
    # load, decode thread running beside it): separates pipeline overhead from noise.
    in_run = (r.summary.get("latency_ms", {}).get("encoder") or {}).get("p50_ms")
    if in_run:
        d["in_run_encoder_bound_fps"] = round(1e3 * r.micro_batch / in_run, 2)
        d["in_run_bound_share"] = round(r.sampled_fps * in_run / (1e3 * r.micro_batch), 4)
    return d


def _graphs_update_ms(timings: list[GraphTiming], precision: str, threads: int, k: int, micro_batch: int,
                      engine: str = "ort") -> float | None:
    enc = _timing(timings, "encoder", precision, threads, micro_batch, engine)
    loc = _timing(timings, "local", precision, threads, 1, engine)
    glo = _timing(timings, "global", precision, threads, 1, engine)
    if not (enc and loc and glo):
        return None
    return k / micro_batch * enc.latency.median_ms + loc.latency.median_ms + glo.latency.median_ms


def _baselines(reference, timings, file_runs: list[EngineRun], manifest: Manifest, T: int, micro_batch: int,
               weights: str, engine_precisions: dict[str, list[str]] | None = None) -> dict:
    k = manifest.stream.segment_length
    rows = []
    whole = reference.whole_window.median_ms if reference else None
    if reference:
        rows.append({"pipeline": "PyTorch eager, whole window per update (K frames + both transformers)",
                     "update_ms": whole})
        rows.append({"pipeline": "PyTorch eager, streaming with the engine's caching", "update_ms": reference.streaming_update_ms})
    for engine, precisions in (engine_precisions or {"ort": list(manifest.precisions)}).items():
        label = ENGINE_LABELS[engine]
        for p in precisions:
            ms = _graphs_update_ms(timings, p, T, k, micro_batch, engine)
            if ms is not None:
                rows.append({"pipeline": f"{label} graphs {p.upper()} (k encoder calls + local + global, medians)",
                             "update_ms": ms, "engine": engine, "precision": p})
    for r in file_runs:
        if r.update_ms is not None:
            who = "" if r.engine == "ort" else f"{ENGINE_LABELS[r.engine]} "
            rows.append({"pipeline": f"engine end to end {who}{r.precision.upper()} (file run: wall ÷ updates, decode "
                                     f"included)", "update_ms": r.update_ms, "engine": r.engine, "precision": r.precision})
    for row in rows:
        row["update_ms"] = round(row["update_ms"], 3)
        if whole:
            row["speedup_vs_whole_window"] = round(whole / row["update_ms"], 2)
    out = {"threads": T, "k": k, "K": manifest.stream.clip_length, "ratios": rows}
    if reference:
        out["pytorch"] = {**reference.to_dict(), "weights": weights}
        fp32 = _graphs_update_ms(timings, "fp32", T, k, micro_batch)
        out["gains"] = {
            "streaming_design (whole window ÷ eager streaming)": round(whole / reference.streaming_update_ms, 2),
            "onnxruntime_fp32 (eager streaming ÷ ORT FP32 graphs)":
                round(reference.streaming_update_ms / fp32, 2) if fp32 else None,
        }
        int8 = _graphs_update_ms(timings, "int8", T, k, micro_batch)
        if int8 and fp32:
            out["gains"]["int8 (ORT FP32 ÷ ORT INT8 graphs)"] = round(fp32 / int8, 2)
    else:
        out["skipped"] = "torch is not installed: the PyTorch reference cannot run"
    return out


def _scaling_entry(p, timings, manifest: Manifest, T: int) -> dict:
    d = p.to_dict()
    if p.axis == "clip_length":
        k = manifest.stream.segment_length
        enc = _timing(timings, "encoder", "fp32", T)
        loc = _timing(timings, "local", "fp32", T)
        if enc and loc:
            d["update_ms"] = round(k * enc.latency.median_ms + loc.latency.median_ms + p.latency.median_ms, 3)
    return d
