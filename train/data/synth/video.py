"""A generated clip as an ordinary video file: the demo model's sample clip, and test input
for fhtp-run that looks like what a camera would give.

    python -m fhtp.train.data.synth.video sample.mp4 --actions open_juice_bottle,pour_juice_bottle --seed 1

Each action is one generated sequence of the same subject, one after the other, at 30 fps
(FPHA's rate), written with OpenCV's mp4v codec. Same arguments, same frames.
"""
from __future__ import annotations

from pathlib import Path

import click
import cv2

from fhtp.runtime.errors import FhtpCommand

from .actions import ACTIONS
from .generate import Job, SynthConfig, SynthError, intrinsics_matrix, simulate
from .render import SequenceRenderer
from .scene import FPS


def write_sample_video(out: str | Path, actions: tuple[str, ...], seed: int = 1, subject: int = 1,
                       size: tuple[int, int] = (480, 270), duration_scale: float = 1.0) -> int:
    """Render one sequence per action (FPHA layout's camera) into `out`; returns the frame count."""
    cfg = SynthConfig(format="fpha", seed=seed, actions=tuple(actions), frame_size=size,
                      duration_scale=duration_scale).validate()
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".avi"):
        raise SynthError(f"{out}: the sample video must be .mp4 or .avi")
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*("mp4v" if out.suffix.lower() == ".mp4" else "MJPG")),
                             FPS, size)
    if not writer.isOpened():
        raise SynthError(f"{out}: OpenCV cannot write this video file")
    frames = 0
    try:
        for a in range(len(cfg.action_specs)):
            sim, rng = simulate(cfg, Job(subject, a, 0))
            renderer = SequenceRenderer(sim, intrinsics_matrix(cfg.native, size), size[0], size[1], rng)
            for f in range(sim.num_frames):
                writer.write(cv2.cvtColor(renderer.render(f), cv2.COLOR_RGB2BGR))
                frames += 1
    finally:
        writer.release()
    return frames


@click.command("fhtp-synth-video", cls=FhtpCommand)
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--actions", default="open_juice_bottle,pour_juice_bottle", show_default=True,
              help=f"Comma-separated, from: {', '.join(a.name for a in ACTIONS)}.")
@click.option("--seed", default=1, show_default=True, help="Generator seed (the default benchmark uses 0).")
@click.option("--subject", default=1, show_default=True, type=click.IntRange(1))
@click.option("--size", default="480x270", show_default=True, help="WIDTHxHEIGHT.")
@click.option("--duration-scale", default=1.0, show_default=True, type=float, help="<1: shorter sequences.")
def main(out, actions, seed, subject, size, duration_scale):
    """Write a generated clip (one sequence per action) as a video file."""
    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{size!r}: expected WIDTHxHEIGHT, e.g. 480x270", param_hint="--size") from None
    names = tuple(a.strip() for a in actions.split(",") if a.strip())
    if not names:
        raise click.BadParameter("no action named (comma-separated names)", param_hint="--actions")
    n = write_sample_video(out, names, seed=seed, subject=subject, size=(w, h), duration_scale=duration_scale)
    click.echo(f"{out}: {n} frames at {FPS:g} fps, {w}x{h}")


if __name__ == "__main__":  # pragma: no cover
    main()
