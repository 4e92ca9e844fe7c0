"""The machine's limit: peak FP32 FMA and INT8 dot-product throughput, measured with
large GEMMs and convolutions through the same libraries the graphs run on.

Kernels (each at every thread count asked for):
  fp32  ort_matmul        ORT MatMul        -> MLAS SGEMM (AVX-512F FMA where present)
  fp32  ort_conv3x3       ORT Conv 3x3      -> MLAS NCHWc convolution (the FP32 encoder's path)
  fp32  torch_mm          torch.mm float32  -> MKL SGEMM
  int8  ort_matmulinteger ORT MatMulInteger -> MLAS QGEMM u8 x s8 (AMX-INT8 where the OS grants it)
  int8  ort_qlinearconv3x3 ORT QLinearConv  -> MLAS quantized convolution (the INT8 encoder's path)
  int8  torch_int_mm      torch._int_mm s8  -> oneDNN
  bf16  torch_mm_bf16     torch.mm bfloat16 -> oneDNN (AMX-BF16 where present), for reference
  bf16  openvino_matmul_bf16 / openvino_conv3x3_bf16  the FP32 graphs above, OpenVINO's bf16 hint
  int8  openvino_matmul_int8 / openvino_conv3x3_int8  QDQ versions (u8 x s8), OpenVINO
  (with --engines openvino; OpenVINO names the kernel it ran, e.g. brgconv_avx512_amx_I8,
  in its per-layer performance counters, which is the path reported for these)
Throughput counts 2 operations per multiply-accumulate (GFLOP/s, GOP/s) and uses the
fastest call ("peak"); the median call is kept beside it.

Which instruction path an INT8 number used is inferred: AVX512-VNNI retires 64 int8
multiply-adds per 512-bit instruction on the same ports as 16 FP32 FMAs, so a VNNI kernel
cannot exceed about 4x the measured FP32 FMA peak; a number above 1.25x that ceiling
can only come from AMX tiles. oneDNN names its implementation itself (ONEDNN_VERBOSE),
which is read in a subprocess for the torch kernels.
"""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from typing import Callable

import numpy as np
import onnxruntime as ort

from fhtp.runtime.sessions import SessionSettings, ort_session

from .timing import TimingPlan, time_calls

VNNI_OVER_FMA = 4.0  # int8 MACs per VNNI instruction / fp32 FMAs per instruction, same width


@dataclass(frozen=True)
class KernelResult:
    kernel: str
    precision: str  # fp32 | int8 | bf16
    threads: int
    shape: str
    ops: float  # operations per call (2 per multiply-accumulate)
    peak_gops: float  # from the fastest call
    median_gops: float
    library: str
    path: str  # the instruction path, as far as it can be told

    def to_dict(self) -> dict:
        return {"kernel": self.kernel, "precision": self.precision, "threads": self.threads, "shape": self.shape,
                "gop_per_call": round(self.ops / 1e9, 4), "peak_gops": round(self.peak_gops, 2),
                "median_gops": round(self.median_gops, 2), "library": self.library, "path": self.path}


