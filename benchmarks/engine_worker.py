"""One engine run in a fresh process, for `fhtp.benchmarks.endtoend`:

    python -m fhtp.benchmarks.engine_worker '{"bundle": ..., "source": ..., "out": ...}'

Imports the runtime alone (no torch: peak RSS and cold start are what a device sees),
streams the source through `fhtp.runtime.Engine`, and writes a JSON file with the
engine's own summary, the wall-clock times of the milestones (imports done, bundle
loaded, first result, first action), the per-result latencies, and the process's CPU
time and peak RSS. Times are `time.time()` so the parent can subtract its own spawn time.
"""
from __future__ import annotations

import json
import os
import resource
import sys
import time


def main(argv: list[str]) -> int:
    args = json.loads(argv[0])
    t_main = time.time()
    from fhtp.runtime import ActionResult, Engine, EngineOptions, FrameResult
    from fhtp.runtime.stats import peak_rss_mb

    t_imported = time.time()
    options = EngineOptions(precision=args["precision"], intra_op_threads=args["threads"],
                            micro_batch=args["micro_batch"], pose_mode=args["pose_mode"],
                            decode_threads=args.get("decode_threads", EngineOptions.decode_threads),
                            engine=args.get("engine", "ort"), cache_dir=args.get("cache_dir"),
                            allow_low_agreement=bool(args.get("allow_low_agreement")))
    engine = Engine.load(args["bundle"], options)
    t_loaded = time.time()
    pose_ms: list[float] = []
    action_ms: list[float] = []
    t_first_result = t_first_action = None
    with engine.run(args["source"], realtime=args["realtime"], fps=args.get("fps"),
                    max_frames=args.get("max_frames")) as run:
        for result in run:
            now = time.time()
            if t_first_result is None:
                t_first_result = now
            if isinstance(result, FrameResult):
                pose_ms.append(result.latency_ms)
            elif isinstance(result, ActionResult):
                action_ms.append(result.latency_ms)
                if t_first_action is None:
                    t_first_action = now
        summary = run.summary()
    t_end = time.time()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    report = {
        "summary": summary,
        "times": {"main": t_main, "imported": t_imported, "loaded": t_loaded, "first_result": t_first_result,
                  "first_action": t_first_action, "end": t_end},
        "frame_to_pose_ms": pose_ms,
        "frame_to_action_ms": action_ms,
        "process": {"cpu_user_s": usage.ru_utime, "cpu_system_s": usage.ru_stime,
                    "peak_rss_mb": peak_rss_mb(), "torch_imported": "torch" in sys.modules,
                    "pid": os.getpid()},
    }
    with open(args["out"], "w", encoding="utf-8") as f:
        json.dump(report, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
