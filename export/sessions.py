"""ONNX Runtime sessions for checking and measuring exported graphs (CPU provider)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort

OPT_LEVELS = {"disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL, "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
              "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED, "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}


def make_session(model: str | Path | bytes, threads: int = 2, opt_level: str = "all",
                 spinning: bool = True) -> ort.InferenceSession:
    """A CPU session with `threads` intra-op threads, sequential execution, errors-only logging."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = OPT_LEVELS[opt_level]
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    so.log_severity_level = 3
    source = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(source, sess_options=so, providers=["CPUExecutionProvider"])


def run_batched(session: ort.InferenceSession, feeds: dict[str, np.ndarray], chunk: int) -> list[np.ndarray]:
    """Run `session` over the leading axis of every feed in chunks of `chunk`, concatenating outputs."""
    total = len(next(iter(feeds.values())))
    parts = [session.run(None, {k: v[i:i + chunk] for k, v in feeds.items()}) for i in range(0, total, chunk)]
    return [np.concatenate([p[j] for p in parts]) for j in range(len(parts[0]))]
