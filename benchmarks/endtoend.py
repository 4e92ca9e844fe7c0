"""End to end: the runtime engine on a clip file, each run in a fresh process.

A run reports sampled frames per second, the share of wall time in each stage, frame-in
-> pose-out and frame-in -> action-out latency, CPU utilisation, peak RSS, and the cold
start (process spawn -> first result, split into interpreter + imports, bundle load, and
streaming up to the first result). A file run drops nothing and measures throughput; a
live run (`realtime`, the file paced at its frame rate like a camera) measures dropped
frames, latency and CPU load at that rate.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fhtp.runtime.errors import FhtpError

from .machine import usable_cores
from .timing import Latency


class EngineRunError(FhtpError, RuntimeError):
    """The engine subprocess failed; the message carries its last stderr line."""


def render_clip(path: Path, width: int, height: int, fps: float, seconds: float, seed: int = 0) -> Path:
    """Write an MP4 (mp4v) clip of moving shapes over a textured background, so the
    decoder does real work. The content is irrelevant to timing; the size and rate are not."""
    import cv2

    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (height, width, 3), dtype=np.uint8), (0, 0), 3)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise EngineRunError(f"{path}: OpenCV cannot write an mp4v video here")
    n = max(1, int(round(fps * seconds)))
    try:
        for i in range(n):
            frame = np.roll(texture, i * 3, axis=1)
            for j in range(3):
                cx = int(width * (0.3 + 0.2 * j + 0.1 * np.sin(i / (9.0 + j))))
                cy = int(height * (0.5 + 0.25 * np.cos(i / (13.0 + 2 * j))))
                cv2.ellipse(frame, (cx, cy), (width // 10, height // 7), (i * 4 + 60 * j) % 180, 0, 360,
                            (60 + 60 * j, 140, 200 - 50 * j), -1)
            writer.write(frame)
    finally:
        writer.release()
    return path


@dataclass
class EngineRun:
    """One engine run; the fields the report uses, plus the engine's own summary."""

    precision: str
    pose_mode: str
    live: bool
    fps: float | None
    threads: int
    micro_batch: int
    frames: dict  # read, sampled, dropped, processed, pose_results, action_updates
    wall_s: float
    sampled_fps: float
    cpu_percent: float  # of one core, while streaming
    cores: int
    stage_shares: dict  # stage -> fraction of streaming wall time
    frame_to_pose: Latency | None
    frame_to_action: Latency | None
    peak_rss_mb: float
    cold_start: dict  # seconds from spawn: imports, load, first result, first action
    torch_imported: bool
    summary: dict
    engine: str = "ort"
    compile_cache: str | None = None  # OpenVINO: "empty" (first compile) or "warm" (cached blobs)

    @property
    def update_ms(self) -> float | None:
        """Wall time per action update (the whole pipeline, decode included)."""
        updates = self.frames.get("action_updates") or 0
        return 1e3 * self.wall_s / updates if updates else None

    def to_dict(self) -> dict:
        return {
            "engine": self.engine, "compile_cache": self.compile_cache,
            "precision": self.precision, "pose_mode": self.pose_mode, "live": self.live, "fps": self.fps,
            "threads": self.threads, "micro_batch": self.micro_batch, "frames": self.frames,
            "wall_s": round(self.wall_s, 3), "sampled_fps": round(self.sampled_fps, 2),
            "update_ms": None if self.update_ms is None else round(self.update_ms, 3),
            "cpu_percent_of_one_core": round(self.cpu_percent, 1),
            "cpu_load_of_machine": round(self.cpu_percent / 100.0 / self.cores, 3),
            "stage_shares": {k: round(v, 4) for k, v in self.stage_shares.items()},
            "frame_to_pose": None if self.frame_to_pose is None else self.frame_to_pose.to_dict(),
            "frame_to_action": None if self.frame_to_action is None else self.frame_to_action.to_dict(),
            "peak_rss_mb": round(self.peak_rss_mb, 1),
            "rss_after_load_mb": self.summary.get("memory", {}).get("rss_start_mb"),
            "cold_start_s": self.cold_start,
            "torch_imported": self.torch_imported,
        }


def pipeline_bounds(encoder_ms: float, local_ms: float, global_ms: float, k: int, micro_batch: int = 1,
                    decode_ms: float | None = None) -> dict[str, float]:
    """The sampled-frame rates the pipeline cannot exceed, by what bounds it: inference (the
    encoder per frame, the transformers once per k frames; per-graph medians, encoder_ms per
    call of micro_batch frames) and decoding (decode_ms: the reader's time per sampled frame)."""
    bounds = {"inference": 1e3 / (encoder_ms / micro_batch + (local_ms + global_ms) / k)}
    if decode_ms:
        bounds["decode"] = 1e3 / decode_ms
    return bounds


