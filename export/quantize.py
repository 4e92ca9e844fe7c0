"""INT8 graphs beside the FP32 ones, with onnxruntime.quantization's own tooling.

Encoder: quant_pre_process, then static QDQ quantization (u8 activations, s8 per-channel
weights) calibrated on frames from a CalibrationSource. Transformers (local, global): three
candidates are measured -- FP32 as is, dynamic INT8 MatMul, static QDQ of the MatMuls
(calibrated on the FP32 graphs' own inputs for the calibration frames) -- and the fastest one whose outputs
stay within QUALITY_BOUNDS of FP32 on the same inputs is kept, provided it is at least
MIN_SPEEDUP faster than FP32; the manifest records every measurement and why the winner won.
The hand-type text table is never quantized (its Gather is excluded).

Agreement figures (manifest.quantization["agreement"]) compare the INT8 chain with the FP32
chain on validation clips (generated ones when fhtp.train.data.synth is importable): action
argmax after every segment (as streaming reports it), hand-type and object argmax per real
frame, and the joint displacement / MEPE change in mm.
"""
from __future__ import annotations

import contextlib
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import onnx

from fhtp.models.network import FHTP
from fhtp.runtime.bundle import GRAPHS, TEXT_TABLE_INITIALIZER, Manifest, graph_file
from fhtp.runtime.sessions import SessionSettings, ort_session

from .calibration import CalibrationSource
from .inputs import ClipBatch, jittered_intrinsics, validation_clips
from .parity import GraphChain

CALIBRATION_FRAMES = 64
VALIDATION_CLIPS = 32  # the held-out subject has ~2 clips per action of the generated set
CALIBRATION_SEED = 4242
VALIDATION_SEED = 9191
TIMING_RUNS = 25
# The transformers' static candidate quantizes their matrix products, like the dynamic one;
# LayerNorm, Softmax and the element-wise ops stay in float.
TRANSFORMER_QDQ_OPS = ["MatMul", "Gemm"]
MIN_SPEEDUP = 1.10  # a quantized transformer must be this much faster than FP32 to be kept
# A transformer candidate is acceptable when, against FP32 on the same inputs:
QUALITY_BOUNDS = {"action_agreement": 0.99, "hand_type_agreement": 0.99, "object_agreement": 0.99,
                  "joints_mean_diff_mm": 1.0}


@dataclass(frozen=True)
class QuantSettings:
    """What quantize_static is called with for the encoder (recorded in the manifest)."""

    activation_type: str = "QUInt8"
    weight_type: str = "QInt8"
    per_channel: bool = True
    calibrate_method: str = "MinMax"
    reduce_range: bool = False  # VNNI/AMX CPUs accumulate u8 x s8 without saturation

    def to_dict(self) -> dict:
        return {"format": "QDQ", "activation_type": self.activation_type, "weight_type": self.weight_type,
                "per_channel": self.per_channel, "calibrate_method": self.calibrate_method,
                "reduce_range": self.reduce_range, "pre_process": "onnxruntime.quantization.quant_pre_process"}


CALIBRATION_STRIDE = 8  # feeds per calibration pass: bounds the memory of the collected activations


class FeedReader:
    """onnxruntime.quantization CalibrationDataReader over a list of feed dicts, with the
    __len__/set_range protocol of its strided MinMax calibration (ranges merged pass by pass)."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]):
        self._feeds = feeds
        self._next = iter(feeds)

    def __len__(self) -> int:
        return len(self._feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._next, None)

    def set_range(self, start_index: int, end_index: int) -> None:
        self._next = iter(self._feeds[start_index:end_index])


def _reader(feeds: list[dict[str, np.ndarray]]):
    from onnxruntime.quantization import CalibrationDataReader

    class Reader(FeedReader, CalibrationDataReader):
        pass

    return Reader(feeds)


def pre_process(src: Path, dst: Path) -> None:
    """ORT's quantization pre-processing: symbolic shape inference and graph optimisation."""
    from onnxruntime.quantization.shape_inference import quant_pre_process

    quant_pre_process(str(src), str(dst), skip_symbolic_shape=False)


