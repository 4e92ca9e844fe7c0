"""export_bundle: an FHTP model -> a verified bundle folder (three graphs + manifest.json).

Everything is written into a temporary sibling folder and renamed into place at the
end, so a failed or interrupted export never leaves a folder that looks like a bundle.
Order: export and check each graph -> count costs -> parity (PyTorch vs ORT) -> INT8
(optional) -> OpenVINO bf16/INT8 agreement (when OpenVINO is installed) -> the manifest as
metadata_props in every graph -> hashes and manifest.json -> re-read and verify -> rename.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Callable

import onnx

from fhtp.models.checkpoint import Labels
from fhtp.models.network import FHTP
from fhtp.models.taxonomy import Taxonomy
from fhtp.runtime.bundle import (GRAPHS, MANIFEST_NAME, METADATA_KEY, Manifest, graph_file, load_manifest,
                                 write_manifest)
from fhtp.runtime.sessions import ort_session

from .flop_count import count_costs
from .errors import ExportError
from .graph_export import DEFAULT_EXPORTER, OPSET, check_contract, export_graph, graph_opset
from .inputs import parity_clips
from .manifest import model_manifest
from .parity import GraphChain, Tolerance, measure_parity, parity_failures

# Ops that have no place in an inference graph: losses, and ops that only train.
TRAINING_ONLY_OPS = frozenset({"Dropout", "SoftmaxCrossEntropyLoss", "NegativeLogLikelihoodLoss", "Gradient",
                               "Momentum", "Adagrad", "Adam"})
PARITY_SEED = 20231120


def export_bundle(model: FHTP, labels: Labels, taxonomy: Taxonomy, out_dir: str | Path, *, int8: bool = False,
                  calibration: str | Path | None = None, force: bool = False, check_parity: bool = True,
                  extra: dict | None = None, log: Callable[[str], None] = print,
                  exporter: str = DEFAULT_EXPORTER) -> Manifest:
    """Export `model` (an FHTP; put in eval mode) to the bundle folder `out_dir`.

    int8: also write *_int8.onnx (static QDQ encoder; the transformers in whatever measures best),
    calibrated on `calibration` (an image folder, or "synth"/None for generated frames).
    force: replace an existing bundle at out_dir. check_parity: measure parity and fail when it is
    out of bounds (False only for benchmarking; the manifest then says it was not measured).
    extra: the checkpoint's extra dict (default_intrinsics, training facts). exporter: the torch.onnx
    exporter, "dynamo" or "torchscript" (see export_graph). Returns the manifest
    as written. Raises ExportError (one-line message) on bad input or failed checks. The model is
    exported and checked in eval mode and handed back in the mode it came in.
    """
    was_training = model.training
    try:
        return _export_bundle(model, labels, taxonomy, Path(out_dir), int8, calibration, force, check_parity, extra,
                              log, exporter)
    finally:
        model.train(was_training)


def _export_bundle(model: FHTP, labels: Labels, taxonomy: Taxonomy, out_dir: Path, int8: bool, calibration, force: bool,
                   check_parity: bool, extra: dict | None, log: Callable[[str], None], exporter: str) -> Manifest:
    start = time.perf_counter()
    check_destination(out_dir, force)
    model.eval()
    cfg = model.cfg
    manifest = model_manifest(model, labels, taxonomy, extra)
    manifest.versions["torch.onnx exporter"] = exporter
    manifest.versions["onnx_opset"] = OPSET
    calibration_source = None
    if int8:
        from .calibration import CalibrationSource

        calibration_source = CalibrationSource.resolve(calibration, cfg)  # fail early, before the long work
    log(f"fhtp-export: {cfg.preset} model ({cfg.backbone}, {cfg.input_width}x{cfg.input_height}, "
        f"{cfg.num_hands} hand{'s' if cfg.num_hands > 1 else ''}, hand type {cfg.hand_type_feature}, "
        f"k={cfg.segment_length} K={cfg.clip_length}) -> {out_dir}")

    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".partial", dir=out_dir.parent))
    except OSError as e:
        raise ExportError(f"{out_dir}: cannot write the bundle there ({e.strerror or e})") from None
    try:
        for spec in GRAPHS:
            t = time.perf_counter()
            path = work / spec.file
            proto = export_graph(model, spec.name, path, exporter=exporter)
            check_graph(proto, path, manifest)
            log(f"  {spec.file:<16} {_mb(path):>8}  exported and checked in {time.perf_counter() - t:.1f} s")
        manifest.cost = count_costs(model)

        if check_parity:
            t = time.perf_counter()
            manifest.parity = run_parity(model, work, manifest, seed=PARITY_SEED)
            log(f"  parity           {parity_summary(manifest.parity)} ({time.perf_counter() - t:.1f} s)")
            failures = parity_failures(manifest.parity)
            if failures:
                raise ExportError(f"parity out of bounds, no bundle written: {'; '.join(failures[:4])}")
        else:
            manifest.parity = {"measured": False, "reason": "export_bundle(check_parity=False)"}
            log("  parity           not measured (check_parity=False)")

        reference = None
        if int8:
            from .quantize import quantize_bundle

            reference = quantize_bundle(model, work, manifest, calibration_source, log=log)
            for spec in GRAPHS:
                path = work / graph_file(spec.name, "int8")
                check_graph(onnx.load_model(str(path)), path, manifest)
        manifest.engines = {"openvino": engine_agreement(work, manifest, cfg, reference, log)}

        embed_manifest(work, manifest)
        write_manifest(work, manifest)
        load_manifest(work, verify=True)
        _move_into_place(work, out_dir)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    sizes = ", ".join(f"{name} {_mb(out_dir / name).strip()}" for name in manifest.files)
    log(f"bundle written in {time.perf_counter() - start:.1f} s: {out_dir} ({sizes})")
    return manifest


def engine_agreement(folder: Path, manifest: Manifest, cfg, reference, log: Callable[[str], None]) -> dict:
    """manifest.engines["openvino"]: OpenVINO bf16 (and INT8) against the FP32 ORT chain on the
    validation clips (the INT8 step's reference when there was one; measured here otherwise)."""
    from fhtp.runtime.sessions import openvino_missing

    from .agreement import openvino_agreement
    from .quantize import fp32_chain, validation_reference

    if reference is None and openvino_missing() is None:
        reference = validation_reference(fp32_chain(folder, cfg, manifest), cfg, manifest)
    return openvino_agreement(folder, manifest, reference, log)


def check_graph(proto: onnx.ModelProto, path: Path, manifest: Manifest) -> None:
    """onnx.checker full check (from the file, so it sees what was written), the contract, the
    opset the manifest records (where it records one) and no training-only op."""
    try:
        onnx.checker.check_model(str(path), full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as e:
        raise ExportError(f"{path.name}: onnx.checker rejects the exported graph ({str(e).splitlines()[0]})") from None
    graph = _spec_of(path.name)
    check_contract(proto, graph, manifest)
    recorded = manifest.versions.get("onnx_opset")
    if recorded is not None and graph_opset(proto) != recorded:
        raise ExportError(f"{path.name}: imports ONNX opset {graph_opset(proto)}, the manifest records {recorded}")
    bad = sorted({n.op_type for n in proto.graph.node} & TRAINING_ONLY_OPS)
    if bad:
        raise ExportError(f"{path.name}: holds training-only ops {', '.join(bad)}")


def _spec_of(file_name: str):
    for spec in GRAPHS:
        if file_name in (spec.file, graph_file(spec.name, "int8")):
            return spec
    raise KeyError(file_name)


def run_parity(model: FHTP, folder: Path, manifest: Manifest, seed: int, precision: str = "fp32") -> dict:
    """Parity figures of the graphs in `folder` against `model`, on fresh clips."""
    chain = GraphChain(*(ort_session(folder / graph_file(g.name, precision)) for g in GRAPHS),
                       segment_length=model.cfg.segment_length, has_hand_type=manifest.has_hand_type)
    clips = parity_clips(model.cfg, manifest.default_intrinsics, seed)
    return measure_parity(model, chain, clips, Tolerance())


def parity_summary(parity: dict) -> str:
    e2e = parity["end_to_end"]
    parts = [f"{parity['inputs']['frames']} frames ({parity['inputs']['source']})",
             f"joints3d max {e2e['joints3d']['max_diff_mm']:.2g} mm",
             f"action argmax {e2e['action_argmax']['agree']}/{e2e['action_argmax']['total']}"]
    if "hand_type_argmax" in e2e:
        parts.append(f"hand type {e2e['hand_type_argmax']['agree']}/{e2e['hand_type_argmax']['total']}")
    parts.append("in bounds" if parity["passed"] else "OUT OF BOUNDS")
    return ", ".join(parts)


def embed_manifest(folder: Path, manifest: Manifest) -> None:
    """Write the manifest (without hashes) into every graph's metadata_props under METADATA_KEY."""
    text = manifest.metadata_json()
    for precision in manifest.precisions:
        for spec in GRAPHS:
            path = folder / graph_file(spec.name, precision)
            proto = onnx.load_model(str(path))
            props = {p.key: p.value for p in proto.metadata_props}
            props[METADATA_KEY] = text
            onnx.helper.set_model_props(proto, props)
            onnx.save_model(proto, str(path))


def check_destination(out_dir: Path, force: bool) -> None:
    if not out_dir.exists():
        return
    if not force:
        raise ExportError(f"{out_dir}: output folder exists; pass --force to replace it")
    if not out_dir.is_dir():
        raise ExportError(f"{out_dir}: exists and is not a folder; refusing to replace it")
    if any(out_dir.iterdir()) and not (out_dir / MANIFEST_NAME).is_file():
        raise ExportError(f"{out_dir}: exists and is not an fhtp bundle (no {MANIFEST_NAME}); "
                          f"refusing to replace it even with --force")


def _move_into_place(work: Path, out_dir: Path) -> None:
    """Rename the finished folder to out_dir, replacing an old bundle there only at the very end."""
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{time.time_ns()}")
        out_dir.rename(old)
    work.rename(out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _mb(path: Path) -> str:
    return f"{path.stat().st_size / 1e6:.2f} MB"
