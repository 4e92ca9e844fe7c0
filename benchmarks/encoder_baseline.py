"""The export's latency targets, measured: our encoder graph (FP32 and INT8) against a plain
torchvision-style ResNet-18 export, and all three graphs under the ONNX Runtime session
settings that matter (optimisation level, spinning, threads).

    python -m fhtp.benchmarks.encoder_baseline [--preset paper-fpha] [--threads 2] [--runs 60] [--out FILE.json]

All sessions are timed in one process with their runs interleaved (in a fresh random order
each round), so machine load hits every variant alike; each variant reports median, p95 and min over `runs` after warm-up,
batch 1. The baseline is torchvision's resnet18 (random init, float NCHW input, classifier
included), exported with the same exporter: what "plain ResNet-18 in ORT" means.
"""
from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from fhtp.runtime.errors import FhtpCommand, FhtpError
from fhtp.runtime.graph_spec import GRAPHS, GRAPHS_BY_NAME
from fhtp.runtime.sessions import SessionSettings, ort_session

from .machine import describe_machine


@dataclass(frozen=True)
class Variant:
    graph: str  # a key of GRAPH_NAMES
    opt_level: str = "all"
    spinning: bool = False  # the engine's default (SessionSettings)
    threads: int = 2

    @property
    def name(self) -> str:
        parts = [GRAPH_NAMES[self.graph]]
        if self.opt_level != "all":
            parts.append(f"opt {self.opt_level}")
        if self.spinning:
            parts.append("spinning on")
        return ", ".join(parts)


GRAPH_NAMES = {"baseline": "torchvision resnet18 fp32", "encoder_fp32": "fhtp encoder fp32",
               "encoder_int8": "fhtp encoder int8 (QDQ)", "local_fp32": "fhtp local fp32",
               "local_int8": "fhtp local int8 (dynamic MatMul)", "global_fp32": "fhtp global fp32",
               "global_int8": "fhtp global int8 (dynamic MatMul)"}


def variants(threads: int) -> list[Variant]:
    """The comparison (baseline vs ours at the defaults), then per graph of ours the settings sweep:
    optimisation level, spinning on (the engine's default is off), and 1 thread."""
    out = [Variant(g, threads=threads) for g in GRAPH_NAMES]
    for graph in list(GRAPH_NAMES)[1:]:
        out += [Variant(graph, spinning=True, threads=threads), Variant(graph, opt_level="extended", threads=threads),
                Variant(graph, opt_level="basic", threads=threads)]
        if threads != 1:
            out.append(Variant(graph, threads=1))
    return out


def export_graphs(preset: str, folder: Path, calibration_frames: int) -> tuple[dict[str, Path], object]:
    """The ONNX files the comparison runs (random-init model of `preset`) and their manifest."""
    import torch
    import torchvision

    from fhtp.export.graph_export import export_graph, quiet_exporter
    from fhtp.export.inputs import generated_frames
    from fhtp.export.manifest import model_manifest
    from fhtp.export.quantize import QuantSettings, quantize_dynamic_matmul, quantize_qdq
    from fhtp.models.checkpoint import random_init_checkpoint
    from fhtp.models.config import preset_config

    cfg = preset_config(preset)
    ckpt = random_init_checkpoint(cfg)
    model = ckpt.model
    paths = {key: folder / f"{key}.onnx" for key in GRAPH_NAMES}
    for graph in GRAPHS_BY_NAME:
        export_graph(model, graph, paths[f"{graph}_fp32"])
    frames, _ = generated_frames(cfg, calibration_frames, seed=0)
    quantize_qdq(paths["encoder_fp32"], paths["encoder_int8"], [{"image": f[None]} for f in frames], QuantSettings())
    for graph in ("local", "global"):
        quantize_dynamic_matmul(paths[f"{graph}_fp32"], paths[f"{graph}_int8"])
    baseline = torchvision.models.resnet18().eval()
    with quiet_exporter(), torch.no_grad():
        torch.onnx.export(baseline, (torch.randn(1, 3, cfg.input_height, cfg.input_width),), str(paths["baseline"]),
                          input_names=["x"], output_names=["logits"], opset_version=18, dynamo=False)
    return paths, model_manifest(model, ckpt.labels, ckpt.taxonomy)


def feeds_for(manifest) -> dict[str, dict[str, np.ndarray]]:
    """Batch-1 inputs per variant graph: the contract's for ours, a float NCHW frame for the baseline."""
    from .graph_latency import contract_inputs

    W, H = manifest.input.size
    ours = {spec.name: contract_inputs(spec, manifest, 1) for spec in GRAPHS}
    baseline = np.random.default_rng(0).standard_normal((1, 3, H, W), dtype=np.float32)
    return {"baseline": {"x": baseline}, **{key: ours[key.split("_")[0]] for key in GRAPH_NAMES if key != "baseline"}}


def measure(paths: dict[str, Path], manifest, runs: int, threads: int) -> list[dict]:
    rng = np.random.default_rng(0)
    feeds = feeds_for(manifest)
    chosen = variants(threads)
    sessions = [ort_session(paths[v.graph], SessionSettings(intra_op_threads=v.threads, opt_level=v.opt_level,
                                                            spinning=v.spinning))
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


def markdown(rows: list[dict]) -> str:
    base = next(r for r in rows if r["graph"] == "baseline")
    lines = ["| variant | threads | median ms | p95 ms | min ms | median vs plain ResNet-18 |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        ratio = f"{r['median_ms'] / base['median_ms']:.2f}x" if r["graph"].startswith(("encoder", "baseline")) else ""
        lines.append(f"| {r['variant']} | {r['threads']} | {r['median_ms']:.2f} | {r['p95_ms']:.2f} | {r['min_ms']:.2f} "
                     f"| {ratio} |")
    return "\n".join(lines)


@click.command("fhtp-encoder-baseline", cls=FhtpCommand)
@click.option("--preset", default="paper-fpha", show_default=True)
@click.option("--threads", type=click.IntRange(min=1), default=2, show_default=True)
@click.option("--runs", type=click.IntRange(min=1), default=60, show_default=True)
@click.option("--calibration-frames", type=click.IntRange(min=1), default=32, show_default=True)
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Write the figures as JSON here.")
def main(preset: str, threads: int, runs: int, calibration_frames: int, out: Path | None) -> None:
    """Time the graphs (the encoder against plain ResNet-18) and print a Markdown table."""
    with tempfile.TemporaryDirectory() as tmp:
        paths, manifest = export_graphs(preset, Path(tmp), calibration_frames)
        rows = measure(paths, manifest, runs, threads)
    result = {"preset": preset, "input": list(manifest.input.size), "runs": runs, "batch": 1,
              "machine": {**describe_machine(), "date": time.strftime("%Y-%m-%d %H:%M")}, "rows": rows}
    click.echo(markdown(rows))
    click.echo(f"machine: {json.dumps(result['machine'])}")
    if out is not None:
        try:
            out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        except OSError as e:
            raise FhtpError(f"{out}: cannot write ({e.strerror or e})") from None


if __name__ == "__main__":
    main()