@contextlib.contextmanager
def quiet_quantizer():
    """onnxruntime.quantization reports through the root logger (e.g. per-channel axis notes on
    1-D weights it then quantizes per tensor); a CLI user needs none of it."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


def quantize_qdq(src: Path, dst: Path, feeds: list[dict[str, np.ndarray]], settings: QuantSettings,
                 exclude: list[str] | None = None, op_types: list[str] | None = None) -> None:
    """Static QDQ quantization of `src` (pre-processed first) calibrated on `feeds`; op_types None
    quantizes every op type the tool supports."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    stride = min(CALIBRATION_STRIDE, len(feeds))
    feeds = feeds[:len(feeds) - len(feeds) % stride]  # the strided calibration takes whole passes
    with tempfile.TemporaryDirectory() as tmp, quiet_quantizer():
        pre = Path(tmp) / "pre.onnx"
        pre_process(src, pre)
        quantize_static(str(pre), str(dst), _reader(feeds), quant_format=QuantFormat.QDQ, op_types_to_quantize=op_types,
                        per_channel=settings.per_channel, reduce_range=settings.reduce_range,
                        activation_type=getattr(QuantType, settings.activation_type),
                        weight_type=getattr(QuantType, settings.weight_type),
                        calibrate_method=getattr(CalibrationMethod, settings.calibrate_method),
                        nodes_to_exclude=exclude or [], extra_options={"CalibStridedMinMax": stride})


