"""fhtp.runtime: the torch-free part of fhtp that ships to a device (numpy, onnxruntime,
opencv, click). It loads a bundle (three ONNX graphs + manifest) and streams frames
through it.

    from fhtp.runtime import Engine, EngineOptions
    engine = Engine.load("bundle/", EngineOptions(precision="int8"))
    with engine.run("clip.mp4") as run:            # camera index, folder, glob or URL too
        for result in run:                          # FrameResult (per sampled frame) or
            print(result.to_json())                 # ActionResult (after every segment)
    print(run.summary())

`Engine.open_stream(intrinsics)` is the same engine without threads: push frames at the
input size, get the results they complete. The CLI is `fhtp-run` (fhtp.runtime.cli).

The names below are imported on first use, so that importing the package itself is
instant: `fhtp-run` (fhtp.runtime.launch) can then answer a Ctrl-C that lands while numpy,
OpenCV and ONNX Runtime load with one line instead of a traceback.
"""
from __future__ import annotations

import importlib

_HOMES = {
    ".bundle": ("BundleError", "Manifest", "load_manifest"),
    ".engine": ("Engine", "EngineError", "EngineOptions", "Run"),
    ".stream": ("FrameMeta", "StageStats", "Stream"),
    ".geometry": ("FrameGeometry", "Intrinsics", "IntrinsicsError", "IntrinsicsSpec", "load_intrinsics",
                  "parse_intrinsics"),
    ".results": ("RESULTS_SCHEMA", "RESULTS_VERSION", "ActionResult", "FrameResult", "HandResult", "Prediction"),
    ".sources": ("Source", "SourceError", "SourceInfo", "open_source"),
}
_MODULE_OF = {name: module for module, names in _HOMES.items() for name in names}

__version__ = "0.1.0"
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
