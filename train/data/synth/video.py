"""A generated clip as an ordinary video file: the demo model's sample clip, and test input
for fhtp-run that looks like what a camera would give.

    python -m fhtp.train.data.synth.video sample.mp4 --actions open_juice_bottle,pour_juice_bottle --seed 1

Each action is one generated sequence of the same subject, one after the other, at 30 fps
(FPHA's rate), written with OpenCV's mp4v codec. Same arguments, same frames. With --truth,
the clip's ground truth per frame goes to a JSON file too (the action, and for the right hand
whether it is in view, its hand type and its 2D joints in the clip's pixels), which
`python -m fhtp.train.clip_check` compares with fhtp-run's results.
"""
from __future__ import annotations

import json
from pathlib import Path

import click
import cv2
import numpy as np

from fhtp.models.taxonomy import INVISIBLE
from fhtp.runtime.errors import FhtpCommand

from ..dataset import project
from .actions import ACTIONS
from .generate import Job, SynthConfig, SynthError, final_types, intrinsics_matrix, simulate, visibility
from .render import SequenceRenderer
from .scene import FPS, SKIN_TONES


RIGHT = 1  # the right hand's index in a simulation's (left, right) hands; FPHA's one hand


def write_sample_video(out: str | Path, actions: tuple[str, ...], seed: int = 1, subject: int = 1,
                       size: tuple[int, int] = (480, 270), duration_scale: float = 1.0,
                       truth: str | Path | None = None, skin_tone: int | None = None) -> int:
    """Render one sequence per action (FPHA layout's camera) into `out`, and its ground truth
    into `truth` (JSON) when given; skin_tone (an index into SKIN_TONES) overrides the subject's.
    Returns the frame count."""
    if skin_tone is not None and not 0 <= skin_tone < len(SKIN_TONES):
        raise SynthError(f"skin tone {skin_tone}: must be 0-{len(SKIN_TONES) - 1} (lightest to darkest)")
    # The subject's tone through the generator's own override (cfg.skin_tones), as fhtp-synth's
    # --skin-tone; the config counts at least `subject` subjects so that the override names one.
    cfg = SynthConfig(format="fpha", subjects=max(SynthConfig.subjects, subject), seed=seed, actions=tuple(actions),
                      frame_size=size, duration_scale=duration_scale,
                      skin_tones=() if skin_tone is None else ((subject, skin_tone),)).validate()
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".avi"):
        raise SynthError(f"{out}: the sample video must be .mp4 or .avi")
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*("mp4v" if out.suffix.lower() == ".mp4" else "MJPG")),
                             FPS, size)
    if not writer.isOpened():
        raise SynthError(f"{out}: OpenCV cannot write this video file")
    K = intrinsics_matrix(cfg.native, size)
    native = (cfg.native["width"], cfg.native["height"])
    K_native = intrinsics_matrix(cfg.native, native)
    rows: list[dict] = []
    try:
        for a, spec in enumerate(cfg.action_specs):
            sim, rng = simulate(cfg, Job(subject, a, 0))
            renderer = SequenceRenderer(sim, K, size[0], size[1], rng)
            for f in range(sim.num_frames):
                writer.write(cv2.cvtColor(renderer.render(f), cv2.COLOR_RGB2BGR))
            # In view and typed as the training labels are (decided at the native size).
            types = final_types(sim, visibility(sim, K_native, native))["right"]
            uv = project(sim.camera.to_camera(sim.hands[RIGHT].joints_w), K)  # (T, 21, 2), as the 2D labels
            rows += [{"frame": len(rows) + f, "action": spec.name,
                      "right": {"in_view": types[f] != INVISIBLE, "hand_type": types[f],
                                "joints2d_px": np.round(uv[f].astype(float), 2).tolist()}}
                     for f in range(sim.num_frames)]
    finally:
        writer.release()
    if truth is not None:
        Path(truth).write_text(json.dumps({"video": out.name, "size": list(size), "fps": FPS, "frames": rows}),
                               encoding="utf-8")
    return len(rows)


@click.command("fhtp-synth-video", cls=FhtpCommand)
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--actions", default="open_juice_bottle,pour_juice_bottle", show_default=True,
              help=f"Comma-separated, from: {', '.join(a.name for a in ACTIONS)}.")
@click.option("--seed", default=1, show_default=True, help="Generator seed (the default benchmark uses 0).")
@click.option("--subject", default=1, show_default=True, type=click.IntRange(1))
@click.option("--size", default="480x270", show_default=True, help="WIDTHxHEIGHT.")
@click.option("--duration-scale", default=1.0, show_default=True, type=float, help="<1: shorter sequences.")
@click.option("--skin-tone", type=int, help=f"The subject's skin tone instead of its own: 0-{len(SKIN_TONES) - 1}, "
              "lightest to darkest.")
@click.option("--truth", type=click.Path(dir_okay=False),
              help="Also write the clip's ground truth per frame to this JSON file (for fhtp.train.clip_check).")
def main(out, actions, seed, subject, size, duration_scale, skin_tone, truth):
    """Write a generated clip (one sequence per action) as a video file."""
    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{size!r}: expected WIDTHxHEIGHT, e.g. 480x270", param_hint="--size") from None
    names = tuple(a.strip() for a in actions.split(",") if a.strip())
    if not names:
        raise click.BadParameter("no action named (comma-separated names)", param_hint="--actions")
    n = write_sample_video(out, names, seed=seed, subject=subject, size=(w, h), duration_scale=duration_scale,
                           truth=truth, skin_tone=skin_tone)
    click.echo(f"{out}: {n} frames at {FPS:g} fps, {w}x{h}")


if __name__ == "__main__":  # pragma: no cover
    main()
