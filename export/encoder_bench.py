"""The export's encoder targets, measured: our encoder graph (FP32 and INT8) against a plain
torchvision-style ResNet-18 export, under the ONNX Runtime session settings that matter.

    python -m fhtp.export.encoder_bench [--preset paper-fpha] [--threads 2] [--runs 60] [--out FILE.json]

All sessions are timed in one process with their runs interleaved (in a fresh random order
each round), so machine load hits every variant alike; each variant reports median, p95 and min over `runs` after warm-up,
batch 1. The baseline is torchvision's resnet18 (random init, float NCHW input, classifier
included), exported with the same exporter: what "plain ResNet-18 in ORT" means.
"""
from __future__ import annotations

import json
import platform
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from .sessions import make_session


@dataclass(frozen=True)
class Variant:
    name: str
    graph: str  # "baseline", "fp32", "int8"
    opt_level: str = "all"
    spinning: bool = True
    threads: int = 2


def variants(threads: int) -> list[Variant]:
    """The comparison (baseline vs ours at the defaults) and the settings sweep."""
    out = [Variant("torchvision resnet18 fp32", "baseline", threads=threads),
           Variant("fhtp encoder fp32", "fp32", threads=threads),
           Variant("fhtp encoder int8", "int8", threads=threads)]
    for graph in ("fp32", "int8"):
        out += [Variant(f"fhtp encoder {graph}, spinning off", graph, spinning=False, threads=threads),
                Variant(f"fhtp encoder {graph}, opt extended", graph, opt_level="extended", threads=threads),
                Variant(f"fhtp encoder {graph}, opt basic", graph, opt_level="basic", threads=threads)]
    if threads != 1:
        out += [Variant(f"fhtp encoder {graph}, 1 thread", graph, threads=1) for graph in ("fp32", "int8")]
    return out


def export_graphs(preset: str, folder: Path, calibration_frames: int) -> dict[str, Path]:
    """The three ONNX files the comparison runs: baseline, our FP32 encoder, our INT8 encoder."""
    import torch
    import torchvision

    from fhtp.models.config import preset_config
    from fhtp.models.network import FHTP

    from .graphs import quiet_exporter, export_graph
    from .inputs import generated_frames
    from .quantize import QuantSettings, quantize_qdq

    cfg = preset_config(preset)
    torch.manual_seed(0)
    model = FHTP(cfg).eval()
    paths = {"fp32": folder / "encoder.onnx", "int8": folder / "encoder_int8.onnx", "baseline": folder / "resnet18.onnx"}
    export_graph(model, "encoder", paths["fp32"])
    frames, _ = generated_frames(cfg, calibration_frames, seed=0)
    quantize_qdq(paths["fp32"], paths["int8"], [{"image": f[None]} for f in frames], QuantSettings())
    baseline = torchvision.models.resnet18().eval()
    with quiet_exporter(), torch.no_grad():
        torch.onnx.export(baseline, (torch.randn(1, 3, cfg.input_height, cfg.input_width),), str(paths["baseline"]),
                          input_names=["x"], output_names=["logits"], opset_version=18, dynamo=False)
    return paths


def measure(paths: dict[str, Path], height: int, width: int, runs: int, threads: int) -> list[dict]:
    rng = np.random.default_rng(0)
    feeds = {"baseline": {"x": rng.standard_normal((1, 3, height, width)).astype(np.float32)},
             "fp32": {"image": rng.integers(0, 256, (1, height, width, 3), dtype=np.uint8)}}
    feeds["int8"] = feeds["fp32"]
    chosen = variants(threads)
    sessions = [make_session(paths[v.graph], threads=v.threads, opt_level=v.opt_level, spinning=v.spinning)
                for v in chosen]
    for s, v in zip(sessions, chosen):
        for _ in range(5):
            s.run(None, feeds[v.graph])
    times = [[] for _ in chosen]
    order = list(range(len(chosen)))
    for _ in range(runs):
        rng.shuffle(order)  # no variant always runs right after the same neighbour
        for i in order:
            t = time.perf_counter()
            sessions[i].run(None, feeds[chosen[i].graph])
            times[i].append((time.perf_counter() - t) * 1e3)
    return [{"variant": v.name, "graph": v.graph, "threads": v.threads, "opt_level": v.opt_level, "spinning": v.spinning,
             "median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)), "min_ms": float(np.min(t))}
            for v, t in zip(chosen, times)]


def machine() -> dict:
    import os

    import onnxruntime as ort

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {"cpu": cpu, "cores": os.cpu_count(), "onnxruntime": ort.__version__, "load_average": load,
            "date": time.strftime("%Y-%m-%d %H:%M")}


def markdown(rows: list[dict]) -> str:
    base = next(r for r in rows if r["graph"] == "baseline")
    lines = ["| variant | threads | median ms | p95 ms | min ms | vs baseline (median) |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {r['threads']} | {r['median_ms']:.1f} | {r['p95_ms']:.1f} | {r['min_ms']:.1f} | "
                     f"{r['median_ms'] / base['median_ms']:.2f}x |")
    return "\n".join(lines)


@click.command()
@click.option("--preset", default="paper-fpha", show_default=True)
@click.option("--threads", type=int, default=2, show_default=True)
@click.option("--runs", type=int, default=60, show_default=True)
@click.option("--calibration-frames", type=int, default=32, show_default=True)
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Write the figures as JSON here.")
def main(preset: str, threads: int, runs: int, calibration_frames: int, out: Path | None) -> None:
    """Time the encoder graphs against plain ResNet-18 and print a Markdown table."""
    from fhtp.models.config import preset_config

    cfg = preset_config(preset)
    with tempfile.TemporaryDirectory() as tmp:
        paths = export_graphs(preset, Path(tmp), calibration_frames)
        rows = measure(paths, cfg.input_height, cfg.input_width, runs, threads)
    result = {"preset": preset, "input": [cfg.input_width, cfg.input_height], "runs": runs, "batch": 1,
              "machine": machine(), "rows": rows}
    click.echo(markdown(rows))
    click.echo(f"machine: {json.dumps(result['machine'])}")
    if out is not None:
        out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
