"""ONNX Runtime and OpenVINO side by side on one bundle, short enough for a loaded machine:
the figures behind the README's engine table.

    python -m fhtp.benchmarks.engines --model BUNDLE [--threads 2] [--rounds 40] [--clip-seconds 8] [--out FILE.json]

In one process, every graph at every engine and precision (ORT fp32/int8, OpenVINO
fp32/bf16/int8; batch 1) is timed in interleaved rounds (fhtp.benchmarks.timing.
time_interleaved), so load from other jobs falls on all alike; medians and p95 are
reported. OpenVINO's per-layer counters say which layers ran on AMX. Then the engine end
to end, each run in a fresh process (fhtp.benchmarks.endtoend): a 960x540 file at
spacing 2 (sampled fps against min(inference bound, decode bound)), OpenVINO's first and
cached start, a live 30 fps INT8 run (CPU load), peak RSS; the PyTorch whole-window
update for the per-update ratio (with torch), and MediaPipe Hands where importable.
The same pieces make up `fhtp-bench --engines ort,openvino`; this runs only them.
"""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import click

from fhtp.runtime.bundle import BundleError, load_manifest
from fhtp.runtime.errors import FhtpCommand, FhtpError
from fhtp.runtime.sessions import OPENVINO_EXTRA, openvino_missing

from .endtoend import pipeline_bounds, render_clip, run_engine, stage_shares
from .graph_latency import bench_graphs
from .machine import describe_machine, load_average
from .peers import mediapipe_hands
from .profile import openvino_profile
from .timing import TimingPlan

PLAN = [("ort", "fp32"), ("ort", "int8"), ("openvino", "fp32"), ("openvino", "bf16"), ("openvino", "int8")]


def measure(bundle: Path, threads: int, rounds: int, clip_seconds: float, log=print) -> dict:
    manifest = load_manifest(bundle)
    has_int8 = "int8" in manifest.precisions
    plan = [(e, p) for e, p in PLAN if p != "int8" or has_int8]
    engine_precisions: dict[str, list[str]] = {}
    for e, p in plan:
        engine_precisions.setdefault(e, []).append(p)
    result = {"bundle": str(bundle), "preset": manifest.config.get("preset"), "threads": threads,
              "machine": {**describe_machine(), "date": time.strftime("%Y-%m-%d %H:%M")}}
    log(f"per graph: {len(plan)} engine/precision pairs x 3 graphs, interleaved, {rounds} rounds")
    timings = bench_graphs(bundle, manifest, [], [threads], 1, TimingPlan(3, rounds, rounds, 0.0), log=log,
                           engine_precisions=engine_precisions)
    result["graphs"] = [t.to_dict() for t in timings]
    result["load_average_after_graphs"] = list(load_average())
    result["limits"] = _limits(threads, log)
    result["openvino_profile"] = {f"{g}_{p}": openvino_profile(bundle, manifest, g, p, threads, 10)
                                  for p in engine_precisions["openvino"] for g in ("encoder", "local", "global")}
    k, W, H = manifest.stream.segment_length, manifest.input.width, manifest.input.height
    runs = []
    with tempfile.TemporaryDirectory(prefix="fhtp-engines-") as tmp:
        clip = render_clip(Path(tmp) / "clip.mp4", 2 * W, 2 * H, 30.0, clip_seconds)

        def cache_for(engine: str, precision: str) -> Path | None:  # OpenVINO's compile cache, one per precision
            return Path(tmp) / f"cache-{precision}" if engine == "openvino" else None

        for engine, precision in plan:
            cache = cache_for(engine, precision)
            starts = ("empty", "warm") if engine == "openvino" else ("",)
            for start in starts:  # OpenVINO: the first start compiles, the second loads the cache
                r = run_engine(bundle, clip, precision=precision, threads=threads, engine=engine, cache_dir=cache,
                               allow_low_agreement=True)
                runs.append(_run_record(r, "file", timings, k, threads))
                log(f"  {engine} {precision} file{' cache ' + start if start else ''}: {r.sampled_fps:.1f} sampled fps, "
                    f"first result {r.cold_start['first_result']} s, peak RSS {r.peak_rss_mb:.0f} MB")
        # The decoder's threads: the engine's default (one) against FFmpeg's own choice (one per
        # core, which takes cores from inference), on the fastest precision of each engine.
        for engine, precision in [("ort", "int8" if has_int8 else "fp32"), ("openvino", "int8" if has_int8 else "bf16")]:
            cache = cache_for(engine, precision)
            r = run_engine(bundle, clip, precision=precision, threads=threads, engine=engine, cache_dir=cache,
                           allow_low_agreement=True, decode_threads=0)
            runs.append(_run_record(r, "file", timings, k, threads))
            log(f"  {engine} {precision} file, decoder threads FFmpeg's choice: {r.sampled_fps:.1f} sampled fps")
        for engine, precision in [("ort", "int8"), ("openvino", "int8"), ("openvino", "bf16")]:
            if precision == "int8" and not has_int8:
                continue
            r = run_engine(bundle, clip, precision=precision, threads=threads, engine=engine, live=True, fps=30.0,
                           cache_dir=cache_for(engine, precision),
                           allow_low_agreement=True)
            runs.append(_run_record(r, "live", timings, k, threads))
            log(f"  {engine} {precision} live 30 fps: CPU {r.cpu_percent / r.cores:.0f} % of the machine, "
                f"dropped {r.frames['dropped']}")
        result["mediapipe_hands"] = mediapipe_hands(clip, threads)
    result["end_to_end"] = runs
    result["clip"] = {"width": 2 * W, "height": 2 * H, "fps": 30.0, "seconds": clip_seconds, "spacing":
                      manifest.stream.spacing}
    result["pytorch_whole_window"] = _whole_window(manifest, threads)
    result["load_average_at_end"] = list(load_average())
    return result