# ---------------------------------------------------------------------- ORT kernel graphs
def _onnx_model(nodes, inputs, outputs, inits) -> bytes:
    from onnx import helper

    graph = helper.make_graph(nodes, "peak", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def _ort_kernels(size: int, conv_channels: int, conv_hw: int, rng: np.random.Generator):
    """(name, precision, shape text, ops, model bytes, feed) for each ORT kernel."""
    from onnx import TensorProto, helper, numpy_helper

    T, n = TensorProto, numpy_helper.from_array
    M = N = K = size
    out = []
    out.append(("ort_matmul", "fp32", f"{M}x{K} @ {K}x{N}", 2.0 * M * N * K, _onnx_model(
        [helper.make_node("MatMul", ["a", "w"], ["y"])],
        [helper.make_tensor_value_info("a", T.FLOAT, [M, K])], [helper.make_tensor_value_info("y", T.FLOAT, [M, N])],
        [n(rng.standard_normal((K, N), dtype=np.float32), "w")]),
        {"a": rng.standard_normal((M, K), dtype=np.float32)}))
    out.append(("ort_matmulinteger", "int8", f"{M}x{K} @ {K}x{N} u8s8", 2.0 * M * N * K, _onnx_model(
        [helper.make_node("MatMulInteger", ["a", "w", "az"], ["y"])],
        [helper.make_tensor_value_info("a", T.UINT8, [M, K])], [helper.make_tensor_value_info("y", T.INT32, [M, N])],
        [n(rng.integers(-127, 128, (K, N), dtype=np.int8), "w"), n(np.array(128, np.uint8), "az")]),
        {"a": rng.integers(0, 256, (M, K), dtype=np.uint8)}))
    C, S = conv_channels, conv_hw
    conv_ops = 2.0 * C * C * 9 * S * S
    shape = f"{C}->{C} ch, 3x3, {S}x{S}"
    out.append(("ort_conv3x3", "fp32", shape, conv_ops, _onnx_model(
        [helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1])],
        [helper.make_tensor_value_info("x", T.FLOAT, [1, C, S, S])],
        [helper.make_tensor_value_info("y", T.FLOAT, [1, C, S, S])],
        [n((0.05 * rng.standard_normal((C, C, 3, 3))).astype(np.float32), "w")]),
        {"x": rng.standard_normal((1, C, S, S), dtype=np.float32)}))
    q_inits = [n(np.array(0.02, np.float32), "xs"), n(np.array(128, np.uint8), "xz"),
               n(rng.integers(-127, 128, (C, C, 3, 3), dtype=np.int8), "w"),
               n(np.full(C, 1e-3, np.float32), "ws"), n(np.zeros(C, np.int8), "wz"),
               n(np.array(0.05, np.float32), "ys"), n(np.array(128, np.uint8), "yz")]
    out.append(("ort_qlinearconv3x3", "int8", shape + " u8s8 per-channel", conv_ops, _onnx_model(
        [helper.make_node("QLinearConv", ["x", "xs", "xz", "w", "ws", "wz", "ys", "yz"], ["y"], pads=[1, 1, 1, 1])],
        [helper.make_tensor_value_info("x", T.UINT8, [1, C, S, S])],
        [helper.make_tensor_value_info("y", T.UINT8, [1, C, S, S])], q_inits),
        {"x": rng.integers(0, 256, (1, C, S, S), dtype=np.uint8)}))
    return out


def _openvino_kernels(size: int, conv_channels: int, conv_hw: int, rng: np.random.Generator):
    """(name, precision, shape text, ops, model bytes, feed, OpenVINO precision) for the
    OpenVINO kernels: the FP32 MatMul and Conv in bf16, and their QDQ versions in INT8."""
    from onnx import TensorProto, helper, numpy_helper

    T, n = TensorProto, numpy_helper.from_array
    M = size
    C, S = conv_channels, conv_hw

    def qdq(x_name: str, w_name: str, w: np.ndarray, axis: int) -> tuple[list, list]:
        nodes = [helper.make_node("QuantizeLinear", [x_name, "xs", "xz"], ["xq"]),
                 helper.make_node("DequantizeLinear", ["xq", "xs", "xz"], ["xd"]),
                 helper.make_node("DequantizeLinear", ["wq", "ws", "wz"], [w_name], axis=axis)]
        inits = [n(np.array(0.02, np.float32), "xs"), n(np.array(128, np.uint8), "xz"), n(w, "wq"),
                 n(np.full(w.shape[axis], 1e-3, np.float32), "ws"), n(np.zeros(w.shape[axis], np.int8), "wz")]
        return nodes, inits

    a = rng.standard_normal((M, M), dtype=np.float32)
    x = rng.standard_normal((1, C, S, S), dtype=np.float32)
    mm = _onnx_model([helper.make_node("MatMul", ["a", "w"], ["y"])], [helper.make_tensor_value_info("a", T.FLOAT, [M, M])],
                     [helper.make_tensor_value_info("y", T.FLOAT, [M, M])],
                     [n(rng.standard_normal((M, M), dtype=np.float32), "w")])
    conv = _onnx_model([helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1])],
                       [helper.make_tensor_value_info("x", T.FLOAT, [1, C, S, S])],
                       [helper.make_tensor_value_info("y", T.FLOAT, [1, C, S, S])],
                       [n((0.05 * rng.standard_normal((C, C, 3, 3))).astype(np.float32), "w")])
    nodes, inits = qdq("a", "wd", rng.integers(-127, 128, (M, M), dtype=np.int8), 1)
    qmm = _onnx_model(nodes[:1] + nodes[1:] + [helper.make_node("MatMul", ["xd", "wd"], ["y"])],
                      [helper.make_tensor_value_info("a", T.FLOAT, [M, M])],
                      [helper.make_tensor_value_info("y", T.FLOAT, [M, M])], inits)
    nodes, inits = qdq("x", "wd", rng.integers(-127, 128, (C, C, 3, 3), dtype=np.int8), 0)
    qconv = _onnx_model(nodes + [helper.make_node("Conv", ["xd", "wd"], ["y"], pads=[1, 1, 1, 1])],
                        [helper.make_tensor_value_info("x", T.FLOAT, [1, C, S, S])],
                        [helper.make_tensor_value_info("y", T.FLOAT, [1, C, S, S])], inits)
    mm_shape, conv_shape = f"{M}x{M} @ {M}x{M}", f"{C}->{C} ch, 3x3, {S}x{S}"
    mm_ops, conv_ops = 2.0 * M ** 3, 2.0 * C * C * 9 * S * S
    return [("openvino_matmul_bf16", "bf16", mm_shape, mm_ops, mm, {"a": a}, "bf16"),
            ("openvino_conv3x3_bf16", "bf16", conv_shape, conv_ops, conv, {"x": x}, "bf16"),
            ("openvino_matmul_int8", "int8", mm_shape + " QDQ u8s8", mm_ops, qmm, {"a": a}, "int8"),
            ("openvino_conv3x3_int8", "int8", conv_shape + " QDQ u8s8 per-channel", conv_ops, qconv, {"x": x}, "int8")]


