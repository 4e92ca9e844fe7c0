"""verify_bundle: re-check a bundle on disk, and (given its checkpoint) its parity again.

Checks, in order: the manifest (format version, every file present, every SHA-256),
each graph's embedded manifest facts against manifest.json, onnx.checker, the graph
contract; then, with the checkpoint: that it is the model the bundle was made from
(config and text table) and that the FP32 graphs still match it on fresh inputs.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np
import onnx

from fhtp.runtime.bundle import GRAPHS, TEXT_TABLE_INITIALIZER, BundleError, Manifest, graph_file, load_manifest

from .errors import ExportError
from .exporter import check_graph, parity_summary, run_parity
from .parity import parity_failures

VERIFY_SEED = 777  # other inputs than export's parity run


def verify_bundle(bundle: str | Path, checkpoint: str | Path | None = None,
                  log: Callable[[str], None] = print) -> Manifest:
    """Raise ExportError (one line) unless the bundle is intact and, given `checkpoint`, still in parity."""
    bundle = Path(bundle)
    try:
        manifest = load_manifest(bundle, verify=True)
    except BundleError as e:
        raise ExportError(str(e)) from None
    # load_manifest has checked every field, every hash and each graph's embedded copy of the manifest.
    log(f"fhtp-export --verify {bundle}: manifest, its copies inside the graphs and {len(manifest.files)} file "
        f"hashes match")
    for precision in manifest.precisions:
        for spec in GRAPHS:
            path = bundle / graph_file(spec.name, precision)
            check_graph(onnx.load_model(str(path)), path, manifest)
    log(f"  graphs ({', '.join(manifest.precisions)}): contract, onnx.checker and embedded manifest agree")
    verify_engine_agreement(bundle, manifest, log)
    if checkpoint is not None:
        _verify_against_checkpoint(bundle, manifest, Path(checkpoint), log)
    return manifest


def verify_engine_agreement(bundle: Path, manifest: Manifest, log) -> None:
    """Re-measure the OpenVINO agreement the manifest records (same clips, same bounds) and
    refuse a precision recorded as within its bound that now misses it."""
    from fhtp.runtime.sessions import openvino_missing

    section = (manifest.engines or {}).get("openvino") or {}
    recorded = {p: r for p, r in (section.get("agreement") or {}).items() if "error" not in r}
    if not recorded:
        log(f"  openvino agreement: not recorded ({section.get('skipped', 'no figures')})")
        return
    missing = openvino_missing()
    if missing:
        log(f"  openvino agreement: recorded, not re-checked ({missing} here)")
        return
    from fhtp.models.config import FHTPConfig

    from .agreement import measure, summary
    from .quantize import fp32_chain, validation_reference

    cfg = FHTPConfig.from_dict(manifest.config)
    reference = validation_reference(fp32_chain(bundle, cfg, manifest), cfg, manifest)
    for precision, before in recorded.items():
        now = measure(bundle, manifest, precision, reference)
        if "error" in now:
            raise ExportError(f"{bundle}: OpenVINO {precision} no longer runs: {now['error']}")
        log(f"  openvino {precision}: {summary(now)} (recorded: {summary(before)})")
        if before.get("passed") and not now["passed"]:
            raise ExportError(f"{bundle}: OpenVINO {precision} agreement now misses its bound "
                              f"({'; '.join(now['misses'])}); the manifest records it within")


def _verify_against_checkpoint(bundle: Path, manifest: Manifest, checkpoint: Path, log) -> None:
    from fhtp.models.checkpoint import CheckpointError, load_checkpoint

    try:
        ckpt = load_checkpoint(checkpoint)
    except CheckpointError as e:
        raise ExportError(str(e)) from None
    model = ckpt.model.eval()
    config = model.cfg.to_dict()
    differ = sorted(k for k in set(config) | set(manifest.config) if config.get(k) != manifest.config.get(k))
    if differ:
        raise ExportError(f"{checkpoint}: not the model of bundle {bundle} (config differs in {', '.join(differ[:6])})")
    if model.cfg.hand_type_feature == "text":
        local = onnx.load_model(str(bundle / graph_file("local")))
        table = next(onnx.numpy_helper.to_array(i) for i in local.graph.initializer if i.name == TEXT_TABLE_INITIALIZER)
        if not np.array_equal(table, model.hand_type_text_table.numpy()):
            raise ExportError(f"{checkpoint}: its hand-type text table differs from the one in {bundle / 'local.onnx'}")
    t = time.perf_counter()
    parity = run_parity(model, bundle, manifest, seed=VERIFY_SEED)
    log(f"  parity against {checkpoint.name}: {parity_summary(parity)} ({time.perf_counter() - t:.1f} s)")
    failures = parity_failures(parity)
    if failures:
        raise ExportError(f"{bundle}: graphs no longer match {checkpoint}: {'; '.join(failures[:4])}")