def stage_shares(latency_ms: dict, wall_s: float) -> dict[str, float]:
    """Fraction of the streaming wall time spent in each graph (inference thread), the
    remainder of that thread ("other": waiting for frames, result building), and the
    reader thread's decode time (runs in parallel, so it is not part of the sum)."""
    if wall_s <= 0:
        return {}

    def total_s(stage: str) -> float:
        s = latency_ms.get(stage) or {}
        return s.get("count", 0) * s.get("mean_ms", 0.0) / 1e3

    shares = {stage: total_s(stage) / wall_s for stage in ("encoder", "local", "global")}
    shares["other"] = max(0.0, 1.0 - sum(shares.values()))
    shares["decode_thread"] = total_s("decode") / wall_s
    return shares


def run_engine(bundle: Path, source: Path, *, precision: str, threads: int, micro_batch: int = 1,
               pose_mode: str = "segment", live: bool = False, fps: float | None = None,
               max_frames: int | None = None, timeout_s: float = 600.0, engine: str = "ort",
               cache_dir: Path | None = None, allow_low_agreement: bool = False,
               decode_threads: int | None = None) -> EngineRun:
    """Run the engine on `source` in a fresh interpreter and collect its figures. engine,
    cache_dir (OpenVINO's compile cache; its state before the run is recorded),
    allow_low_agreement, decode_threads (None: the engine's default): as EngineOptions."""
    cache_state = None
    if engine == "openvino":
        cache_state = "warm" if cache_dir is not None and any(Path(cache_dir).rglob("*.blob")) else "empty"
    with tempfile.TemporaryDirectory(prefix="fhtp-bench-run-") as tmp:
        out = Path(tmp) / "run.json"
        # A video file is paced at its own frame rate (the engine refuses another one for it).
        args = {"bundle": str(bundle), "source": str(source), "precision": precision, "threads": threads,
                "micro_batch": micro_batch, "pose_mode": pose_mode, "realtime": live,
                "fps": None if Path(source).is_file() else fps,
                "max_frames": max_frames, "out": str(out), "engine": engine,
                "cache_dir": None if cache_dir is None else str(cache_dir), "allow_low_agreement": allow_low_agreement}
        if decode_threads is not None:
            args["decode_threads"] = decode_threads
        env = {**os.environ, "PYTHONWARNINGS": "ignore"}
        t_spawn = time.time()
        proc = subprocess.run([sys.executable, "-m", "fhtp.benchmarks.engine_worker", json.dumps(args)],
                              capture_output=True, text=True, env=env, timeout=timeout_s)
        if proc.returncode != 0 or not out.is_file():
            lines = (proc.stderr or proc.stdout or "no output").strip().splitlines()
            raise EngineRunError(f"engine run on {source} ({engine} {precision}) failed: "
                                 f"{lines[-1] if lines else 'no output'}")
        report = json.loads(out.read_text(encoding="utf-8"))
    run = _engine_run(report, t_spawn, precision, pose_mode, live, fps, threads, micro_batch)
    run.engine, run.compile_cache = engine, cache_state
    if live:
        run.fps = report["summary"]["source"].get("fps") or fps
    return run


def _engine_run(report: dict, t_spawn: float, precision: str, pose_mode: str, live: bool, fps: float | None,
                threads: int, micro_batch: int) -> EngineRun:
    s, times = report["summary"], report["times"]
    throughput = s["throughput"]

    def since_spawn(key: str) -> float | None:
        return None if times.get(key) is None else round(times[key] - t_spawn, 4)

    cold = {"interpreter_and_imports": since_spawn("imported"), "bundle_loaded": since_spawn("loaded"),
            "first_result": since_spawn("first_result"), "first_action": since_spawn("first_action")}

    def latency(key: str) -> Latency | None:
        return Latency.from_samples(report[key]) if report[key] else None

    return EngineRun(
        precision=precision, pose_mode=pose_mode, live=live, fps=fps, threads=threads, micro_batch=micro_batch,
        frames=s["frames"], wall_s=float(throughput["wall_s"]), sampled_fps=float(throughput["sampled_fps"]),
        cpu_percent=float(throughput["cpu_percent"]), cores=usable_cores(),
        stage_shares=stage_shares(s["latency_ms"], float(throughput["wall_s"])),
        frame_to_pose=latency("frame_to_pose_ms"), frame_to_action=latency("frame_to_action_ms"),
        peak_rss_mb=float(report["process"]["peak_rss_mb"]), cold_start=cold,
        torch_imported=bool(report["process"]["torch_imported"]), summary=s)
