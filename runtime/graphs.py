"""One ONNX Runtime session per graph, fed and checked by the contract in bundle.py.

Outputs are bound to preallocated arrays (IOBinding), so a run allocates nothing on the
Python side; the arrays returned by `run` are views into those buffers and are
overwritten by the next run (copy what you keep).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from .bundle import BundleError, GraphSpec, Manifest

_ORT_TYPES = {"uint8": "tensor(uint8)", "float32": "tensor(float)", "bool": "tensor(bool)"}


@dataclass(frozen=True)
class ThreadSettings:
    """ORT threading for every session. intra_op_threads: threads one graph may use
    (0 = one per CPU core); spinning: let idle pool threads busy-wait (faster hand-offs,
    but burns the cores that decoding and the other sessions need; off by default)."""

    intra_op_threads: int = 0
    spinning: bool = False

    def resolved_threads(self) -> int:
        return self.intra_op_threads if self.intra_op_threads > 0 else max(1, os.cpu_count() or 1)

    def session_options(self) -> ort.SessionOptions:
        so = ort.SessionOptions()
        so.intra_op_num_threads = self.resolved_threads()
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        flag = "1" if self.spinning else "0"
        so.add_session_config_entry("session.intra_op.allow_spinning", flag)
        so.add_session_config_entry("session.inter_op.allow_spinning", flag)
        so.log_severity_level = 3  # errors only: warnings would break one-line CLI output
        return so

    def to_dict(self) -> dict:
        return {"intra_op_threads": self.resolved_threads(), "inter_op_threads": 1, "spinning": self.spinning,
                "execution_mode": "sequential"}


class GraphRunner:
    """A session for one contract graph. `free` fixes the symbols that the manifest
    leaves open to their largest value (e.g. N = micro-batch, B = 1); output buffers
    are allocated once at that size."""

    def __init__(self, spec: GraphSpec, path: str | Path, manifest: Manifest, threads: ThreadSettings,
                 free: dict[str, int]):
        self.spec = spec
        self.path = Path(path)
        try:
            self.session = ort.InferenceSession(str(path), sess_options=threads.session_options(),
                                                providers=["CPUExecutionProvider"])
        except Exception as e:  # ORT raises its own Fail/InvalidGraph/... types
            raise BundleError(f"{path}: ONNX Runtime cannot load this graph ({_first_line(e)})") from None
        self._check_contract(manifest)
        self._free = free
        self.outputs: dict[str, np.ndarray] = {}
        for t in spec.outputs:
            if t.name in self.output_names:
                shape = manifest.resolve_shape(t, **free)
                unresolved = [s for s in shape if isinstance(s, str)]
                if unresolved:
                    raise BundleError(f"{manifest_source(path)}: manifest dims lack {', '.join(unresolved)} "
                                      f"for {spec.name} output {t.name}")
                self.outputs[t.name] = np.zeros(shape, dtype=t.dtype)
        self._binding = self.session.io_binding()

    def _check_contract(self, manifest: Manifest) -> None:
        inputs = {i.name: i for i in self.session.get_inputs()}
        names = [t.name for t in self.spec.inputs]
        if sorted(inputs) != sorted(names):
            raise BundleError(f"{self.path}: inputs {sorted(inputs)} differ from the {self.spec.name} graph contract {names}")
        for t in self.spec.inputs:
            got = inputs[t.name]
            if got.type != _ORT_TYPES[t.dtype] or len(got.shape) != len(t.shape):
                raise BundleError(f"{self.path}: input {t.name} is {got.type} rank {len(got.shape)}, "
                                  f"the contract says {t.dtype} rank {len(t.shape)}")
        produced = {o.name for o in self.session.get_outputs()}
        missing = [t.name for t in self.spec.outputs if t.name not in produced and t.name not in self.spec.optional_outputs]
        if missing:
            raise BundleError(f"{self.path}: lacks output(s) {', '.join(missing)} of the {self.spec.name} graph contract")
        self.output_names = tuple(t.name for t in self.spec.outputs if t.name in produced)

    def has_output(self, name: str) -> bool:
        return name in self.outputs

    def run(self, inputs: dict[str, np.ndarray], rows: int | None = None) -> dict[str, np.ndarray]:
        """Run on C-contiguous inputs. rows: actual size of the leading axis when it is
        below the preallocated maximum (the encoder's last partial micro-batch)."""
        b = self._binding
        for name, value in inputs.items():
            b.bind_cpu_input(name, value)
        out = {}
        for name, buf in self.outputs.items():
            view = buf if rows is None or rows == buf.shape[0] else buf[:rows]
            b.bind_output(name, "cpu", 0, view.dtype, list(view.shape), view.ctypes.data)
            out[name] = view
        self.session.run_with_iobinding(b)
        return out


def manifest_source(path: Path) -> str:
    return str(path.parent / "manifest.json")


def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return text[-1][:300] if text else type(e).__name__