def _openvino_kernel_path(request) -> str:
    """OpenVINO's own name for the kernel of the heaviest layer in the last run (perf counters)."""
    layers = [p for p in request.profiling_info if p.node_type in ("Convolution", "FullyConnected", "MatMul")]
    if not layers:
        return "OpenVINO CPU"
    top = max(layers, key=lambda p: p.real_time.total_seconds())
    return f"OpenVINO {top.node_type}: {top.exec_type}"


ORT_PATHS = {"ort_matmul": "MLAS SGEMM", "ort_conv3x3": "MLAS NCHWc conv",
             "ort_matmulinteger": "MLAS QGEMM", "ort_qlinearconv3x3": "MLAS quantized conv"}


def _ort_session(model: bytes, threads: int) -> ort.InferenceSession:
    """The engine's session settings (fhtp.runtime.sessions) at `threads` threads."""
    return ort_session(model, SessionSettings(intra_op_threads=threads))


# ---------------------------------------------------------------------- torch kernels
def _torch_kernels(size: int, rng: np.random.Generator):
    import torch

    a = torch.from_numpy(rng.standard_normal((size, size), dtype=np.float32))
    b = torch.from_numpy(rng.standard_normal((size, size), dtype=np.float32))
    ab, bb = a.bfloat16(), b.bfloat16()
    ai = torch.from_numpy(rng.integers(-127, 128, (size, size), dtype=np.int8))
    bi = torch.from_numpy(rng.integers(-127, 128, (size, size), dtype=np.int8))
    ops = 2.0 * size ** 3
    shape = f"{size}x{size} @ {size}x{size}"
    out = [("torch_mm", "fp32", shape, ops, lambda: torch.mm(a, b), "MKL SGEMM"),
           ("torch_mm_bf16", "bf16", shape, ops, lambda: torch.mm(ab, bb), "oneDNN")]
    if hasattr(torch, "_int_mm"):
        out.append(("torch_int_mm", "int8", shape + " s8s8", ops, lambda: torch._int_mm(ai, bi), "oneDNN"))
    return out


_ONEDNN_PROBE = """
import torch
a = torch.ones(256, 256)
torch.mm(a.bfloat16(), a.bfloat16())
if hasattr(torch, "_int_mm"):
    torch._int_mm(torch.ones(256, 256, dtype=torch.int8), torch.ones(256, 256, dtype=torch.int8))
"""


