"""fhtp-run: stream a video, camera, image folder or network stream through a bundle.

Exit codes: 0 done; 1 bad input or a failure (one line on stderr); 2 bad usage;
3 the source ended early (truncated video, unreadable image) or stalled (a live source
sent nothing for --stall-timeout seconds) after its results were written; 130
interrupted (Ctrl-C, SIGTERM), with the results so far and the summary written.
Where the outputs go, and when an earlier run's are replaced: outputs.py.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import click

from .bundle import MANIFEST_NAME
from .draw import draw_results
from .engine import DEFAULT_STALL_TIMEOUT_S, POSE_MODES, Engine, EngineOptions
from .sessions import ALL_PRECISIONS, ENGINES
from .errors import EXIT_INTERRUPTED, FhtpCommand, FhtpError
from .geometry import IntrinsicsError, load_intrinsics, parse_intrinsics
from .interrupts import StopOnSignals
from .outputs import OutputPlan
from .reader import fps_applies
from .results import ActionResult
from .sinks import VIDEO_SUFFIXES, JsonlSink, OutputError, VideoSink, WindowSink, display_available, write_summary
from .sources import SourceError, open_source, quiet_opencv

DEMO_DIR = Path(__file__).with_name("demo")
DEMO_BUNDLE = DEMO_DIR / "bundle"
DEMO_SAMPLE = DEMO_DIR / "sample.mp4"
EXIT_SOURCE_ENDED_EARLY = 3


class FiniteFloatRange(click.FloatRange):
    """A FloatRange that also refuses nan and inf (which compare as in range)."""

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


def _intrinsics(value: str | None):
    if value is None:
        return None
    if "," in value and not Path(value).exists():
        return parse_intrinsics(value)
    return load_intrinsics(value)


@click.command("fhtp-run", cls=FhtpCommand, interrupted="interrupted before the first frame; nothing written",
               epilog="Exit codes: 0 done; 1 error (one line on stderr); 2 bad usage; 3 the source ended early "
                      "(truncated), results kept; 130 interrupted, results and summary kept.")
@click.argument("source", required=False)
@click.option("-m", "--model", "model", type=click.Path(file_okay=False, path_type=Path),
              help="Bundle folder from fhtp-export. Default: the demo model shipped with fhtp.")
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path), default=Path("fhtp-out"), show_default=True,
              help="A new or empty folder for results.jsonl and summary.json (see --overwrite).")
@click.option("--video", "video_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Write an annotated video of the sampled frames (.mp4 or .avi).")
@click.option("--show", is_flag=True, help="Show the annotated frames in a window (needs a display).")
@click.option("--engine", type=click.Choice(ENGINES), default="ort", show_default=True,
              help="Inference engine: ONNX Runtime, or OpenVINO (pip install 'fhtp[openvino]').")
@click.option("--precision", type=click.Choice(ALL_PRECISIONS), default="fp32", show_default=True,
              help="int8: the bundle's INT8 graphs; bf16: OpenVINO's bf16 inference on the FP32 graphs.")
@click.option("--allow-low-agreement", is_flag=True,
              help="Run a precision whose agreement with FP32, measured at export, is below its bound (or unmeasured).")
@click.option("--cache-dir", type=click.Path(file_okay=False, path_type=Path),
              help="OpenVINO's compiled-model cache (default: $FHTP_CACHE_DIR or ~/.cache/fhtp/openvino).")
@click.option("--compile-cache/--no-compile-cache", default=True, show_default=True,
              help="Keep OpenVINO's compiled models between runs (the second start skips compiling).")
@click.option("--threads", type=click.IntRange(min=0), default=0, show_default=True,
              help="Intra-op threads per graph; 0 = one per CPU core.")
@click.option("--spinning/--no-spinning", default=False, show_default=True,
              help="Let ORT's idle threads busy-wait (faster hand-offs, burns CPU).")
@click.option("--micro-batch", type=click.IntRange(min=1), default=1, show_default=True,
              help="Sampled frames per encoder call.")
@click.option("--decode-threads", type=click.IntRange(min=0), default=1, show_default=True,
              help="Video decoder threads (0 = FFmpeg's own choice, one per core; one leaves the cores to inference).")
@click.option("--pose-mode", type=click.Choice(POSE_MODES), default="segment", show_default=True,
              help="segment: local graph every k sampled frames; sliding: every frame over the last k (lower pose latency, more compute).")
@click.option("--intrinsics", "intrinsics", metavar="FX,FY,CX,CY[,W,H]|FILE",
              help="Camera intrinsics in source pixels (W,H: the resolution they belong to), or a JSON/text file. "
                   "Default: the bundle's, scaled to the source.")
@click.option("--realtime", is_flag=True, help="Treat a file as a live source: paced at its frame rate, dropping frames when behind.")
@click.option("--fps", type=FiniteFloatRange(min=0.1, max=1000),
              help="Frame rate of an image sequence (default 30) or of a camera or stream, or the pace of --realtime; "
                   "a video file's timestamps keep its own rate.")
@click.option("--stall-timeout", "stall_timeout", type=FiniteFloatRange(min=0.1, max=3600),
              default=DEFAULT_STALL_TIMEOUT_S, show_default=True,
              help="Seconds without a frame after which a camera or stream counts as stalled (exit 3).")
@click.option("--overwrite", is_flag=True,
              help="Replace an earlier run's results in OUT (and an existing --video) when this run ends.")
@click.option("--queue-size", type=click.IntRange(min=1, max=256), default=4, show_default=True,
              help="Decoded frames waiting for inference.")
@click.option("--max-frames", type=click.IntRange(min=1), help="Stop after this many source frames.")
@click.option("--video-width", type=click.IntRange(min=64), default=1280, show_default=True,
              help="Largest width of the annotated video and window.")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr.")
def main(source, model, out_dir, video_path, show, engine, precision, allow_low_agreement, cache_dir, compile_cache,
         threads, spinning, micro_batch, decode_threads, pose_mode, intrinsics,
         realtime, fps, stall_timeout, overwrite, queue_size, max_frames, video_width, quiet):
    """Run FHTP on SOURCE: a video file, a camera index (0) or device (/dev/video0), an image
    folder or glob ("frames/*.png"), or a stream URL. Writes OUT/results.jsonl as results are
    produced and OUT/summary.json at the end; OUT must be new or empty, or hold an earlier run
    and --overwrite be given. Without --model (and without SOURCE) it runs the demo model on
    its sample clip."""
    quiet_opencv()
    log = (lambda m: None) if quiet else (lambda m: click.echo(f"fhtp-run: {m}", err=True))
    try:
        spec = _intrinsics(intrinsics)
        if model is None:
            model, source = _demo(source, log)
        elif source is None:
            raise click.UsageError("give a SOURCE (a video file, camera index, image folder or glob, or stream URL)")
        if video_path is not None and video_path.suffix.lower() not in VIDEO_SUFFIXES:
            raise click.BadParameter(f"{video_path}: use a .mp4 or .avi file name", param_hint="--video")
        plan = OutputPlan.check(out_dir, video_path, source, overwrite)
        cores = os.cpu_count() or 1
        if threads > cores:
            log(f"--threads {threads}: this machine has {cores} cores; using {cores}")
            threads = cores
        if show and (why := display_available()):
            log(f"--show: {why}; continuing without a window")
            show = False
        options = EngineOptions(precision=precision, engine=engine, intra_op_threads=threads, spinning=spinning,
                                allow_low_agreement=allow_low_agreement, compile_cache=compile_cache,
                                cache_dir=None if cache_dir is None else str(cache_dir),
                                micro_batch=micro_batch, pose_mode=pose_mode, decode_threads=decode_threads).check()
        plan.start(log)  # before the model loads: an output that cannot be written fails first
        try:
            opened = open_source(source, fps=fps, warn=log, stall_timeout_s=stall_timeout,
                                 decode_threads=options.decode_threads)
        except BaseException:
            plan.abandon()
            raise
        try:
            if fps is not None and not fps_applies(opened.info, realtime):
                raise click.BadParameter(f"{source} is a video file with its own frame rate "
                                         f"({opened.info.fps:g} fps), which its timestamps follow; --fps paces it "
                                         f"only with --realtime", param_hint="--fps")
            t0 = time.perf_counter()
            loaded = Engine.load(model, options)
            log(f"model: {model} ({_engine_line(loaded)}, pose mode {pose_mode}), "
                f"loaded in {time.perf_counter() - t0:.2f}s")
            if loaded.agreement_note:
                log(f"--allow-low-agreement: {loaded.agreement_note}")
            run = loaded.run(opened, intrinsics=spec, realtime=realtime, fps=fps, queue_size=queue_size,
                             display_width=video_width if (video_path is not None or show) else None,
                             max_frames=max_frames, log=log, stall_timeout_s=stall_timeout)
        except BaseException:
            opened.close()
            plan.abandon()
            raise
    except IntrinsicsError as e:  # a bad --intrinsics value is bad usage
        raise click.UsageError(str(e)) from None
    with StopOnSignals(run) as signals:  # Ctrl-C or a service stop: finish what was sampled, keep it all
        code = _stream(run, plan, show, log)
        if signals.received and code == 0:  # it landed as the run ended: the run is whole, the exit says so
            click.echo(f"fhtp-run: interrupted ({signals.received}) as the run ended; {plan.out_dir} is complete",
                       err=True)
            code = EXIT_INTERRUPTED
        sys.exit(code)


def _engine_line(engine: Engine) -> str:
    """'ort fp32, 2 threads' / 'openvino bf16 (ran as fp32: no bf16 on this CPU), 2 threads, compile cache hit'."""
    facts = engine.engine_facts()
    text = f"{facts['engine']} {facts['precision']}"
    if facts["precision_used"] != facts["precision"]:
        text += f" (ran as {facts['precision_used']}: this CPU has no {facts['precision']})"
    text += f", {facts['intra_op_threads']} threads"
    graphs = facts["graphs"].values()
    if facts["engine"] == "openvino":
        hits = sum(bool(g.get("loaded_from_cache")) for g in graphs)
        text += f", {hits}/3 graphs from the compile cache" if facts.get("cache_dir") else ", no compile cache"
        notes = {g["cache_note"] for g in graphs if g.get("cache_note")}
        if notes:
            text += f" ({'; '.join(sorted(notes))})"
    return text


def _demo(source: str | None, log) -> tuple[Path, str]:
    if not (DEMO_BUNDLE / MANIFEST_NAME).is_file():
        raise FhtpError(f"no demo model is installed ({DEMO_BUNDLE / MANIFEST_NAME} is missing); "
                       f"pass --model BUNDLE (see fhtp-export)")
    if source is None:
        if not DEMO_SAMPLE.is_file():
            raise FhtpError(f"the demo sample clip {DEMO_SAMPLE} is missing; give a SOURCE")
        source = str(DEMO_SAMPLE)
    log("demo model: a tiny FHTP trained on generated (synthetic) hands, not real footage; "
        "pass --model BUNDLE for a real one")
    return DEMO_BUNDLE, source


def _stream(run, plan: OutputPlan, show: bool, log) -> int:
    """Consume the run into the sinks. Whatever ends it, the lines already written stay
    whole, the summary is written when its own file can be, and a replacing run moves
    into place; the one error line names the file or source at fault."""
    try:
        jsonl = JsonlSink(plan.results)
    except BaseException:
        run.close()
        plan.abandon()
        raise
    video = window = None
    last_action: ActionResult | None = None
    info = run.source.info
    error: str | None = None  # the one line on stderr, when something failed
    try:
        jsonl.write(run.header())
        if plan.video_write is not None:
            video = VideoSink(plan.video_write, run.reader.fps / run.engine.spacing, run.reader.display_size)
        window = WindowSink() if show else None
        for result in run:
            jsonl.write_result(result)
            if isinstance(result, ActionResult):
                last_action = result
                continue
            image = run.display(result.frame_index) if (video or window) else None
            if image is None:
                continue
            wall = run.watch.wall_s()
            draw_results(image, result, last_action, (info.width, info.height),
                         run.stream.frames_processed / wall if wall > 0 else None)
            if video:
                video.write(image)
            if window and not window.write(image):
                log("window closed: stopping")
                break
    except KeyboardInterrupt:  # a second Ctrl-C: stop at once
        run.status = "interrupted"
    except (OutputError, SourceError) as e:
        run.status, run.problem, error = "error", str(e), str(e)
    except Exception as e:  # a failure mid-run: one line, and the results so far are kept
        if os.environ.get("FHTP_DEBUG"):
            raise
        run.status, run.problem = "error", f"{type(e).__name__}: {e}"
        error = (f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''} "
                 f"(FHTP_DEBUG=1 shows the traceback)")
    finally:
        run.close()
        jsonl.close()
        if video:
            video.close()
        if window:
            window.close()
    summary = run.summary()
    summary["outputs"] = {"results": str(plan.final(jsonl.path)), "lines": jsonl.lines,
                          "video": None if video is None else str(plan.video)}
    try:
        write_summary(plan.summary, summary)
        plan.finish()
    except OutputError as e:
        error = f"{error}; and {e}" if error else str(e)
    results, summary_path = plan.final(jsonl.path), plan.final(plan.summary)
    frames = summary["frames"]
    if error:
        click.echo(f"fhtp-run: error: {error}", err=True)
        return 1
    if run.status == "interrupted":
        click.echo(f"fhtp-run: interrupted: {frames['processed']} frames processed; {results} and "
                   f"{summary_path} written", err=True)
        return EXIT_INTERRUPTED
    if run.problem:  # truncated or stalled
        click.echo(f"fhtp-run: error: {run.problem}; the results before it are written", err=True)
        return EXIT_SOURCE_ENDED_EARLY
    t = summary["throughput"]
    log(f"{frames['processed']} sampled frames ({frames['read']} read, {frames['dropped']} dropped) in "
        f"{t['wall_s']:.2f}s, {t['sampled_fps']:.1f} frames/s; wrote {results}, {summary_path}"
        + (f", {plan.video}" if video else ""))
    return 0
