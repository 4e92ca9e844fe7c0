"""fhtp-run: stream a video, camera, image folder or network stream through a bundle.

Exit codes: 0 done; 1 bad input or a failure (one line on stderr); 2 bad usage;
3 the source ended early (truncated video, unreadable image) after its results were
written; 130 interrupted (Ctrl-C), with the results so far and the summary written.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import click

from .bundle import MANIFEST_NAME, BundleError
from .draw import draw_results
from .engine import POSE_MODES, Engine, EngineError, EngineOptions
from .geometry import IntrinsicsError, load_intrinsics, parse_intrinsics
from .results import ActionResult
from .sinks import (RESULTS_NAME, SUMMARY_NAME, VIDEO_SUFFIXES, JsonlSink, OutputError, VideoSink, WindowSink, check_writable_dir,
                    check_writable_file, display_available, write_summary)
from .sources import SourceError, open_source, quiet_opencv

DEMO_DIR = Path(__file__).with_name("demo")
DEMO_BUNDLE = DEMO_DIR / "bundle"
DEMO_SAMPLE = DEMO_DIR / "sample.mp4"
EXIT_SOURCE_ENDED_EARLY = 3
EXIT_INTERRUPTED = 130


class RunError(click.ClickException):
    """A one-line error with its exit code."""

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code


def _intrinsics(value: str | None):
    if value is None:
        return None
    if "," in value and not Path(value).exists():
        return parse_intrinsics(value)
    return load_intrinsics(value)


class OneLineErrors(click.Command):
    """Usage errors as one line too (click's default is a three-line block)."""

    def main(self, *args, **kwargs):
        kwargs.pop("standalone_mode", None)
        try:
            result = super().main(*args, standalone_mode=False, **kwargs)
        except click.ClickException as e:
            click.echo(f"fhtp-run: error: {e.format_message()}", err=True)
            sys.exit(e.exit_code)
        except click.Abort:  # Ctrl-C at a prompt-free point before main() ran
            sys.exit(EXIT_INTERRUPTED)
        sys.exit(result if isinstance(result, int) else 0)


@click.command(cls=OneLineErrors, context_settings={"help_option_names": ["-h", "--help"]},
               epilog="Exit codes: 0 done; 1 error (one line on stderr); 2 bad usage; 3 the source ended early "
                      "(truncated), results kept; 130 interrupted, results and summary kept.")
@click.argument("source", required=False)
@click.option("-m", "--model", "model", type=click.Path(file_okay=False, path_type=Path),
              help="Bundle folder from fhtp-export. Default: the demo model shipped with fhtp.")
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path), default=Path("fhtp-out"), show_default=True,
              help="Folder for results.jsonl and summary.json.")
@click.option("--video", "video_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Write an annotated video of the sampled frames (.mp4 or .avi).")
@click.option("--show", is_flag=True, help="Show the annotated frames in a window (needs a display).")
@click.option("--precision", type=click.Choice(["fp32", "int8"]), default="fp32", show_default=True)
@click.option("--threads", type=click.IntRange(min=0), default=0, show_default=True,
              help="ONNX Runtime intra-op threads per graph; 0 = one per CPU core.")
@click.option("--spinning/--no-spinning", default=False, show_default=True,
              help="Let ORT's idle threads busy-wait (faster hand-offs, burns CPU).")
@click.option("--micro-batch", type=click.IntRange(min=1), default=1, show_default=True,
              help="Sampled frames per encoder call.")
@click.option("--pose-mode", type=click.Choice(POSE_MODES), default="segment", show_default=True,
              help="segment: local graph every k sampled frames; sliding: every frame over the last k (lower pose latency, more compute).")
@click.option("--intrinsics", "intrinsics", metavar="FX,FY,CX,CY[,W,H]|FILE",
              help="Camera intrinsics in source pixels (W,H: the resolution they belong to), or a JSON/text file. "
                   "Default: the bundle's, scaled to the source.")
@click.option("--realtime", is_flag=True, help="Treat a file as a live source: paced at its frame rate, dropping frames when behind.")
@click.option("--fps", type=click.FloatRange(min=0.1, max=1000), help="Frame rate of an image sequence, or the pace of --realtime.")
@click.option("--queue-size", type=click.IntRange(min=1, max=256), default=4, show_default=True,
              help="Decoded frames waiting for inference.")
@click.option("--max-frames", type=click.IntRange(min=1), help="Stop after this many source frames.")
@click.option("--video-width", type=click.IntRange(min=64), default=1280, show_default=True,
              help="Largest width of the annotated video and window.")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr.")