def quantize_dynamic_matmul(src: Path, dst: Path) -> None:
    """Dynamic INT8 MatMul (weights s8, activations quantized at run time)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    with tempfile.TemporaryDirectory() as tmp, quiet_quantizer():
        pre = Path(tmp) / "pre.onnx"
        pre_process(src, pre)
        quantize_dynamic(str(pre), str(dst), op_types_to_quantize=["MatMul"], weight_type=QuantType.QInt8,
                         per_channel=False)


def int8_encoder_slower(latency_ms: dict[str, float]) -> bool:
    """Whether the INT8 encoder measured no faster than FP32 ({"fp32": ms, "int8": ms})."""
    return latency_ms["int8"] >= latency_ms["fp32"]


def int8_not_advised(quantization: dict) -> str | None:
    """Why a bundle's INT8 set should not be the one fhtp-run is pointed at (manifest.quantization),
    or None when its encoder measured faster than FP32 and the whole INT8 chain agrees with FP32
    within QUALITY_BOUNDS. The encoder is written whatever it measures (fhtp-bench measures it,
    and OpenVINO's INT8 runs the same QDQ graph); this only decides what the exporter recommends."""
    encoder = quantization["encoder"]
    if int8_encoder_slower(encoder["latency_ms"]):
        return f"its INT8 encoder measured slower than FP32 ({encoder['latency_ms']['int8']:.2f} vs " \
               f"{encoder['latency_ms']['fp32']:.2f} ms)"
    misses = within_bounds(quantization["agreement"])
    if misses:
        return "INT8 agrees with FP32 outside the quality bounds (" + "; ".join(misses) + ")"
    return None


def table_readers(path: Path) -> list[str]:
    """Names of the nodes that read the text table (kept in float)."""
    proto = onnx.load_model(str(path))
    return [n.name for n in proto.graph.node if TEXT_TABLE_INITIALIZER in n.input]


def median_latency_ms(sessions: dict[str, object], feeds: dict[str, np.ndarray], runs: int = TIMING_RUNS) -> dict[str, float]:
    """Median run time per session on the same feeds, runs interleaved so load affects all alike."""
    for s in sessions.values():
        for _ in range(3):
            s.run(None, feeds)
    times: dict[str, list[float]] = {k: [] for k in sessions}
    for _ in range(runs):
        for name, s in sessions.items():
            t = time.perf_counter()
            s.run(None, feeds)
            times[name].append((time.perf_counter() - t) * 1e3)
    return {k: float(np.median(v)) for k, v in times.items()}


# ---------------------------------------------------------------------- agreement
def prefix_valid(valid: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Every action update of streaming: for each clip and each segment that holds a real frame,
    the valid mask of the frames seen so far. Returns (clip index (U,), valid (U, K))."""
    rows, masks = [], []
    K = valid.shape[1]
    for b, v in enumerate(valid):
        for s in range(K // k):
            if v[s * k]:
                rows.append(b)
                masks.append(v & (np.arange(K) < (s + 1) * k))
    return np.asarray(rows), np.asarray(masks)


def chain_outputs(chain: GraphChain, clips: ClipBatch, features: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The chain's outputs on the real frames of `clips` (padding is not encoded): features,
    the local outputs, and action_prob at every action update. `features` (B, K, C) skips the encoder."""
    out = {"feature": chain.encode(clips.frames, clips.valid) if features is None else features}
    out.update(chain.local_step(out["feature"], clips.valid, clips.intrinsics))
    rows, masks = prefix_valid(clips.valid, chain.k)
    out["update_action_prob"] = chain.global_step(out["token"][rows], masks)
    return out


def agreement(test: dict[str, np.ndarray], ref: dict[str, np.ndarray], clips: ClipBatch) -> dict:
    """How closely `test` outputs follow `ref` (both from chain_outputs / the local or global graph)."""
    valid = clips.valid
    figures: dict = {}
    if "update_action_prob" in test:
        same = test["update_action_prob"].argmax(-1) == ref["update_action_prob"].argmax(-1)
        figures["action_agreement"] = float(same.mean())
        figures["action_updates"] = int(same.size)
        figures["action_prob_max_diff"] = float(np.abs(test["update_action_prob"] - ref["update_action_prob"]).max())
    if "joints3d" in test:
        if "hand_type_prob" in test:
            same = test["hand_type_prob"].argmax(-1) == ref["hand_type_prob"].argmax(-1)  # (B, K, Hn)
            figures["hand_type_agreement"] = float(same[valid].mean())
        same = test["object_prob"].argmax(-1) == ref["object_prob"].argmax(-1)
        figures["object_agreement"] = float(same[valid].mean())
        diff_mm = np.linalg.norm(test["joints3d"] - ref["joints3d"], axis=-1)[valid] * 1000.0  # (frames, J)
        figures["joints_mean_diff_mm"] = float(diff_mm.mean())
        figures["joints_max_diff_mm"] = float(diff_mm.max())
        figures["frames"] = int(valid.sum())
    return figures


def mepe_mm(joints3d_m: np.ndarray, clips: ClipBatch) -> float | None:
    """Mean end-point error (mm) against the clips' ground truth, over real frames and annotated hands."""
    if clips.joints3d_m is None:
        return None
    hands = clips.joints_valid.shape[-1]
    err = np.linalg.norm(joints3d_m - clips.joints3d_m, axis=-1) * 1000.0  # (B, K, J)
    err = err.reshape(*err.shape[:2], hands, -1)
    mask = clips.joints_valid & clips.valid[..., None]
    return float(err[mask].mean()) if mask.any() else None


def within_bounds(figures: dict) -> list[str]:
    """The QUALITY_BOUNDS a candidate misses, as phrases ('action agreement 0.950 < 0.99')."""
    misses = []
    for key, bound in QUALITY_BOUNDS.items():
        if key not in figures:
            continue
        value = figures[key]
        bad = value > bound if key.endswith("_mm") else value < bound
        if bad:
            misses.append(f"{key.replace('_', ' ')} {value:.3f} {'>' if key.endswith('_mm') else '<'} {bound}")
    return misses


# ---------------------------------------------------------------------- the bundle step
@dataclass
class Reference:
    """The FP32 ONNX Runtime chain's outputs on the validation clips: what every other
    precision and engine is compared with."""

    clips: ClipBatch
    outputs: dict[str, np.ndarray]


def fp32_chain(folder: Path, cfg, manifest: Manifest) -> GraphChain:
    """The FP32 graphs of `folder` in ONNX Runtime under the engine's session settings."""
    sessions = {g.name: ort_session(folder / graph_file(g.name)) for g in GRAPHS}
    return GraphChain(sessions["encoder"], sessions["local"], sessions["global"], cfg.segment_length,
                      manifest.has_hand_type)


def validation_reference(chain32: GraphChain, cfg, manifest: Manifest) -> Reference:
    """Generated held-out clips (VALIDATION_SEED) and the FP32 chain's outputs on them."""
    clips = validation_clips(cfg, manifest.default_intrinsics, VALIDATION_CLIPS, VALIDATION_SEED)
    return Reference(clips, chain_outputs(chain32, clips))


def quantize_bundle(model: FHTP, folder: Path, manifest: Manifest, calibration: CalibrationSource,
                    log: Callable[[str], None] = print) -> Reference:
    """Write encoder_int8.onnx, local_int8.onnx and global_int8.onnx into `folder` (which holds the
    FP32 graphs) and fill manifest.quantization and manifest.precisions. Returns the FP32
    reference on the validation clips (the OpenVINO agreement checks reuse it)."""
    cfg = model.cfg
    t0 = time.perf_counter()
    frames, what = calibration.frames(CALIBRATION_FRAMES, CALIBRATION_SEED)
    if len(frames) >= CALIBRATION_STRIDE:  # the strided calibration takes whole passes
        frames = frames[:len(frames) - len(frames) % CALIBRATION_STRIDE]
    calibration_note = f"{len(frames)} {what}"
    settings = QuantSettings()
    fp32 = {g.name: folder / graph_file(g.name) for g in GRAPHS}
    int8 = {g.name: folder / graph_file(g.name, "int8") for g in GRAPHS}

    quantize_qdq(fp32["encoder"], int8["encoder"], [{"image": f[None]} for f in frames], settings)
    sessions32 = {g: ort_session(p) for g, p in fp32.items()}
    enc8 = ort_session(int8["encoder"])
    image = frames[:1]
    encoder_ms = median_latency_ms({"fp32": sessions32["encoder"], "int8": enc8}, {"image": image})
    log(f"  {int8['encoder'].name:<16} {_mb(int8['encoder']):>8}  static QDQ on {calibration_note}: "
        f"{encoder_ms['fp32']:.1f} -> {encoder_ms['int8']:.1f} ms per frame ({SessionSettings().resolved_threads()} threads, "
        f"{time.perf_counter() - t0:.1f} s)")
    encoder_note = None
    if int8_encoder_slower(encoder_ms):
        # Small depthwise/hard-swish backbones (the tiny preset's MobileNetV3) can run slower in INT8 on
        # x86: say so rather than let --precision int8 look like the fast choice.
        encoder_note = (f"the INT8 encoder measured slower than FP32 here ({encoder_ms['int8']:.2f} vs "
                        f"{encoder_ms['fp32']:.2f} ms): run this bundle with --precision fp32")
        log(f"  note: {encoder_note}")

    # Inputs of the transformers, from the FP32 graphs: calibration and validation alike.
    has_type = manifest.has_hand_type
    chain32 = GraphChain(sessions32["encoder"], sessions32["local"], sessions32["global"], cfg.segment_length, has_type)
    calib_clips = _clips_from_frames(frames, cfg, manifest.default_intrinsics)
    calib_local = _local_feeds(chain32, calib_clips)
    calib_global = _global_feeds(chain32, calib_clips, calib_local)
    reference = validation_reference(chain32, cfg, manifest)
    val_clips, ref32 = reference.clips, reference.outputs

    choices = {}
    for graph, calib_feeds in (("local", calib_local), ("global", calib_global)):
        t = time.perf_counter()
        choices[graph] = choose_transformer(graph, fp32[graph], int8[graph], calib_feeds, chain32, val_clips, ref32,
                                            settings)
        c = choices[graph]
        log(f"  {int8[graph].name:<16} {_mb(int8[graph]):>8}  {c['method']}: {c['reason']} "
            f"({time.perf_counter() - t:.1f} s)")

    chain8 = GraphChain(enc8, ort_session(int8["local"]), ort_session(int8["global"]), cfg.segment_length, has_type)
    out8 = chain_outputs(chain8, val_clips)
    figures = agreement(out8, ref32, val_clips)
    # The FP32 transformers on the INT8 encoder's features: what the encoder alone changes.
    figures["encoder_int8_only"] = agreement(chain_outputs(chain32, val_clips, out8["feature"]), ref32, val_clips)
    mepe32, mepe8 = mepe_mm(ref32["joints3d"], val_clips), mepe_mm(out8["joints3d"], val_clips)
    figures["mepe_fp32_mm"], figures["mepe_int8_mm"] = mepe32, mepe8
    figures["mepe_change_mm"] = None if mepe32 is None else mepe8 - mepe32
    # The encoder has no FP32 fallback in the INT8 set (see int8_not_advised), so its own misses
    # of the transformers' bounds are recorded and said rather than decided on.
    encoder_misses = within_bounds(figures["encoder_int8_only"])
    if encoder_misses:
        log(f"  note: the INT8 encoder alone is outside the quality bounds: {'; '.join(encoder_misses)}")
    manifest.quantization = {
        "tool": "onnxruntime.quantization",
        "encoder": {**settings.to_dict(), "calibration": calibration_note, "calibration_frames": int(len(frames)),
                    "latency_ms": {"fp32": encoder_ms["fp32"], "int8": encoder_ms["int8"]},
                    "excluded_nodes": [], "note": encoder_note, "misses": encoder_misses},
        "local": choices["local"],
        "global": choices["global"],
        "agreement": figures,
        "validation": {"source": val_clips.source, "clips": len(val_clips),
                       "valid_lengths": [int(v.sum()) for v in val_clips.valid]},
        "timing": {**SessionSettings().to_dict(), "runs": TIMING_RUNS, "statistic": "median", "batch": 1,
                   "note": "the engine's default session settings (fhtp.runtime.sessions)"},
        "quality_bounds": QUALITY_BOUNDS,
        "min_speedup": MIN_SPEEDUP,
    }
    manifest.precisions = ["fp32", "int8"]
    log(f"  int8 agreement   {summarise_agreement(figures, val_clips.source)} ({time.perf_counter() - t0:.1f} s in all)")
    return reference


def choose_transformer(graph: str, src: Path, dst: Path, calib_feeds: list[dict[str, np.ndarray]], chain32: GraphChain,
                       val_clips: ClipBatch, ref32: dict, settings: QuantSettings) -> dict:
    """Measure FP32, dynamic INT8 MatMul and static QDQ for one transformer graph; write the winner
    to `dst` and return the record (every candidate's latency and agreement, the reason)."""
    with tempfile.TemporaryDirectory() as tmp:
        candidates = {"fp32": src}
        errors = {}
        for method, make in (("dynamic", lambda p: quantize_dynamic_matmul(src, p)),
                             ("qdq", lambda p: quantize_qdq(src, p, calib_feeds, settings, exclude=table_readers(src),
                                                            op_types=TRANSFORMER_QDQ_OPS))):
            path = Path(tmp) / f"{method}.onnx"
            try:
                make(path)
                candidates[method] = path
            except Exception as e:  # a tool failure only removes that candidate; it is recorded
                errors[method] = f"{type(e).__name__}: {str(e).splitlines()[0][:160]}"
        sessions = {m: ort_session(p) for m, p in candidates.items()}
        latency = median_latency_ms(sessions, {k: v[:1] for k, v in calib_feeds[0].items()})
        records = {}
        for method, session in sessions.items():
            out = _graph_outputs(graph, session, chain32, val_clips, ref32)
            figures = agreement(out, ref32, val_clips)
            records[method] = {"latency_ms": latency[method], "speedup": latency["fp32"] / latency[method],
                               "agreement": figures, "misses": within_bounds(figures)}
        for method, error in errors.items():
            records[method] = {"error": error}
        winner, reason = "fp32", "FP32 kept: no quantized candidate measured"
        fast = [m for m in ("dynamic", "qdq") if m in sessions]
        good = [m for m in fast if not records[m]["misses"] and records[m]["speedup"] >= MIN_SPEEDUP]
        if good:
            winner = min(good, key=lambda m: records[m]["latency_ms"])
            reason = (f"{records[winner]['latency_ms']:.2f} ms vs FP32 {latency['fp32']:.2f} ms "
                      f"({records[winner]['speedup']:.2f}x) within the quality bounds")
        elif fast:
            parts = []
            for m in fast:
                why = "; ".join(records[m]["misses"]) or f"only {records[m]['speedup']:.2f}x faster (< {MIN_SPEEDUP}x)"
                parts.append(f"{m} {records[m]['latency_ms']:.2f} ms: {why}")
            reason = f"FP32 kept ({latency['fp32']:.2f} ms): " + "; ".join(parts)
        shutil.copyfile(candidates[winner], dst)
    return {"method": winner, "reason": reason, "candidates": records,
            **({"excluded_nodes": table_readers(src)} if graph == "local" else {})}


def _graph_outputs(graph: str, session, chain32: GraphChain, clips: ClipBatch, ref32: dict) -> dict[str, np.ndarray]:
    """One transformer graph (candidate `session`) on the FP32 chain's inputs for it."""
    if graph == "local":
        trial = GraphChain(chain32.encoder, session, chain32.global_, chain32.k, "hand_type_prob" in ref32)
        return trial.local_step(ref32["feature"], clips.valid, clips.intrinsics)
    rows, masks = prefix_valid(clips.valid, chain32.k)
    trial = GraphChain(chain32.encoder, chain32.local, session, chain32.k, "hand_type_prob" in ref32)
    return {"update_action_prob": trial.global_step(ref32["token"][rows], masks)}


def _clips_from_frames(frames: np.ndarray, cfg, camera: dict) -> ClipBatch:
    """Calibration frames as fully valid clips of K (the last clip padded) for the transformers' inputs."""
    K = cfg.clip_length
    n = len(frames)
    B = max(1, -(-n // K))
    padded = np.zeros((B * K, *frames.shape[1:]), np.uint8)
    padded[:n] = frames
    valid = (np.arange(B * K) < n).reshape(B, K)
    valid[:, 0] = True
    rng = np.random.default_rng(CALIBRATION_SEED)
    return ClipBatch(padded.reshape(B, K, *frames.shape[1:]), valid, jittered_intrinsics(cfg, camera, B, rng), "calibration")


def _local_feeds(chain: GraphChain, clips: ClipBatch) -> list[dict[str, np.ndarray]]:
    features = chain.encode(clips.frames, clips.valid)  # (B, K, C)
    B, K = clips.valid.shape
    k = chain.k
    feeds = []
    for b in range(B):
        for s in range(K // k):
            if clips.valid[b, s * k]:
                feeds.append({"feature": features[b:b + 1, s * k:(s + 1) * k].astype(np.float32),
                              "valid": clips.valid[b:b + 1, s * k:(s + 1) * k],
                              "intrinsics": clips.intrinsics[b:b + 1]})
    return feeds


def _global_feeds(chain: GraphChain, clips: ClipBatch, local_feeds: list[dict[str, np.ndarray]]) -> list[dict[str, np.ndarray]]:
    names = chain.local_outputs
    tokens = [dict(zip(names, chain.local.run(None, f)))["token"] for f in local_feeds]
    token = np.concatenate(tokens, axis=1)  # (1, segments*k, D)
    K = clips.valid.shape[1]
    feeds = []
    for start in range(0, token.shape[1], K):
        part = token[:, start:start + K]
        valid = np.zeros((1, K), bool)
        valid[0, :part.shape[1]] = True
        full = np.zeros((1, K, token.shape[2]), np.float32)
        full[:, :part.shape[1]] = part
        feeds.append({"token": full, "valid": valid})
    # Streaming also runs the global graph on a partly filled ring: calibrate on prefixes too.
    k = chain.k
    for s in range(1, K // k):
        valid = feeds[0]["valid"].copy()
        valid[0, s * k:] = False
        feeds.append({"token": feeds[0]["token"], "valid": valid})
    return feeds


def summarise_agreement(figures: dict, source: str) -> str:
    parts = [f"action {figures['action_agreement']:.1%} of {figures['action_updates']} updates"]
    if "hand_type_agreement" in figures:
        parts.append(f"hand type {figures['hand_type_agreement']:.1%}")
    parts.append(f"object {figures['object_agreement']:.1%}")
    parts.append(f"joints {figures['joints_mean_diff_mm']:.2f} mm mean shift")
    if figures.get("mepe_change_mm") is not None:
        parts.append(f"MEPE {figures['mepe_fp32_mm']:.1f} -> {figures['mepe_int8_mm']:.1f} mm")
    return ", ".join(parts) + f" vs FP32 on {source} clips"


def _mb(path: Path) -> str:
    return f"{path.stat().st_size / 1e6:.2f} MB"