def onednn_implementations() -> dict[str, str]:
    """oneDNN's own name for the implementation it picks for bf16 and s8 GEMM (e.g.
    'brg_matmul:avx10_1_512_amx'), read from ONEDNN_VERBOSE in a fresh interpreter."""
    env = {**os.environ, "ONEDNN_VERBOSE": "1"}
    try:
        proc = subprocess.run([sys.executable, "-c", _ONEDNN_PROBE], env=env, capture_output=True, text=True,
                              timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return {}
    found: dict[str, str] = {}
    for line in proc.stdout.splitlines():
        parts = line.split(",")
        if len(parts) > 8 and parts[2] == "primitive" and parts[3] == "exec":
            key = "torch_mm_bf16" if "bf16" in parts[8] else "torch_int_mm" if "s8" in parts[8] else None
            if key and key not in found:
                found[key] = f"{parts[5]}:{parts[6]}" if parts[6] else parts[5]
    return found


# ---------------------------------------------------------------------- the measurement
def _int8_path(gops: float, fp32_peak: float, flags: dict[str, bool]) -> str:
    if flags.get("amx_int8") and fp32_peak > 0 and gops > 1.25 * VNNI_OVER_FMA * fp32_peak:
        return "AMX-INT8 (above the AVX512-VNNI ceiling of 4x the FP32 FMA peak)"
    if flags.get("avx512_vnni"):
        return "AVX512-VNNI (within the VNNI ceiling)"
    if flags.get("avx_vnni"):
        return "AVX-VNNI"
    return "AVX2/AVX-512 without VNNI"


@dataclass
class PeakRun:
    """Raw kernel measurements (paths not yet labelled) and what could not be measured."""

    results: list[KernelResult]
    skipped: list[str]

    def best_with(self, other: "PeakRun | None") -> "PeakRun":
        """Kernel by kernel, the faster of two measurements: other processes only ever
        lower a throughput, so the best observed is the best estimate of the ceiling."""
        if other is None:
            return self
        theirs = {(r.kernel, r.threads): r for r in other.results}
        best = [max((r, theirs.get((r.kernel, r.threads), r)), key=lambda x: x.peak_gops) for r in self.results]
        return PeakRun(best, self.skipped)


def run_kernels(threads_list: list[int], quick: bool, log: Callable[[str], None] = print,
                openvino: bool = False, with_torch: bool = True) -> PeakRun:
    """Every kernel at every thread count (see the module doc); openvino: OpenVINO's too;
    with_torch=False leaves torch's out (a comparison of the runtime's engines)."""
    rng = np.random.default_rng(0)
    size = 768 if quick else 2048
    conv_channels, conv_hw = (128, 28) if quick else (256, 56)
    plan = TimingPlan(warmup=2, min_runs=5 if quick else 10, max_runs=50, min_time_s=0.3 if quick else 1.5)
    results: list[KernelResult] = []
    skipped: list[str] = []

    try:
        ort_kernels = _ort_kernels(size, conv_channels, conv_hw, rng)
    except ImportError:
        ort_kernels = []
        skipped.append("ORT kernels: the onnx package is needed to build their graphs")
    torch, torch_kernels, impls = None, [], {}
    if with_torch:
        try:
            import torch

            from fhtp.train.loop import cpu_has_bf16

            torch_kernels = _torch_kernels(size, rng)
            if not cpu_has_bf16():
                torch_kernels = [k for k in torch_kernels if k[1] != "bf16"]
                skipped.append("torch bf16 matmul: this CPU has no bfloat16 instructions (AVX512-BF16 or AMX)")
            impls = onednn_implementations()
        except ImportError:
            torch = None
            skipped.append("torch kernels: torch is not installed")

    ov_kernels = []
    if openvino:
        try:
            ov_kernels = _openvino_kernels(size, conv_channels, conv_hw, rng)
        except ImportError:
            skipped.append("OpenVINO kernels: the onnx package is needed to build their graphs")

    for threads in threads_list:
        for name, precision, shape, ops, model, feed, ov_precision in ov_kernels:
            results.append(_time_openvino(name, precision, shape, ops, model, feed, ov_precision, threads, plan))
        for name, precision, shape, ops, model, feed in ort_kernels:
            session = _ort_session(model, threads)
            lat = time_calls(lambda s=session, f=feed: s.run(None, f), plan)
            results.append(KernelResult(name, precision, threads, shape, ops, ops / lat.min_ms / 1e6,
                                        ops / lat.median_ms / 1e6, f"onnxruntime {ort.__version__}", ORT_PATHS[name]))
            del session
        if torch is not None:
            previous = torch.get_num_threads()
            torch.set_num_threads(threads)
            try:
                for name, precision, shape, ops, fn, library in torch_kernels:
                    lat = time_calls(fn, plan)
                    results.append(KernelResult(name, precision, threads, shape, ops, ops / lat.min_ms / 1e6,
                                                ops / lat.median_ms / 1e6, f"torch {torch.__version__} {library}",
                                                impls.get(name, library)))
            finally:
                torch.set_num_threads(previous)
        for r in results:
            if r.threads == threads:
                log(f"  peak {r.kernel:<20} {threads} thr  {r.peak_gops:8.1f} G{'FLOP' if r.precision != 'int8' else 'OP'}/s")
    return PeakRun(results, skipped)


def _time_openvino(name, precision, shape, ops, model: bytes, feed, ov_precision: str, threads: int,
                   plan: TimingPlan) -> KernelResult:
    import tempfile

    from fhtp.runtime.sessions import openvino_compile, openvino_version

    with tempfile.TemporaryDirectory(prefix="fhtp-bench-ov-") as tmp:
        path = os.path.join(tmp, f"{name}.onnx")
        with open(path, "wb") as f:
            f.write(model)
        settings = SessionSettings(engine="openvino", intra_op_threads=threads, compile_cache=False)
        compiled = openvino_compile(path, settings, ov_precision, perf_counters=True).model
    request = compiled.create_infer_request()
    lat = time_calls(lambda: request.infer(feed), plan)
    return KernelResult(name, precision, threads, shape, ops, ops / lat.min_ms / 1e6, ops / lat.median_ms / 1e6,
                        f"openvino {openvino_version()}", _openvino_kernel_path(request))


def peak_section(run: PeakRun, flags: dict[str, bool], measurements: int = 1) -> dict:
    """The limits section: every kernel with its instruction path, and per thread count
    limits[threads]["fp32"]: the best FP32 kernel (FMA limit); ["int8_conv"]: the INT8
    convolution path that QDQ encoders take in ORT; ["int8"]: the best INT8 kernel of all;
    ["bf16"]: the best bf16 kernel; ["openvino_{bf16,int8}_{conv,matmul}"]: OpenVINO's."""
    threads_list = sorted({r.threads for r in run.results})
    limits: dict[str, dict] = {}
    labelled = []
    for threads in threads_list:
        mine = [r for r in run.results if r.threads == threads]
        fp32_peak = max((r.peak_gops for r in mine if r.precision == "fp32"), default=0.0)
        for r in mine:  # label the INT8 paths now that the FP32 FMA peak is known
            if r.precision == "int8":
                r = KernelResult(**{**r.__dict__, "path": f"{r.path}; {_int8_path(r.peak_gops, fp32_peak, flags)}"})
            elif r.precision == "fp32" and flags.get("avx512f"):
                r = KernelResult(**{**r.__dict__, "path": f"{r.path}; AVX-512F FMA"})
            labelled.append(r)
        mine = [r for r in labelled if r.threads == threads]
        entry = {}
        for key, pick in (("fp32", lambda r: r.precision == "fp32"),
                          ("int8_conv", lambda r: r.kernel == "ort_qlinearconv3x3"),
                          ("int8", lambda r: r.precision == "int8"),
                          ("bf16", lambda r: r.precision == "bf16"),
                          ("openvino_bf16_conv", lambda r: r.kernel == "openvino_conv3x3_bf16"),
                          ("openvino_bf16_matmul", lambda r: r.kernel == "openvino_matmul_bf16"),
                          ("openvino_int8_conv", lambda r: r.kernel == "openvino_conv3x3_int8"),
                          ("openvino_int8_matmul", lambda r: r.kernel == "openvino_matmul_int8")):
            cands = [r for r in mine if pick(r)]
            if cands:
                best = max(cands, key=lambda r: r.peak_gops)
                entry[key] = {"gops": round(best.peak_gops, 2), "kernel": best.kernel, "path": best.path}
        limits[str(threads)] = entry
    return {"kernels": [r.to_dict() for r in labelled], "limits": limits, "skipped": run.skipped,
            "measurements": measurements,
            "method": "fastest of the timed calls of each kernel, best of the measurements; 2 ops per "
                      "multiply-accumulate; INT8 path inferred against 4x the FP32 FMA peak (see fhtp.benchmarks.peak)"}

