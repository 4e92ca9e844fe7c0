"""The three graph wrappers around an FHTP in eval mode, and their ONNX export to the contract.

    EncoderGraph  image uint8 (N, H, W, 3)                      -> feature (N, C)
    LocalGraph    feature (B, k, C), valid (B, k), intrinsics    -> joints2d, joints3d, object_prob,
                                                                    [hand_type_prob], token
    GlobalGraph   token (B, K, D), valid (B, K)                  -> action_prob (B, A)

Names, dtypes and shapes come from fhtp.runtime.graph_spec (the contract); every wrapper
returns its outputs in the contract's order, softmax included, so the graphs hold no
loss and need no label. The hand-type text table stays a buffer of the model and
becomes the initializer `TEXT_TABLE_INITIALIZER`, read by a Gather on the argmax type.
"""
from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch
from torch import nn

from fhtp.models.network import FHTP
from fhtp.runtime.bundle import TEXT_TABLE_INITIALIZER, Manifest
from fhtp.runtime.graph_spec import ENCODER, GLOBAL, LOCAL, GraphSpec

from .errors import ExportError

OPSET = 18  # every graph's ai.onnx opset, recorded as the manifest's versions["onnx_opset"]
EXPORTERS = ("dynamo", "torchscript")
DEFAULT_EXPORTER = "torchscript"
ONNX_DTYPES = {"uint8": onnx.TensorProto.UINT8, "float32": onnx.TensorProto.FLOAT, "bool": onnx.TensorProto.BOOL}


class EncoderGraph(nn.Module):
    spec = ENCODER

    def __init__(self, model: FHTP):
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """image uint8 (N, H, W, 3) in the config's colour order -> feature (N, C)."""
        return self.model.encode(image)


