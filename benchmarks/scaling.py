"""Scaling: encoder latency versus input size and global-graph latency versus clip length K.

Each point is a graph exported by the exporter's own `export_graph` from a random-init
model of the bundle's config with one field changed (input size, or clip_length), timed
through an ORT session with the engine's settings. The bundle's own graphs stand in for
the point at the bundle's size and K. FP32 only: an INT8 point would need calibrating
and quantizing every variant. Needs torch (the export); skipped without it.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import onnxruntime as ort

from fhtp.runtime.bundle import graph_file
from fhtp.runtime.sessions import SessionSettings, ort_session

from .timing import Latency, TimingPlan, time_calls

FULL_SIZES = ((240, 135), (480, 270), (960, 540))
FULL_CLIP_LENGTHS = (32, 64, 128, 256)


@dataclass
class ScalingPoint:
    axis: str  # "input_size" | "clip_length"
    graph: str  # encoder | global
    value: str  # "480x270" | "128"
    x: float  # pixels per frame, or K
    latency: Latency
    source: str  # "bundle" | "exported"

    def to_dict(self) -> dict:
        return {"axis": self.axis, "graph": self.graph, "value": self.value, "x": self.x, "source": self.source,
                **self.latency.to_dict()}


def scaling_points(config: dict, quick: bool) -> tuple[list[tuple[int, int]], list[int]]:
    """The sizes and clip lengths to time: the full grid, or in quick mode the bundle's
    own point and one double-size / double-K point."""
    W, H, K, k = config["input_width"], config["input_height"], config["clip_length"], config["segment_length"]
    if quick:
        return [(W, H), (2 * W, 2 * H)], [K, 2 * K]
    sizes = sorted(set(FULL_SIZES) | {(W, H)}, key=lambda s: s[0] * s[1])
    lengths = sorted({L for L in FULL_CLIP_LENGTHS if L % k == 0} | {K})
    return sizes, lengths


def _session(path: Path, settings: SessionSettings) -> ort.InferenceSession:
    return ort_session(path, settings)


def _time_encoder(path: Path, width: int, height: int, threads: SessionSettings, plan: TimingPlan) -> Latency:
    session = _session(path, threads)
    image = np.random.default_rng(0).integers(0, 256, (1, height, width, 3), dtype=np.uint8)
    return time_calls(lambda: session.run(None, {"image": image}), plan)


def _time_global(path: Path, K: int, D: int, threads: SessionSettings, plan: TimingPlan) -> Latency:
    session = _session(path, threads)
    feed = {"token": np.random.default_rng(0).standard_normal((1, K, D), dtype=np.float32),
            "valid": np.ones((1, K), bool)}
    return time_calls(lambda: session.run(None, feed), plan)


def bench_scaling(bundle: Path, config: dict, threads: int, plan: TimingPlan, quick: bool,
                  log: Callable[[str], None] = print) -> list[ScalingPoint]:
    """Encoder (batch 1) at every size and global graph (B = 1) at every K, FP32."""
    from fhtp.export.graph_export import export_graph
    from fhtp.models.checkpoint import random_init_checkpoint
    from fhtp.models.config import FHTPConfig

    settings = SessionSettings(intra_op_threads=threads)
    base = {**config, "backbone_pretrained": None}
    W0, H0, K0, D = base["input_width"], base["input_height"], base["clip_length"], base["d_model"]
    sizes, lengths = scaling_points(config, quick)
    points: list[ScalingPoint] = []
    with tempfile.TemporaryDirectory(prefix="fhtp-bench-scaling-") as tmp:
        for width, height in sizes:
            if (width, height) == (W0, H0):
                path, source = bundle / graph_file("encoder"), "bundle"
            else:
                model = random_init_checkpoint(FHTPConfig.from_dict({**base, "input_width": width, "input_height": height})).model
                path, source = Path(tmp) / f"encoder_{width}x{height}.onnx", "exported"
                export_graph(model, "encoder", path)
            lat = _time_encoder(path, width, height, settings, plan)
            log(f"  scaling encoder {width}x{height}: median {lat.median_ms:.2f} ms ({source})")
            points.append(ScalingPoint("input_size", "encoder", f"{width}x{height}", float(width * height), lat, source))
        for K in lengths:
            if K == K0:
                path, source = bundle / graph_file("global"), "bundle"
            else:
                model = random_init_checkpoint(FHTPConfig.from_dict({**base, "clip_length": K})).model
                path, source = Path(tmp) / f"global_K{K}.onnx", "exported"
                export_graph(model, "global", path)
            lat = _time_global(path, K, D, settings, plan)
            log(f"  scaling global K={K}: median {lat.median_ms:.2f} ms ({source})")
            points.append(ScalingPoint("clip_length", "global", str(K), float(K), lat, source))
    return points
