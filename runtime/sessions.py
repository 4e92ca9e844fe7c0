"""How an inference session is built: the one definition that the engine, the exporter and
the benchmarks share.

`SessionSettings` says which engine runs a graph and how (threads, ONNX Runtime's spinning
and optimisation level, OpenVINO's latency hint and compiled-model cache). `ort_session`
builds an ONNX Runtime CPU session from it, `openvino_compile` an OpenVINO compiled model.
`SessionSettings()` holds the engine's defaults; the exporter measures under them, so what
it records (INT8 faster than FP32, agreement) holds for what `fhtp-run` runs.

A precision is what the user asks for; `GRAPH_PRECISION` maps it to the bundle's graph
files (bf16 is OpenVINO's inference-precision hint on the FP32 graphs).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from .errors import FhtpError, FhtpUsageError, last_line

ENGINES = ("ort", "openvino")
ENGINE_NAMES = {"ort": "ONNX Runtime", "openvino": "OpenVINO"}
ENGINE_PRECISIONS = {"ort": ("fp32", "int8"), "openvino": ("fp32", "bf16", "int8")}
ALL_PRECISIONS = ("fp32", "bf16", "int8")
GRAPH_PRECISION = {"fp32": "fp32", "bf16": "fp32", "int8": "int8"}  # precision -> the bundle's graph files
OPENVINO_EXTRA = "pip install 'fhtp[openvino]'"
LATENCY_HINTS = ("LATENCY", "THROUGHPUT")
ORT_OPT_LEVELS = {"disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
                  "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
                  "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
                  "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}
# OpenVINO's inference-precision hint per precision: INT8 graphs keep their float parts in
# f32 (as ORT runs them), so "int8" means the quantized graph and nothing else rounded.
_OV_HINT = {"fp32": "f32", "bf16": "bf16", "int8": "f32"}
_OV_TYPE_NAMES = {"f32": "fp32", "bf16": "bf16", "f16": "fp16"}
# OpenVINO element types -> the contract's numpy dtype names.
_OV_DTYPES = {"u8": "uint8", "f32": "float32", "boolean": "bool"}
_ORT_DTYPES = {"tensor(uint8)": "uint8", "tensor(float)": "float32", "tensor(bool)": "bool"}


class SessionError(FhtpError):
    """An engine or precision that cannot run here (not installed, not offered); one line."""


class PrecisionError(SessionError, FhtpUsageError):
    """A precision the chosen engine does not offer: bad usage (exit 2)."""


def default_cache_dir() -> Path:
    """Where OpenVINO's compiled models are kept between runs: $FHTP_CACHE_DIR, else
    $XDG_CACHE_HOME/fhtp/openvino, else ~/.cache/fhtp/openvino."""
    if os.environ.get("FHTP_CACHE_DIR"):
        return Path(os.environ["FHTP_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fhtp" / "openvino"


@dataclass(frozen=True)
class SessionSettings:
    """How every graph session of one engine is built.

    engine: "ort" (ONNX Runtime's CPU provider) or "openvino".
    intra_op_threads: threads one graph may use (0 = one per CPU core).
    spinning (ORT): idle pool threads busy-wait (faster hand-offs, but they burn the cores
    that decoding and the other sessions need; off by default).
    opt_level (ORT): graph optimisation level, one of ORT_OPT_LEVELS.
    latency_hint (OpenVINO): PERFORMANCE_HINT, LATENCY (one stream) or THROUGHPUT.
    compile_cache / cache_dir (OpenVINO): keep compiled models (CACHE_DIR) so that the second
    start skips compilation; cache_dir None = default_cache_dir().
    """

    engine: str = "ort"
    intra_op_threads: int = 0
    spinning: bool = False
    opt_level: str = "all"
    latency_hint: str = "LATENCY"
    compile_cache: bool = True
    cache_dir: str | None = None

    def resolved_threads(self) -> int:
        return self.intra_op_threads if self.intra_op_threads > 0 else max(1, os.cpu_count() or 1)

    def resolved_cache_dir(self) -> Path | None:
        if not self.compile_cache:
            return None
        return Path(self.cache_dir) if self.cache_dir else default_cache_dir()

    def check(self) -> "SessionSettings":
        """SessionError (one line) for a setting no engine has, or an engine not installed."""
        if self.engine not in ENGINES:
            raise SessionError(f"engine {self.engine!r}: must be one of {', '.join(ENGINES)}")
        if self.intra_op_threads < 0:
            raise SessionError(f"threads {self.intra_op_threads}: must be >= 0 (0 = one per core)")
        if self.opt_level not in ORT_OPT_LEVELS:
            raise SessionError(f"ORT optimisation level {self.opt_level!r}: must be one of {', '.join(ORT_OPT_LEVELS)}")
        if self.latency_hint not in LATENCY_HINTS:
            raise SessionError(f"latency hint {self.latency_hint!r}: must be one of {', '.join(LATENCY_HINTS)}")
        if self.engine == "openvino":
            missing = openvino_missing()
            if missing:
                raise SessionError(f"--engine openvino: {missing}; install the extra: {OPENVINO_EXTRA}")
        return self

    def ort_options(self) -> ort.SessionOptions:
        so = ort.SessionOptions()
        so.intra_op_num_threads = self.resolved_threads()
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ORT_OPT_LEVELS[self.opt_level]
        flag = "1" if self.spinning else "0"
        so.add_session_config_entry("session.intra_op.allow_spinning", flag)
        so.add_session_config_entry("session.inter_op.allow_spinning", flag)
        so.log_severity_level = 3  # errors only: warnings would break one-line CLI output
        return so

    def to_dict(self) -> dict:
        """The settings as recorded in summary.json, the manifest and benchmark reports."""
        d = {"engine": self.engine, "intra_op_threads": self.resolved_threads()}
        if self.engine == "ort":
            d.update({"inter_op_threads": 1, "spinning": self.spinning, "execution_mode": "sequential",
                      "graph_optimization_level": self.opt_level})
        else:
            cache = self.resolved_cache_dir()
            d.update({"latency_hint": self.latency_hint, "num_streams": 1 if self.latency_hint == "LATENCY" else None,
                      "cache_dir": None if cache is None else str(cache)})
        return d


def check_precision(engine: str, precision: str) -> None:
    """SessionError unless `engine` offers `precision` (the message names the engine that has it)."""
    if precision not in ALL_PRECISIONS:
        raise PrecisionError(f"precision {precision!r}: must be one of {', '.join(ALL_PRECISIONS)}")
    if precision not in ENGINE_PRECISIONS[engine]:
        others = [e for e in ENGINES if precision in ENGINE_PRECISIONS[e]]
        raise PrecisionError(f"precision {precision}: {ENGINE_NAMES[engine]} does not offer it; "
                           f"{' or '.join(ENGINE_NAMES[e] for e in others)} does (--engine {others[0]})")


# ---------------------------------------------------------------------- ONNX Runtime
def ort_session(model: str | Path | bytes, settings: SessionSettings = SessionSettings()) -> ort.InferenceSession:
    """An ONNX Runtime CPU session for a graph file (or serialized model) under `settings`."""
    source = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(source, sess_options=settings.ort_options(), providers=["CPUExecutionProvider"])


def ort_io(session: ort.InferenceSession) -> tuple[dict[str, tuple[str, int]], list[str], dict[str, list]]:
    """A session's inputs as {name: (numpy dtype name, rank)}, its output names, and every
    tensor's shape as ORT reports it (symbolic axes as strings or None)."""
    inputs = {i.name: (_ORT_DTYPES.get(i.type, i.type), len(i.shape)) for i in session.get_inputs()}
    shapes = {t.name: list(t.shape) for t in session.get_inputs() + session.get_outputs()}
    return inputs, [o.name for o in session.get_outputs()], shapes


# ---------------------------------------------------------------------- OpenVINO
def openvino_missing() -> str | None:
    """Why OpenVINO cannot be used here (None when it can)."""
    try:
        import openvino  # noqa: F401
    except ImportError:
        return "OpenVINO is not installed"
    return None


_CORE = None


def openvino_core():
    """The process's OpenVINO Core (one per process: creating one loads the plugins)."""
    global _CORE
    if _CORE is None:
        import openvino as ov

        _CORE = ov.Core()
    return _CORE


def openvino_version() -> str:
    import openvino as ov

    return ov.get_version().split("-")[0]


@dataclass
class CompiledGraph:
    """An OpenVINO compiled model and what compiling it found out (recorded in summary.json)."""

    model: object  # openvino.CompiledModel
    facts: dict  # inference_precision (used), loaded_from_cache, compile_s, cache, cache_note


def _cache_folder(root: Path, path: Path, precision: str, shapes: dict | None, settings: SessionSettings) -> Path:
    """One cache folder per graph file, precision, shape and thread setting: a bad entry can be
    removed without touching any other graph's."""
    st = path.stat()
    key = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{precision}|{sorted((shapes or {}).items())}|" \
          f"{settings.resolved_threads()}|{settings.latency_hint}"
    return root / f"{path.stem}-{precision}-{hashlib.sha256(key.encode()).hexdigest()[:16]}"


def openvino_read(path: str | Path):
    """An ONNX graph read by OpenVINO (an openvino.Model; raises OpenVINO's own exception)."""
    return openvino_core().read_model(str(path))


def openvino_compile(path: str | Path, settings: SessionSettings, precision: str,
                     shapes: dict[str, list[int]] | None = None, model=None,
                     perf_counters: bool = False) -> CompiledGraph:
    """Read an ONNX graph with OpenVINO, fix its input shapes (None: keep them dynamic) and
    compile it for the CPU at `precision` (fp32, bf16: the inference-precision hint on an
    FP32 graph, int8: a QDQ graph with its float parts in f32). model: the graph already
    read by `openvino_read` (it is reshaped in place). perf_counters: keep OpenVINO's
    per-layer performance counters (PERF_COUNT; for profiling, not for the engine).

    With the compile cache on, a cached blob is loaded instead of compiling; a stale or
    corrupt one is rebuilt (OpenVINO recompiles and rewrites it; should compiling through the
    cache fail, the entry is removed and compiled afresh, and without a cache if that fails
    too). Raises the engine's own exception when the graph cannot be read or compiled."""
    import openvino.properties as props
    import openvino.properties.hint as hints

    core = openvino_core()
    path = Path(path)
    model = core.read_model(str(path)) if model is None else model
    if shapes:
        model.reshape({name: list(shape) for name, shape in shapes.items()})
    config = {"PERFORMANCE_HINT": settings.latency_hint, "INFERENCE_NUM_THREADS": settings.resolved_threads(),
              "INFERENCE_PRECISION_HINT": _OV_HINT[precision]}
    if settings.latency_hint == "LATENCY":
        config["NUM_STREAMS"] = 1
    if perf_counters:
        config["PERF_COUNT"] = True
    root = settings.resolved_cache_dir()
    folder, note = None, None
    if root is not None:
        folder = _cache_folder(root, path, precision, shapes, settings)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            folder, note = None, f"cache folder {root} not writable ({e.strerror or e}): compiled without a cache"
    had_blob = folder is not None and any(folder.glob("*.blob"))
    t0 = time.perf_counter()
    if folder is None:
        compiled = core.compile_model(model, "CPU", config)
    else:
        try:
            compiled = core.compile_model(model, "CPU", {**config, "CACHE_DIR": str(folder)})
        except Exception as e:  # an entry OpenVINO cannot read: remove it, compile afresh
            shutil.rmtree(folder, ignore_errors=True)
            note = f"cache entry unreadable ({last_line(e)}): removed and rebuilt"
            try:
                folder.mkdir(parents=True, exist_ok=True)
                compiled = core.compile_model(model, "CPU", {**config, "CACHE_DIR": str(folder)})
            except Exception:
                folder, note = None, note.replace("removed and rebuilt", "compiled without a cache")
                compiled = core.compile_model(model, "CPU", config)
    compile_s = time.perf_counter() - t0
    loaded = bool(folder is not None and compiled.get_property(props.loaded_from_cache))
    if had_blob and not loaded and note is None:
        note = "cache entry stale or corrupt: rebuilt"
    used = compiled.get_property(hints.inference_precision)
    used_name = _OV_TYPE_NAMES.get(used.get_type_name(), used.get_type_name())
    facts = {"inference_precision_hint": _OV_HINT[precision], "inference_precision": used_name,
             "loaded_from_cache": loaded, "compile_s": round(compile_s, 3),
             "cache": None if folder is None else str(folder), "cache_note": note,
             "cpu_pinning": bool(compiled.get_property(hints.enable_cpu_pinning))}
    return CompiledGraph(compiled, facts)


def openvino_io(model) -> tuple[dict[str, tuple[str, int]], list[str], dict[str, list]]:
    """A model's (read or compiled) inputs as {name: (numpy dtype name, rank)}, its output
    names, and every tensor's shape (dynamic axes as None)."""
    inputs, shapes = {}, {}
    for port in model.inputs:
        kind = port.get_element_type().get_type_name()
        inputs[port.get_any_name()] = (_OV_DTYPES.get(kind, kind), port.get_partial_shape().rank.get_length())
    for port in list(model.inputs) + list(model.outputs):
        dims = port.get_partial_shape()
        shapes[port.get_any_name()] = [d.get_length() if d.is_static else None for d in dims] \
            if dims.rank.is_static else []
    return inputs, [port.get_any_name() for port in model.outputs], shapes


def used_precision(requested: str, inference_precision: str) -> str:
    """The precision a graph actually ran at: bf16 asked on a CPU without bf16 runs FP32."""
    if requested == "bf16" and inference_precision != "bf16":
        return "fp32"
    return requested


class OpenVinoSession:
    """An ORT-session-like view of an OpenVINO graph for whole-array callers (the exporter's
    agreement checks): `run(None, feeds)` returns the outputs in the graph's order. It is
    compiled with the leading axis fixed at `batch` (as the engine compiles it) and runs
    any number of rows in calls of that size, padding the last."""

    def __init__(self, path: str | Path, settings: SessionSettings, precision: str, batch: int = 1):
        self.path = Path(path)
        model = openvino_read(self.path)
        shapes = {}
        for port in model.inputs:
            dims = port.get_partial_shape()
            shapes[port.get_any_name()] = [batch] + [d.get_length() for d in list(dims)[1:]]
        self.compiled = openvino_compile(self.path, settings, precision, shapes, model=model)
        self.facts = self.compiled.facts
        self.batch = batch
        self._request = self.compiled.model.create_infer_request()
        self.input_names = [p.get_any_name() for p in self.compiled.model.inputs]
        self.output_names = [p.get_any_name() for p in self.compiled.model.outputs]

    def run(self, output_names, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        rows = len(next(iter(feeds.values())))
        parts: list[list[np.ndarray]] = []
        for start in range(0, rows, self.batch):
            n = min(self.batch, rows - start)
            chunk = {}
            for name, value in feeds.items():
                part = value[start:start + n]
                if n < self.batch:
                    part = np.concatenate([part, np.zeros((self.batch - n, *part.shape[1:]), part.dtype)])
                chunk[name] = np.ascontiguousarray(part)
            out = self._request.infer(chunk)
            parts.append([np.array(out[port])[:n] for port in self.compiled.model.outputs])
        outs = [np.concatenate([p[i] for p in parts]) for i in range(len(self.output_names))]
        if output_names is None:
            return outs
        return [outs[self.output_names.index(name)] for name in output_names]