def main(source, model, out_dir, video_path, show, precision, threads, spinning, micro_batch, pose_mode, intrinsics,
         realtime, fps, queue_size, max_frames, video_width, quiet):
    """Run FHTP on SOURCE: a video file, a camera index (0) or device (/dev/video0), an image
    folder or glob ("frames/*.png"), or a stream URL. Writes OUT/results.jsonl as results are
    produced and OUT/summary.json at the end. Without --model (and without SOURCE) it runs the
    demo model on its sample clip."""
    quiet_opencv()
    log = (lambda m: None) if quiet else (lambda m: click.echo(f"fhtp-run: {m}", err=True))
    try:
        spec = _intrinsics(intrinsics)
        if model is None:
            model, source = _demo(source, log)
        elif source is None:
            raise click.UsageError("give a SOURCE (a video file, camera index, image folder or glob, or stream URL)")
        check_writable_dir(out_dir)
        if video_path is not None:
            if video_path.suffix.lower() not in VIDEO_SUFFIXES:
                raise click.BadParameter(f"{video_path}: use a .mp4 or .avi file name", param_hint="--video")
            check_writable_file(video_path)
        if show and (why := display_available()):
            log(f"--show: {why}; continuing without a window")
            show = False
        options = EngineOptions(precision=precision, intra_op_threads=threads, spinning=spinning,
                                micro_batch=micro_batch, pose_mode=pose_mode).check()
        opened = open_source(source, fps=fps, warn=log)
        try:
            t0 = time.perf_counter()
            engine = Engine.load(model, options)
            log(f"model: {model} ({precision}, {engine.threads.resolved_threads()} threads, pose mode {pose_mode}), "
                f"loaded in {time.perf_counter() - t0:.2f}s")
            run = engine.run(opened, intrinsics=spec, realtime=realtime, fps=fps, queue_size=queue_size,
                             display_width=video_width if (video_path is not None or show) else None,
                             max_frames=max_frames, log=log)
        except BaseException:
            opened.close()
            raise
    except IntrinsicsError as e:
        raise RunError(str(e), exit_code=2) from None
    except (OutputError, BundleError, SourceError, EngineError) as e:
        raise RunError(str(e)) from None
    except KeyboardInterrupt:
        raise RunError("interrupted before the first frame; nothing written", EXIT_INTERRUPTED) from None
    previous = signal.signal(signal.SIGTERM, _terminate)  # a service stop ends the run like Ctrl-C
    try:
        code = _stream(run, out_dir, video_path, show, log)
    finally:
        signal.signal(signal.SIGTERM, previous)
    sys.exit(code)


def _terminate(signum, frame):
    raise KeyboardInterrupt


def _demo(source: str | None, log) -> tuple[Path, str]:
    if not (DEMO_BUNDLE / MANIFEST_NAME).is_file():
        raise RunError(f"no demo model is installed ({DEMO_BUNDLE / MANIFEST_NAME} is missing); "
                       f"pass --model BUNDLE (see fhtp-export)")
    if source is None:
        if not DEMO_SAMPLE.is_file():
            raise RunError(f"the demo sample clip {DEMO_SAMPLE} is missing; give a SOURCE")
        source = str(DEMO_SAMPLE)
    log("demo model: a tiny FHTP trained on generated (synthetic) hands, not real footage; "
        "pass --model BUNDLE for a real one")
    return DEMO_BUNDLE, source


def _stream(run, out_dir: Path, video_path: Path | None, show: bool, log) -> int:
    """Consume the run into the sinks; always close the JSONL and write the summary."""
    jsonl = JsonlSink(out_dir / RESULTS_NAME)
    video = window = None
    last_action: ActionResult | None = None
    info = run.source.info
    code = 0
    try:
        jsonl.write(run.header())
        if video_path is not None:
            video = VideoSink(video_path, run.reader.fps / run.engine.spacing, run.reader.display_size)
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
        if run.problem:
            click.echo(f"fhtp-run: error: {run.problem}; the results before it are written", err=True)
            code = EXIT_SOURCE_ENDED_EARLY
    except KeyboardInterrupt:
        run.status = "interrupted"
        code = EXIT_INTERRUPTED
    except (OutputError, SourceError) as e:
        run.status, run.problem, code = "error", str(e), 1
        click.echo(f"fhtp-run: error: {e}", err=True)
    except Exception as e:  # a failure mid-run: one line, and the results so far are kept
        if os.environ.get("FHTP_DEBUG"):
            raise
        run.status, run.problem, code = "error", f"{type(e).__name__}: {e}", 1
        click.echo(f"fhtp-run: error: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''} "
                   f"(FHTP_DEBUG=1 shows the traceback)", err=True)
    finally:
        run.close()
        jsonl.close()
        if video:
            video.close()
        if window:
            window.close()
        summary = run.summary()
        summary["outputs"] = {"results": str(jsonl.path), "lines": jsonl.lines,
                              "video": None if video is None else str(video.path)}
        write_summary(out_dir / SUMMARY_NAME, summary)
    frames = summary["frames"]
    if code == EXIT_INTERRUPTED:
        click.echo(f"fhtp-run: interrupted: {frames['processed']} frames processed; {jsonl.path} and "
                   f"{out_dir / SUMMARY_NAME} written", err=True)
    elif code == 0:
        t = summary["throughput"]
        log(f"{frames['processed']} sampled frames ({frames['read']} read, {frames['dropped']} dropped) in "
            f"{t['wall_s']:.2f}s, {t['sampled_fps']:.1f} frames/s; wrote {jsonl.path}, {out_dir / SUMMARY_NAME}"
            + (f", {video.path}" if video else ""))
    return code