class LocalGraph(nn.Module):
    spec = LOCAL

    def __init__(self, model: FHTP):
        super().__init__()
        self.model = model

    def forward(self, feature: torch.Tensor, valid: torch.Tensor, intrinsics: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """feature (B, k, C), valid (B, k) bool, intrinsics (B, 3, 3) at the input size ->
        joints2d (B, k, J, 2) px, joints3d (B, k, J, 3) m, object_prob (B, k, O),
        hand_type_prob (B, k, Hn, T) when the model has the head, token (B, k, D)."""
        out = self.model.local_step(feature, valid, intrinsics)
        probs = {"joints2d": out["joints2d"], "joints3d": out["joints3d"],
                 "object_prob": out["object_logits"].softmax(dim=-1), "token": out["token"]}
        if "hand_type_logits" in out:
            probs["hand_type_prob"] = out["hand_type_logits"].softmax(dim=-1)
        return tuple(probs[name] for name in LOCAL.output_names("hand_type_logits" in out))


class GlobalGraph(nn.Module):
    spec = GLOBAL

    def __init__(self, model: FHTP):
        super().__init__()
        self.model = model

    def forward(self, token: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """token (B, K, D), valid (B, K) bool with valid[:, 0] True -> action_prob (B, A)."""
        return self.model.global_step(token, valid).softmax(dim=-1)


WRAPPERS = {wrapper.spec.name: wrapper for wrapper in (EncoderGraph, LocalGraph, GlobalGraph)}


def trace_inputs(graph: str, model: FHTP, batch: int = 2, seed: int = 1234) -> tuple[torch.Tensor, ...]:
    """Example inputs for tracing: deterministic, batch >= 2 (a batch of 1 would be specialised
    away by torch.export), fully valid. Parity uses other inputs."""
    cfg = model.cfg
    g = torch.Generator().manual_seed(seed)
    if graph == "encoder":
        return (torch.randint(0, 256, (batch, cfg.input_height, cfg.input_width, 3), generator=g, dtype=torch.uint8),)
    length = cfg.segment_length if graph == "local" else cfg.clip_length
    x = torch.randn(batch, length, cfg.d_model, generator=g)
    valid = torch.ones(batch, length, dtype=torch.bool)
    if graph == "global":
        return (x, valid)
    intrinsics = torch.tensor([[cfg.input_width, 0.0, cfg.input_width / 2], [0.0, cfg.input_width, cfg.input_height / 2],
                               [0.0, 0.0, 1.0]]).expand(batch, 3, 3).contiguous()
    return (x, valid, intrinsics)


def graph_opset(proto: onnx.ModelProto) -> int | None:
    """The ai.onnx (default domain) opset a graph imports."""
    return next((o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")), None)


def export_graph(model: FHTP, graph: str, path: str | Path, opset: int = OPSET,
                 exporter: str = DEFAULT_EXPORTER) -> onnx.ModelProto:
    """Export one graph of `model` (put in eval mode), name it to the contract, and write it to
    `path` (one file, weights inside). Returns the saved proto.

    exporter: "torchscript" (the tracing exporter, the default: for these graphs it emits the
    same ONNX ops as the dynamo exporter, ORT runs both equally fast, and it exports 5-20x
    faster; torch marks it deprecated) or "dynamo" (torch.export-based, torch's maintained
    path). Both are checked the same way afterwards.
    """
    if exporter not in EXPORTERS:
        raise ExportError(f"exporter {exporter!r}: choose one of {', '.join(EXPORTERS)}")
    model.eval()
    wrapper = WRAPPERS[graph](model).eval()
    spec: GraphSpec = wrapper.spec
    args = trace_inputs(graph, model)
    symbol = spec.batch_symbol
    inputs = [t.name for t in spec.inputs]
    outputs = spec.output_names(model.cfg.has_hand_type_head)
    with quiet_exporter(), torch.no_grad():
        if exporter == "dynamo":
            batch = torch.export.Dim(symbol)
            program = torch.onnx.export(wrapper, args, dynamo=True, input_names=inputs, output_names=outputs,
                                        opset_version=opset, dynamic_shapes=tuple({0: batch} for _ in args),
                                        external_data=False, optimize=True, verbose=False)
            proto = program.model_proto
        else:
            buffer = io.BytesIO()
            torch.onnx.export(wrapper, args, buffer, dynamo=False, input_names=inputs, output_names=outputs,
                              opset_version=opset, dynamic_axes={name: {0: symbol} for name in inputs + outputs},
                              do_constant_folding=True)
            proto = onnx.load_model_from_string(buffer.getvalue())
    if graph == "local":
        _name_text_table(proto, model)
    _name_dims(proto, spec)
    proto.producer_name = "fhtp-export"
    onnx.save_model(proto, str(path))
    return proto


@contextlib.contextmanager
def quiet_exporter():
    """The exporter's progress prints, warnings and optimizer log lines are noise for a CLI user;
    what matters is checked after export (contract, onnx.checker, parity)."""
    loggers = [logging.getLogger(name) for name in ("onnxscript", "onnx_ir", "torch.onnx", "torch.export")]
    levels = [lg.level for lg in loggers]
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        try:
            yield
        finally:
            for lg, level in zip(loggers, levels):
                lg.setLevel(level)


def _name_text_table(proto: onnx.ModelProto, model: FHTP) -> None:
    """Give the baked table the contract's initializer name, whatever the exporter called it."""
    if model.cfg.hand_type_feature != "text":
        return
    table = model.hand_type_text_table.detach().cpu().numpy()
    found = [init for init in proto.graph.initializer if tuple(init.dims) == table.shape
             and np.array_equal(onnx.numpy_helper.to_array(init), table)]
    if len(found) != 1:
        raise ExportError(f"local graph: expected one initializer holding the {table.shape} hand-type table, found {len(found)}")
    old = found[0].name
    found[0].name = TEXT_TABLE_INITIALIZER
    for node in _all_nodes(proto.graph):
        node.input[:] = [TEXT_TABLE_INITIALIZER if name == old else name for name in node.input]
    for value_info in proto.graph.value_info:
        if value_info.name == old:
            value_info.name = TEXT_TABLE_INITIALIZER


def _all_nodes(graph: onnx.GraphProto):
    for node in graph.node:
        yield node
        for attr in node.attribute:
            if attr.type == onnx.AttributeProto.GRAPH:
                yield from _all_nodes(attr.g)


def _name_dims(proto: onnx.ModelProto, spec: GraphSpec) -> None:
    """The batch axis of every input and output carries the contract's symbol (N or B)."""
    symbol = spec.batch_symbol
    for value in list(proto.graph.input) + list(proto.graph.output):
        dim = value.type.tensor_type.shape.dim[0]
        if not dim.HasField("dim_value"):
            dim.dim_param = symbol


def check_contract(proto: onnx.ModelProto, spec: GraphSpec, manifest: Manifest) -> None:
    """Raise ExportError unless the graph's inputs and outputs are the contract's, in order, with
    its dtypes and shapes (free symbols symbolic, the rest the manifest's sizes)."""
    expected_outputs = spec.output_names(manifest.has_hand_type)
    tensors = {t.name: t for t in spec.inputs + spec.outputs}
    for kind, values, names in (("input", proto.graph.input, [t.name for t in spec.inputs]),
                                ("output", proto.graph.output, expected_outputs)):
        got = [v.name for v in values]
        if got != names:
            raise ExportError(f"{spec.file}: {kind}s {got}, the contract wants {names}")
        for value in values:
            t = tensors[value.name]
            tt = value.type.tensor_type
            if tt.elem_type != ONNX_DTYPES[t.dtype]:
                raise ExportError(f"{spec.file}: {kind} {value.name} has element type "
                                  f"{onnx.TensorProto.DataType.Name(tt.elem_type)}, the contract wants {t.dtype}")
            want = manifest.resolve_shape(t)
            have = tuple(d.dim_value if d.HasField("dim_value") else d.dim_param for d in tt.shape.dim)
            if have != want:
                raise ExportError(f"{spec.file}: {kind} {value.name} has shape {have}, the contract wants {want}")
