"""The three graphs of a bundle, one entry each: everything exporter, runtime, cost
counting and benchmarks need to know about a graph lives in its `GraphSpec`.

Names, dtypes and shapes are the contract: the exporter builds graphs to it and the
runtime feeds them by it, so neither may hard-code a name of its own. Symbols in shapes:
N frames, B batch, k segment length, K clip length, C feature width, D token width,
J joints (21 per hand), Hn typed hands, T hand types, O objects, A actions, H, W the
input size. The first axis of every tensor is the batch axis (N or B); one item on it
is the graph's unit of work (a frame, a segment, a clip), the unit its FLOPs and
per-item latency are given in.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TensorSpec:
    name: str
    dtype: str  # numpy dtype name: "uint8", "float32", "bool"
    shape: tuple[str, ...]  # symbols, resolved against a manifest by `Manifest.resolve_shape`


@dataclass(frozen=True)
class GraphSpec:
    name: str  # "encoder", "local", "global"
    file: str  # the FP32 file in a bundle; other precisions add a suffix (`graph_file`)
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    unit: str  # one item of the batch axis: "frame", "segment", "clip" (the manifest's cost "per")
    unit_description: str  # the unit spelled out for reports
    optional_outputs: tuple[str, ...] = ()  # absent from models that lack the head

    @property
    def batch_symbol(self) -> str:
        """The batch axis' symbol: N for the encoder, B for the transformers."""
        return self.inputs[0].shape[0]

    def output_names(self, has_hand_type: bool) -> list[str]:
        """The outputs a model of this kind has, in contract order."""
        return [t.name for t in self.outputs if has_hand_type or t.name not in self.optional_outputs]

    def file_for(self, precision: str = "fp32") -> str:
        """encoder.onnx, encoder_int8.onnx, ..."""
        return self.file if precision == "fp32" else self.file.replace(".onnx", f"_{precision}.onnx")


ENCODER = GraphSpec(
    "encoder", "encoder.onnx",
    inputs=(TensorSpec("image", "uint8", ("N", "H", "W", "3")),),
    outputs=(TensorSpec("feature", "float32", ("N", "C")),),
    unit="frame", unit_description="1 frame",
)
LOCAL = GraphSpec(
    "local", "local.onnx",
    inputs=(TensorSpec("feature", "float32", ("B", "k", "C")),
            TensorSpec("valid", "bool", ("B", "k")),
            TensorSpec("intrinsics", "float32", ("B", "3", "3"))),
    outputs=(TensorSpec("joints2d", "float32", ("B", "k", "J", "2")),
             TensorSpec("joints3d", "float32", ("B", "k", "J", "3")),
             TensorSpec("object_prob", "float32", ("B", "k", "O")),
             TensorSpec("hand_type_prob", "float32", ("B", "k", "Hn", "T")),
             TensorSpec("token", "float32", ("B", "k", "D"))),
    unit="segment", unit_description="1 segment of k frames",
    optional_outputs=("hand_type_prob",),
)
GLOBAL = GraphSpec(
    "global", "global.onnx",
    inputs=(TensorSpec("token", "float32", ("B", "K", "D")),
            TensorSpec("valid", "bool", ("B", "K"))),
    outputs=(TensorSpec("action_prob", "float32", ("B", "A")),),
    unit="clip", unit_description="1 clip window of K tokens",
)
GRAPHS = (ENCODER, LOCAL, GLOBAL)
GRAPHS_BY_NAME = {g.name: g for g in GRAPHS}
GRAPH_NAMES = tuple(GRAPHS_BY_NAME)


def graph_file(graph: str, precision: str = "fp32") -> str:
    """File name of a graph in a bundle: encoder.onnx, encoder_int8.onnx, ..."""
    return GRAPHS_BY_NAME[graph].file_for(precision)