def _limits(threads: int, log) -> list[dict]:
    """The machine's limit per precision at `threads`: fhtp-bench's large conv and matmul
    kernels through ORT (FP32, INT8) and OpenVINO (bf16, INT8), fastest call."""
    from .peak import run_kernels

    return [k.to_dict() for k in run_kernels([threads], quick=False, log=log, openvino=True, with_torch=False).results]


def _run_record(r, kind: str, timings, k: int, threads: int) -> dict:
    settings = r.summary.get("settings", {})
    d = {"engine": r.engine, "precision": r.precision, "kind": kind, "compile_cache": r.compile_cache,
         "decode_threads": settings.get("decode_threads"), "decoder_threads": settings.get("decoder_threads"),
         "sampled_fps": round(r.sampled_fps, 2), "frames": r.frames, "peak_rss_mb": round(r.peak_rss_mb, 1),
         "cpu_of_machine": round(r.cpu_percent / 100 / r.cores, 3), "cold_start_s": r.cold_start,
         "update_ms": None if r.update_ms is None else round(r.update_ms, 2),
         "stage_shares": {s: round(v, 3) for s, v in stage_shares(r.summary["latency_ms"], r.wall_s).items()},
         "latency_ms": {s: r.summary["latency_ms"].get(s) for s in ("decode", "encoder", "local", "global")}}
    med = {t.graph: t.latency.median_ms for t in timings if t.engine == r.engine and t.precision == r.precision}
    decode = (r.summary["latency_ms"].get("decode") or {}).get("p50_ms")
    if len(med) == 3:
        bounds = pipeline_bounds(med["encoder"], med["local"], med["global"], k, decode_ms=decode)
        name = min(bounds, key=bounds.get)
        d["bounds_fps"] = {n: round(v, 1) for n, v in bounds.items()}
        d["bound_by"], d["bound_share"] = name, round(r.sampled_fps / bounds[name], 3)
    return d


def _whole_window(manifest, threads: int) -> dict:
    """PyTorch eager re-running the whole window per action update (3 calls; needs torch)."""
    try:
        import torch

        from .reference import reference_model
    except ImportError:
        return {"skipped": "torch is not installed"}
    from .timing import time_calls

    model = reference_model(manifest.config)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    K, W, H = manifest.stream.clip_length, manifest.input.width, manifest.input.height
    clip = torch.randint(0, 256, (1, K, H, W, 3), dtype=torch.uint8)
    valid = torch.ones(1, K, dtype=torch.bool)
    intrinsics = torch.eye(3).unsqueeze(0)
    try:
        with torch.no_grad():
            lat = time_calls(lambda: model(clip, valid, intrinsics), TimingPlan(1, 3, 3, 0.0))
    finally:
        torch.set_num_threads(before)  # the caller's setting, not this measurement's
    return {"median_ms": round(lat.median_ms, 1), "min_ms": round(lat.min_ms, 1), "n": lat.n}


def markdown(result: dict) -> str:
    g = {(r["engine"], r["precision"], r["graph"]): r for r in result["graphs"]}
    cols = [(e, p) for e, p in PLAN if (e, p, "encoder") in g]
    head = ["graph"] + [f"{'ORT' if e == 'ort' else 'OpenVINO'} {p}" for e, p in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for graph in ("encoder", "local", "global"):
        lines.append("| " + graph + " | " + " | ".join(
            f"{g[(e, p, graph)]['median_ms']:.1f} / {g[(e, p, graph)]['p95_ms']:.1f}" for e, p in cols) + " |")
    files = [r for r in result.get("end_to_end", []) if r["kind"] == "file"]
    if files:
        lines += ["", "| engine | precision | compile cache | decoder threads | sampled fps | inference bound fps | "
                  "decode bound fps | of min(bounds) |", "|---|---|---|---:|---:|---:|---:|---:|"]
        for r in files:
            b = r.get("bounds_fps", {})
            threads = r.get("decoder_threads")
            lines.append(f"| {r['engine']} | {r['precision']} | {r['compile_cache'] or '-'} | "
                         f"{threads if threads else '-'}{' (FFmpeg default)' if r.get('decode_threads') == 0 else ''} | "
                         f"{r['sampled_fps']:.1f} | {b.get('inference', 0):.1f} | {b.get('decode', 0):.1f} | "
                         f"{100 * r.get('bound_share', 0):.0f} % ({r.get('bound_by', '-')}) |")
    return "\n".join(lines)


@click.command("fhtp-bench-engines", cls=FhtpCommand)
@click.option("--model", "bundle", type=click.Path(path_type=Path, file_okay=False), required=True)
@click.option("--threads", type=click.IntRange(min=1), default=2, show_default=True)
@click.option("--rounds", type=click.IntRange(min=5), default=40, show_default=True)
@click.option("--clip-seconds", type=click.FloatRange(min=2), default=8.0, show_default=True)
@click.option("--out", type=click.Path(path_type=Path, dir_okay=False), default=None, help="Write the figures as JSON here.")
def main(bundle: Path, threads: int, rounds: int, clip_seconds: float, out: Path | None) -> None:
    """Time a bundle on ONNX Runtime and OpenVINO side by side; print the per-graph table (median / p95 ms)."""
    if (missing := openvino_missing()):
        raise click.UsageError(f"{missing}; install the extra: {OPENVINO_EXTRA}")
    try:
        result = measure(bundle, threads, rounds, clip_seconds, log=lambda m: click.echo(m, err=True))
    except BundleError as e:
        raise FhtpError(str(e)) from None
    click.echo(markdown(result))
    if out is not None:
        out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
