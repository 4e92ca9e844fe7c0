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
"""
from .bundle import BundleError, Manifest, load_manifest
from .engine import Engine, EngineError, EngineOptions, Run, Stream, StageStats
from .geometry import FrameGeometry, Intrinsics, IntrinsicsError, IntrinsicsSpec, load_intrinsics, parse_intrinsics
from .results import RESULTS_SCHEMA, RESULTS_VERSION, ActionResult, FrameResult, HandResult, Prediction
from .sources import Source, SourceError, SourceInfo, open_source

__version__ = "0.1.0"
__all__ = ["ActionResult", "BundleError", "Engine", "EngineError", "EngineOptions", "FrameGeometry", "FrameResult",
           "HandResult", "Intrinsics", "IntrinsicsError", "IntrinsicsSpec", "Manifest", "Prediction", "RESULTS_SCHEMA",
           "RESULTS_VERSION", "Run", "Source", "SourceError", "SourceInfo", "Stream", "StageStats", "load_intrinsics",
           "load_manifest", "open_source", "parse_intrinsics"]
