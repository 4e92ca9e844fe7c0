"""The bundle on OpenVINO: how its bf16 and INT8 runs agree with the FP32 ONNX Runtime chain.

The same graphs, the same generated held-out clips and the same figures as the INT8
agreement (quantize.agreement: action argmax after every segment, hand-type and object
argmax per real frame, joints shift in mm), each graph compiled the way the engine compiles
it (fhtp.runtime.sessions, batch 1), recorded in manifest.engines["openvino"] with the bound
the runtime enforces (fhtp.runtime.agreement). Without OpenVINO the section says why it is
missing, and the runtime then refuses OpenVINO's bf16 and INT8 on this bundle unless told.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from fhtp.runtime.agreement import agreement_bounds, agreement_misses
from fhtp.runtime.bundle import GRAPHS, Manifest, graph_file
from fhtp.runtime.errors import first_line
from fhtp.runtime.sessions import (GRAPH_PRECISION, OpenVinoSession, SessionSettings, openvino_missing,
                                   openvino_version, used_precision)

from .parity import GraphChain
from .quantize import Reference, agreement, chain_outputs

OPENVINO_PRECISIONS = ("bf16", "int8")


def openvino_settings() -> SessionSettings:
    """The engine's OpenVINO defaults, without the compile cache (export compiles each graph once)."""
    return SessionSettings(engine="openvino", compile_cache=False)


def openvino_agreement(folder: Path, manifest: Manifest, reference: Reference | None,
                       log: Callable[[str], None] = print) -> dict:
    """manifest.engines["openvino"] for the bundle in `folder`: per precision its figures,
    bounds, misses and whether it passed (or the error that stopped its measurement)."""
    missing = openvino_missing()
    if missing:
        log(f"  openvino         not measured: {missing} (pip install 'fhtp[openvino]' and re-export to offer it)")
        return {"skipped": f"{missing} where the bundle was exported"}
    if reference is None:
        return {"skipped": "no validation reference (agreement is measured only with generated clips)"}
    settings = openvino_settings()
    section = {"version": openvino_version(), "settings": settings.to_dict(), "agreement": {},
               "reference": "ONNX Runtime FP32 chain", "validation": {"source": reference.clips.source,
                                                                     "clips": len(reference.clips)}}
    for precision in OPENVINO_PRECISIONS:
        if GRAPH_PRECISION[precision] not in manifest.precisions:
            continue
        t = time.perf_counter()
        section["agreement"][precision] = record = measure(folder, manifest, precision, reference, settings)
        if "error" in record:
            log(f"  openvino {precision:<7} not measured: {record['error']}")
            continue
        verdict = "within bounds" if record["passed"] else "BELOW BOUND: " + "; ".join(record["misses"])
        ran = "" if record["precision_used"] == precision else f" (ran as {record['precision_used']})"
        log(f"  openvino {precision:<7} {summary(record)}{ran}: {verdict} ({time.perf_counter() - t:.1f} s)")
    return section


def measure(folder: Path, manifest: Manifest, precision: str, reference: Reference,
            settings: SessionSettings | None = None) -> dict:
    """One precision on OpenVINO against the FP32 reference: figures, bounds, misses, passed."""
    settings = settings or openvino_settings()
    files = {g.name: folder / graph_file(g.name, GRAPH_PRECISION[precision]) for g in GRAPHS}
    try:
        sessions = {name: OpenVinoSession(path, settings, precision) for name, path in files.items()}
    except Exception as e:  # a graph OpenVINO cannot read or compile: recorded, the export goes on
        return {"error": f"OpenVINO cannot compile it ({first_line(e)[:200]})"}
    chain = GraphChain(sessions["encoder"], sessions["local"], sessions["global"], manifest.stream.segment_length,
                       manifest.has_hand_type)
    figures = agreement(chain_outputs(chain, reference.clips), reference.outputs, reference.clips)
    used = {used_precision(precision, s.facts["inference_precision"]) for s in sessions.values()}
    bounds = agreement_bounds(manifest, "openvino", precision, figures) or {}
    misses = agreement_misses(figures, bounds)
    return {**figures, "precision_used": used.pop() if len(used) == 1 else "mixed", "bounds": bounds,
            "misses": misses, "passed": not misses}


def summary(figures: dict) -> str:
    parts = [f"action {figures['action_agreement']:.1%}"]
    if "hand_type_agreement" in figures:
        parts.append(f"hand type {figures['hand_type_agreement']:.1%}")
    parts.append(f"object {figures['object_agreement']:.1%}")
    parts.append(f"joints {figures['joints_mean_diff_mm']:.2f} mm mean shift")
    return ", ".join(parts) + " vs ORT FP32"
