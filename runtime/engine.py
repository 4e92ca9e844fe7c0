"""The streaming engine: a bundle's three graphs run over a stream of frames.

    engine = Engine.load("bundle/", EngineOptions(precision="int8", pose_mode="segment"))
    with engine.run("video.mp4") as run:          # or a camera index, folder, glob, URL
        for result in run:                          # FrameResult | ActionResult, as produced
            ...
    run.summary()                                   # counts, per-stage latency, throughput, RSS

Streaming semantics (stream.py; the README's "Streaming" section): every `spacing`-th
frame is sampled and encoded at once (micro-batched when asked); in segment mode the local
graph runs when k sampled frames are buffered, in sliding mode on every sampled frame over
the last k. Every local step's tokens enter a ring of the last K tokens, and the global
graph runs after every segment with `valid` marking the filled positions: oldest first,
padding at the end, exactly as an offline clip of that many frames. At the end of a
stream a partial segment is run with `valid` marking its real frames.

`Engine.open_stream` gives the same engine without threads or sources, for callers that
bring their own frames (tests, other programs): push input-size frames, get results.
Here: the engine (a loaded bundle), and `Run` (a source read in its own thread).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .agreement import precision_refusal
from .bundle import ENCODER, GLOBAL, LOCAL, BundleError, Manifest, load_manifest
from .errors import FhtpError
from .geometry import FrameGeometry, Intrinsics, IntrinsicsSpec, intrinsics_from_dict
from .graph_runners import open_graph
from .reader import FrameReader, FrameSlot
from .sessions import GRAPH_PRECISION, SessionError, SessionSettings, check_precision
from .results import RESULTS_SCHEMA, RESULTS_VERSION, Result
from .sources import Source, open_source
from .stats import Stopwatch, peak_rss_mb, process_age_s, rss_mb
from .stream import Stream

POSE_MODES = ("segment", "sliding")
DEFAULT_STALL_TIMEOUT_S = 30.0
SUMMARY_SCHEMA = "fhtp-summary"
SUMMARY_VERSION = 1


class EngineError(FhtpError, RuntimeError):
    """A setting the engine cannot honour (unknown precision, pose mode ...); one line."""


@dataclass(frozen=True)
class EngineOptions:
    """How the engine runs a bundle.

    engine: "ort" (ONNX Runtime, the default) or "openvino" (the optional extra).
    precision: "fp32", "int8" (the bundle must hold INT8 graphs) or, on OpenVINO, "bf16"
    (its inference-precision hint on the FP32 graphs). bf16 and OpenVINO's int8 run only
    where the agreement with FP32 measured at export meets its bound (runtime/agreement.py),
    unless allow_low_agreement.
    intra_op_threads: threads per graph (0 = one per core); spinning: ORT busy-wait.
    latency_hint, compile_cache, cache_dir: OpenVINO's PERFORMANCE_HINT and compiled-model
    cache (see SessionSettings).
    micro_batch: sampled frames per encoder call (1 = lowest latency).
    decode_threads: the video decoder's threads for files and streams (0 = FFmpeg's own
    choice, one per core); one leaves the other cores to inference.
    pose_mode: "segment" (local graph every k frames) or "sliding" (every frame, last k).
    smoothing_alpha / smoothing_margin: the smoothed action label (see ActionSmoother).
    verify: check file hashes when loading.
    """

    precision: str = "fp32"
    engine: str = "ort"
    intra_op_threads: int = 0
    spinning: bool = False
    latency_hint: str = "LATENCY"
    compile_cache: bool = True
    cache_dir: str | None = None
    allow_low_agreement: bool = False
    micro_batch: int = 1
    decode_threads: int = 1
    pose_mode: str = "segment"
    smoothing_alpha: float = 0.5
    smoothing_margin: float = 0.1
    verify: bool = True

    def check(self) -> "EngineOptions":
        if self.pose_mode not in POSE_MODES:
            raise EngineError(f"pose mode {self.pose_mode!r}: must be one of {', '.join(POSE_MODES)}")
        if self.micro_batch < 1:
            raise EngineError(f"micro-batch {self.micro_batch}: must be at least 1")
        if self.decode_threads < 0:
            raise EngineError(f"decode threads {self.decode_threads}: must be >= 0 (0 = FFmpeg's own choice)")
        if self.intra_op_threads < 0:
            raise EngineError(f"threads {self.intra_op_threads}: must be >= 0 (0 = one per core)")
        try:
            self.session_settings().check()
            check_precision(self.engine, self.precision)
        except SessionError as e:
            error = EngineError(str(e))
            error.exit_code = e.exit_code  # a precision the engine lacks is bad usage (2)
            raise error from None
        return self

    def session_settings(self) -> SessionSettings:
        return SessionSettings(engine=self.engine, intra_op_threads=self.intra_op_threads, spinning=self.spinning,
                               latency_hint=self.latency_hint, compile_cache=self.compile_cache,
                               cache_dir=self.cache_dir)


class Engine:
    """A loaded, verified bundle with one graph runner per graph (on ORT or OpenVINO)."""

    def __init__(self, folder: str | Path, manifest: Manifest, options: EngineOptions):
        self.folder = Path(folder)
        self.manifest = manifest
        self.options = options.check()
        self.settings = options.session_settings()
        manifest.require_precision(GRAPH_PRECISION[options.precision], self.folder)
        refusal = precision_refusal(manifest, options.engine, options.precision)
        self.agreement_note = refusal
        if refusal and not options.allow_low_agreement:
            raise EngineError(f"{self.folder}: {refusal}; pass --allow-low-agreement to run it anyway")
        # The manifest's facts, validated when it was loaded (bundle.py).
        self.k, self.K = manifest.stream.segment_length, manifest.stream.clip_length
        self.spacing = manifest.stream.spacing
        self.input_size = manifest.input.size
        self.color_order = manifest.input.color_order
        self.C, self.D = manifest.feature_width, manifest.token_width
        self.labels = manifest.labels
        self.hands = manifest.hands.hand_names
        self.typed_hands = manifest.hands.typed_hands

        def runner(spec, free):
            return open_graph(spec, self.folder, manifest, self.settings, options.precision, free)

        self.encoder = runner(ENCODER, {"N": options.micro_batch})
        self.local = runner(LOCAL, {"B": 1})
        self.global_ = runner(GLOBAL, {"B": 1})
        self._warm_up()

    @classmethod
    def load(cls, folder: str | Path, options: EngineOptions | None = None) -> "Engine":
        """Load and verify a bundle folder (BundleError with a one-line message if it is
        missing a graph of its precision, has a bad, invalid or other-version manifest, a
        manifest that differs from the graphs' embedded copies, or a file that fails its hash)."""
        options = (options or EngineOptions()).check()
        return cls(folder, load_manifest(folder, verify=options.verify, precision=GRAPH_PRECISION[options.precision]),
                   options)

    def _warm_up(self) -> None:
        """One run of each graph on zeros: catches graphs that do not fit the manifest's
        shapes now, not mid-stream, and takes ORT's first-run cost before frame one."""
        W, H = self.input_size
        try:
            b = self.options.micro_batch
            self.encoder.run({"image": np.zeros((b, H, W, 3), np.uint8)}, rows=b)
            valid = np.ones((1, self.k), bool)
            self.local.run({"feature": np.zeros((1, self.k, self.C), np.float32), "valid": valid,
                            "intrinsics": np.eye(3, dtype=np.float32)[None]})
            self.global_.run({"token": np.zeros((1, self.K, self.D), np.float32), "valid": np.ones((1, self.K), bool)})
        except Exception as e:
            raise BundleError(f"{self.folder}: graphs do not run with the manifest's shapes ({str(e).splitlines()[0][:300]})") from None

    # ------------------------------------------------------------------ facts
    @property
    def has_hand_type(self) -> bool:
        return self.local.has_output("hand_type_prob")

    def describe(self) -> dict:
        """The model part of the results header and the summary."""
        return {"bundle": str(self.folder), "precision": self.options.precision,
                "preset": self.manifest.config.get("preset"), "input": {"width": self.input_size[0],
                "height": self.input_size[1], "color_order": self.color_order},
                "text_table": self.manifest.text_table.get("source") if self.manifest.text_table else None,
                "engine": self.engine_facts(), "micro_batch": self.options.micro_batch,
                "pose_mode": self.options.pose_mode}

    @property
    def precision_used(self) -> str:
        """The precision the graphs actually ran at (bf16 asked on a CPU without bf16: fp32)."""
        used = {g.facts()["precision_used"] for g in (self.encoder, self.local, self.global_)}
        return used.pop() if len(used) == 1 else "mixed: " + ", ".join(sorted(used))

    def engine_facts(self) -> dict:
        """The engine, its settings, the precision asked and used, and per graph what the engine
        reported (OpenVINO: inference precision, compile cache hit, compile time)."""
        return {**self.settings.to_dict(), "precision": self.options.precision, "precision_used": self.precision_used,
                "agreement_below_bound": self.agreement_note,
                "graphs": {g.spec.name: g.facts() for g in (self.encoder, self.local, self.global_)}}

    def default_intrinsics(self) -> Intrinsics:
        return intrinsics_from_dict(self.manifest.default_intrinsics, f"{self.folder}/manifest.json default_intrinsics")

    # ------------------------------------------------------------------ entry points
    def open_stream(self, intrinsics_input: np.ndarray, geometry: FrameGeometry | None = None) -> "Stream":
        """A thread-free stream: push input-size frames, get results. intrinsics_input
        (3, 3) at the input size; geometry maps 2D joints back to source pixels (None:
        source = input)."""
        return Stream(self, intrinsics_input, geometry)

    def run(self, source: str | int | Source, *, intrinsics: IntrinsicsSpec | Intrinsics | None = None,
            realtime: bool = False, fps: float | None = None, queue_size: int = 4, display_width: int | None = None,
            max_frames: int | None = None, log: Callable[[str], None] | None = None,
            stall_timeout_s: float | None = DEFAULT_STALL_TIMEOUT_S) -> "Run":
        """Stream a source (what `open_source` accepts, or an open Source) through the
        engine with decoding in its own thread. realtime: treat a file as a live source
        paced at its frame rate (or at fps) that drops frames when inference falls behind.
        fps: the rate of an image sequence or of a live source, or the pace of a realtime
        file; a video file's timestamps keep its own rate (fps without realtime: EngineError). display_width: keep a copy of every sampled frame at most this wide
        for drawing (`Run.display(frame_index)`). stall_timeout_s: a live source that
        delivers no frame for this long has stalled (status "stalled"; None: wait forever).
        Iterate the returned Run, once, for results."""
        return Run(self, source, intrinsics=intrinsics, realtime=realtime, fps=fps, queue_size=queue_size,
                   display_width=display_width, max_frames=max_frames, log=log, stall_timeout_s=stall_timeout_s)


def resolve_intrinsics(engine: Engine, given: IntrinsicsSpec | Intrinsics | None, width: int,
                       height: int) -> tuple[Intrinsics, str]:
    """The camera at the source resolution and where it came from ("given", or the
    bundle default scaled to the source)."""
    if isinstance(given, IntrinsicsSpec):
        return given.at(width, height), "given"
    if isinstance(given, Intrinsics):
        return given.scaled_to(width, height), "given"
    default = engine.default_intrinsics()
    return default.scaled_to(width, height), (f"bundle default at {default.width}x{default.height}, "
                                              f"scaled to the source's {width}x{height}")


class Run:
    """One source streamed through an engine; iterate for results, once. Decoding runs in
    its own thread (FrameReader); the results are produced in the iterating thread.
    `stop()` ends it early (from a signal handler or another thread) and still processes
    the frames already sampled, the last partial segment included."""

    def __init__(self, engine: Engine, source: str | int | Source, *, intrinsics=None, realtime=False, fps=None,
                 queue_size=4, display_width=None, max_frames=None, log=None,
                 stall_timeout_s: float | None = DEFAULT_STALL_TIMEOUT_S):
        self.engine = engine
        self.log = log or (lambda message: None)
        opened = not isinstance(source, Source)
        self.source = (open_source(source, fps=fps, warn=self.log, stall_timeout_s=stall_timeout_s,
                                   decode_threads=engine.options.decode_threads) if opened else source)
        info = self.source.info
        self.realtime = realtime
        try:
            self.reader = FrameReader(self.source, spacing=engine.spacing, input_size=engine.input_size,
                                      color_order=engine.color_order, realtime=realtime, fps=fps,
                                      queue_size=queue_size, consumer_slots=1, display_width=display_width,
                                      max_frames=max_frames, stall_timeout_s=stall_timeout_s)
        except ValueError as e:  # fps given for a video file, or not a positive number
            if opened:
                self.source.close()
            raise EngineError(str(e)) from None
        self.intrinsics_source, self.intrinsics_origin = resolve_intrinsics(engine, intrinsics, info.width, info.height)
        if self.intrinsics_origin != "given":
            self.log(f"intrinsics: {self.intrinsics_origin} (pass --intrinsics for your camera)")
        # The local graph decodes pose with fx, cx and cy (square pixels): the header reports,
        # and the graph gets, exactly that camera.
        self.intrinsics_input = self.reader.geometry.intrinsics_to_input(self.intrinsics_source).square_pixels()
        self.intrinsics_source = self.intrinsics_source.square_pixels()
        self.stream = engine.open_stream(self.intrinsics_input.matrix(), self.reader.geometry)
        self.stream.stats.decode = self.reader.decode_stats
        # Sampled frames kept for drawing until their results arrive: a segment's worth
        # plus what is in flight, preallocated.
        self._display_keep = engine.k + engine.options.micro_batch + 1
        self._display: list[np.ndarray] | None = None
        if self.reader.display_size is not None:
            w, h = self.reader.display_size
            self._display = [np.zeros((h, w, 3), np.uint8) for _ in range(self._display_keep)]
        self._display_index = [-1] * self._display_keep
        self._pushed = 0
        self.status = "not started"
        self.stopped_as: str | None = None  # the status `stop` asked for
        self.problem: str | None = None
        self.watch: Stopwatch | None = None
        self.rss_start_mb = rss_mb()
        self.first_result_s: float | None = None  # from Run creation (source open) to the first result
        self.process_age_at_first_result_s: float | None = None  # from process start (cold start)
        self._created = time.perf_counter()

    def header(self) -> dict:
        """The first line of results.jsonl."""
        e, info = self.engine, self.source.info
        return {"type": "header", "schema": RESULTS_SCHEMA, "version": RESULTS_VERSION, "model": e.describe(),
                "source": {"name": info.name, "kind": info.kind, "live": self.reader.live, "width": info.width,
                           "height": info.height, "fps": self.reader.fps, "frame_count": info.frame_count},
                "stream": {"spacing": e.spacing, "segment_length": e.k, "clip_length": e.K,
                           "pose_mode": e.options.pose_mode},
                "geometry": {"crop": list(self.reader.geometry.crop), "input_size": list(e.input_size)},
                "intrinsics": {"source": self.intrinsics_source.to_dict(), "input": self.intrinsics_input.to_dict(),
                               "origin": self.intrinsics_origin},
                "joint_names": list(e.manifest.hands.joint_names), "hands": list(e.hands), "typed_hands": list(e.typed_hands),
                "labels": e.labels.to_dict()}

    def display(self, frame_index: int) -> np.ndarray | None:
        """The drawing copy (BGR) of a sampled frame whose results were just produced."""
        if self._display is None or frame_index not in self._display_index:
            return None
        return self._display[self._display_index.index(frame_index)]

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.reader.stop(join_timeout_s=0.5 if self.reader.stalled else 5.0)
        if not self.reader.alive:  # a decode thread stuck in a stalled read keeps its capture until exit
            self.source.close()

    def stop(self, status: str = "interrupted") -> None:
        """End the run early; safe from a signal handler or another thread. Reading stops at
        once; the frames already sampled are still processed (the last partial segment with
        `valid` marking its frames, one more action update) and the iteration ends with
        `status`."""
        self.stopped_as = status
        self.reader.stop(join_timeout_s=None)

    def __iter__(self) -> Iterator[Result]:
        if self.status != "not started":
            raise EngineError(f"this run of {self.source.info.name} has already been iterated (status {self.status}); "
                              f"start another with engine.run(source)")
        self.watch = Stopwatch()
        self.status = "running"
        return self._results()

    def _results(self) -> Iterator[Result]:
        reader = self.reader.start()
        stream = self.stream
        try:
            for slot in reader:
                results = self._push(slot)
                yield from self._emit(results)
            yield from self._emit(stream.finish())
            self.problem = reader.problem
            self.status = self.stopped_as or ("stalled" if reader.stalled else
                                              "truncated" if self.problem else "complete")
        except GeneratorExit:
            self.status = "stopped"
            raise
        except KeyboardInterrupt:
            self.status = "interrupted"
            raise
        finally:
            if self.status == "running":
                self.status = "error"
            self.reader.stop()

    def _push(self, slot: FrameSlot) -> list[Result]:
        if self._display is not None:  # round robin: a frame's copy outlives its wait for results
            i = self._pushed % self._display_keep
            np.copyto(self._display[i], slot.display)
            self._display_index[i] = slot.frame_index
        self._pushed += 1
        try:
            return self.stream.push(slot.image, slot.frame_index, slot.timestamp_s, slot.t_in, slot.geometry)
        finally:
            self.reader.release(slot)

    def _emit(self, results: list[Result]) -> Iterator[Result]:
        if results and self.first_result_s is None:
            self.first_result_s = time.perf_counter() - self._created
            self.process_age_at_first_result_s = process_age_s()
        yield from results

    def summary(self) -> dict:
        """Counts, per-stage latency percentiles, throughput, CPU and memory of this run."""
        r, s = self.reader, self.stream
        wall = self.watch.wall_s() if self.watch else 0.0
        return {"schema": SUMMARY_SCHEMA, "version": SUMMARY_VERSION, "status": self.status, "problem": self.problem,
                "model": self.engine.describe(),
                "source": {"name": self.source.info.name, "kind": self.source.info.kind, "live": r.live,
                           "realtime": self.realtime, "fps": r.fps,
                           "pace_fps": r.pace_fps if self.realtime else None, "width": self.source.info.width,
                           "height": self.source.info.height},
                "frames": {"read": r.frames_read, "sampled": r.frames_sampled, "dropped": r.frames_dropped,
                           "processed": s.frames_processed, "pose_results": s.pose_results,
                           "action_updates": s.action_updates},
                "latency_ms": s.stats.to_dict(),
                "throughput": {"wall_s": round(wall, 3),
                               "sampled_fps": round(s.frames_processed / wall, 3) if wall > 0 else 0.0,
                               # of one core (200 = two cores busy), and of all the machine's cores
                               "cpu_percent": round(self.watch.cpu_percent(), 1) if self.watch else 0.0,
                               "cpu_percent_of_machine": round(self.watch.cpu_percent() / (os.cpu_count() or 1), 1)
                               if self.watch else 0.0,
                               "first_result_s": None if self.first_result_s is None else round(self.first_result_s, 4),
                               "process_start_to_first_result_s": None if self.process_age_at_first_result_s is None
                               else round(self.process_age_at_first_result_s, 3)},
                "memory": {"peak_rss_mb": round(peak_rss_mb(), 1), "rss_start_mb": round(self.rss_start_mb, 1),
                           "rss_end_mb": round(rss_mb(), 1)},
                "settings": {"spacing": self.engine.spacing, "queue_size": r.queue_size,
                             "micro_batch": self.engine.options.micro_batch,
                             # asked, and what the video decoder reports it runs (None: not a video decoder)
                             "decode_threads": self.engine.options.decode_threads,
                             "decoder_threads": self.source.decoder_threads,
                             "pose_mode": self.engine.options.pose_mode, "precision": self.engine.options.precision,
                             "precision_used": self.engine.precision_used, **self.engine.settings.to_dict()}}
