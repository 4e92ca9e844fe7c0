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
from .exporter import check_graph, graph_metadata, parity_summary, run_parity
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
    log(f"fhtp-export --verify {bundle}: manifest and {len(manifest.files)} file hashes match")
    expected = manifest.to_dict()
    expected.pop("files")
    for precision in manifest.precisions:
        for spec in GRAPHS:
            path = bundle / graph_file(spec.name, precision)
            if graph_metadata(path) != expected:
                raise ExportError(f"{path}: the manifest facts inside the graph differ from {bundle / 'manifest.json'}")
            check_graph(onnx.load_model(str(path)), path, manifest)
    log(f"  graphs ({', '.join(manifest.precisions)}): contract, onnx.checker and embedded manifest agree")
    if checkpoint is not None:
        _verify_against_checkpoint(bundle, manifest, Path(checkpoint), log)
    return manifest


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
