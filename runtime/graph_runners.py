"""The engine interface: one contract graph loaded by an inference engine, checked against
the contract in bundle.py, and run into preallocated outputs.

`open_graph` picks the implementation from SessionSettings.engine: `OrtGraph` (ONNX
Runtime's CPU provider, the default) or `OpenVinoGraph` (OpenVINO, the optional extra).
Both check the graph the same way (`check_contract`) and size their outputs the same way,
so the streaming code never knows which engine runs a graph. The arrays returned by `run`
are the runner's buffers and are overwritten by the next run (copy what you keep).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np

from .bundle import BundleError, GraphSpec, Manifest, graph_file, manifest_source
from .errors import last_line
from .sessions import (GRAPH_PRECISION, SessionSettings, openvino_compile, openvino_io, openvino_read, ort_io,
                       ort_session, used_precision)


def check_contract(path: Path, spec: GraphSpec, inputs: dict[str, tuple[str, int]], produced: list[str]) -> tuple[str, ...]:
    """BundleError unless a loaded graph's inputs ({name: (dtype, rank)}, as its engine reports
    them) and outputs fit the contract; returns the contract outputs it produces."""
    names = [t.name for t in spec.inputs]
    if sorted(inputs) != sorted(names):
        raise BundleError(f"{path}: inputs {sorted(inputs)} differ from the {spec.name} graph contract {names}")
    for t in spec.inputs:
        dtype, rank = inputs[t.name]
        if dtype != t.dtype or rank != len(t.shape):
            raise BundleError(f"{path}: input {t.name} is {dtype} rank {rank}, "
                              f"the contract says {t.dtype} rank {len(t.shape)}")
    missing = [t.name for t in spec.outputs if t.name not in produced and t.name not in spec.optional_outputs]
    if missing:
        raise BundleError(f"{path}: lacks output(s) {', '.join(missing)} of the {spec.name} graph contract")
    return tuple(t.name for t in spec.outputs if t.name in produced)


class GraphRunner(ABC):
    """One contract graph on one engine. `free` fixes the symbols that the manifest leaves
    open to their largest value (e.g. N = micro-batch, B = 1); output buffers are allocated
    once at that size. Subclasses load the graph, then call `_bind`."""

    engine = ""

    def __init__(self, spec: GraphSpec, path: str | Path, manifest: Manifest, settings: SessionSettings,
                 precision: str, free: dict[str, int]):
        self.spec = spec
        self.path = Path(path)
        self.settings = settings
        self.precision = precision
        self._free = free
        self.outputs: dict[str, np.ndarray] = {}
        self.output_names: tuple[str, ...] = ()

    def _bind(self, manifest: Manifest, inputs: dict[str, tuple[str, int]], produced: list[str],
              shapes: dict[str, list]) -> None:
        """The same checks on every engine, from what the engine reports of the graph it
        read: names, dtypes and ranks against the contract, static sizes against the manifest."""
        self.output_names = check_contract(self.path, self.spec, inputs, produced)
        manifest.check_graph_shapes(self.spec, self.path, shapes)
        for t in self.spec.outputs:
            if t.name in self.output_names:
                self.outputs[t.name] = np.zeros(self._shape(manifest, t), dtype=t.dtype)

    def _shape(self, manifest: Manifest, tensor) -> tuple[int, ...]:
        shape = manifest.resolve_shape(tensor, **self._free)
        unresolved = [s for s in shape if isinstance(s, str)]
        if unresolved:
            raise BundleError(f"{manifest_source(self.path)}: manifest dims lack {', '.join(unresolved)} "
                              f"for {self.spec.name} tensor {tensor.name}")
        return shape

    def has_output(self, name: str) -> bool:
        return name in self.outputs

    @abstractmethod
    def run(self, inputs: dict[str, np.ndarray], rows: int | None = None) -> dict[str, np.ndarray]:
        """Run on C-contiguous inputs. rows: actual size of the leading axis when it is
        below the preallocated maximum (the encoder's last partial micro-batch)."""

    def facts(self) -> dict:
        """What the engine reports about this graph (precision used, compile cache ...)."""
        return {"precision": self.precision, "precision_used": self.precision}

    def _views(self, rows: int | None) -> dict[str, np.ndarray]:
        return {name: buf if rows is None or rows == buf.shape[0] else buf[:rows] for name, buf in self.outputs.items()}


class OrtGraph(GraphRunner):
    """ONNX Runtime CPU session; outputs bound to the preallocated buffers (IOBinding)."""

    engine = "ort"

    def __init__(self, spec, path, manifest, settings, precision, free):
        super().__init__(spec, path, manifest, settings, precision, free)
        try:
            self.session = ort_session(self.path, settings)
        except Exception as e:  # ORT raises its own Fail/InvalidGraph/... types
            raise BundleError(f"{path}: ONNX Runtime cannot load this graph ({last_line(e)})") from None
        self._bind(manifest, *ort_io(self.session))
        self._binding = self.session.io_binding()

    def run(self, inputs, rows=None):
        b = self._binding
        for name, value in inputs.items():
            b.bind_cpu_input(name, value)
        out = self._views(rows)
        for name, view in out.items():
            b.bind_output(name, "cpu", 0, view.dtype, list(view.shape), view.ctypes.data)
        self.session.run_with_iobinding(b)
        return out


class OpenVinoGraph(GraphRunner):
    """OpenVINO compiled model with static shapes (the free symbols fixed), one infer request
    whose output tensors are the preallocated buffers. A partial leading axis (rows below
    the compiled size) is padded into a preallocated input and its rows returned."""

    engine = "openvino"

    def __init__(self, spec, path, manifest, settings, precision, free):
        super().__init__(spec, path, manifest, settings, precision, free)
        import openvino as ov

        try:
            read = openvino_read(self.path)
        except Exception as e:  # OpenVINO raises RuntimeError/GeneralFailure/... with its own message
            raise BundleError(f"{path}: OpenVINO cannot read the {spec.name} graph ({last_line(e)})") from None
        self._bind(manifest, *openvino_io(read))
        shapes = {t.name: list(self._shape(manifest, t)) for t in spec.inputs}
        try:
            self.compiled = openvino_compile(self.path, settings, precision, shapes, model=read)
        except Exception as e:
            raise BundleError(f"{path}: OpenVINO cannot compile the {spec.name} graph ({last_line(e)})") from None
        model = self.compiled.model
        self._request = model.create_infer_request()
        for port in model.outputs:
            name = port.get_any_name()
            if name in self.outputs:
                self._request.set_tensor(port, ov.Tensor(self.outputs[name], shared_memory=True))
        self._padded = {t.name: np.zeros(shapes[t.name], t.dtype) for t in spec.inputs}

    def run(self, inputs, rows=None):
        if rows is not None and rows != next(iter(self._padded.values())).shape[0]:
            for name, value in inputs.items():
                pad = self._padded[name]
                pad[:rows] = value[:rows]
                pad[rows:] = 0
            inputs = self._padded
        self._request.start_async(inputs, share_inputs=True)
        self._request.wait()
        return self._views(rows)

    def facts(self) -> dict:
        f = self.compiled.facts
        return {"precision": self.precision,
                "precision_used": used_precision(self.precision, f["inference_precision"]), **f}


RUNNERS = {"ort": OrtGraph, "openvino": OpenVinoGraph}


def open_graph(spec: GraphSpec, folder: str | Path, manifest: Manifest, settings: SessionSettings, precision: str,
               free: dict[str, int]) -> GraphRunner:
    """The runner of settings.engine for one graph of a bundle at `precision` (fp32, bf16, int8)."""
    path = Path(folder) / graph_file(spec.name, GRAPH_PRECISION[precision])
    return RUNNERS[settings.engine](spec, path, manifest, settings, precision, free)


