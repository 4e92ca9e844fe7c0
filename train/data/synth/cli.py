"""fhtp-synth: write a procedural egocentric hand-action benchmark in the FPHA or H2O layout."""
from __future__ import annotations

import os
import sys
import time

import click

from fhtp.runtime.errors import FhtpCommand, FhtpError

from .actions import ACTIONS
from .generate import SynthConfig, generate, unfinished_work


def _size(ctx, param, value):
    if value is None or value.lower() == "native":
        return None
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{value!r}: expected WIDTHxHEIGHT, e.g. 480x270, or 'native'") from None
    return (w, h)


def _skin_tones(ctx, param, values) -> tuple[tuple[int, int], ...]:
    pairs = []
    for value in values:
        try:
            subject, tone = (int(v) for v in value.split("="))
        except ValueError:
            raise click.BadParameter(f"{value!r}: expected SUBJECT=TONE, e.g. 5=2") from None
        pairs.append((subject, tone))
    return tuple(pairs)


@click.command("fhtp-synth", cls=FhtpCommand)
@click.option("--format", "fmt", type=click.Choice(["fpha", "h2o"]), required=True, help="On-disk layout to write.")
@click.option("--out", type=click.Path(file_okay=False), required=True, help="Output folder (must be empty or absent).")
@click.option("--subjects", type=int, default=None, help="Number of subjects [default: 6 for fpha, 4 for h2o].")
@click.option("--test-subjects", type=int, default=None,
              help="Held-out subjects (the last ones) for the test split [default: a third (fpha) or a quarter (h2o)].")
@click.option("--val-subjects", type=int, default=None,
              help="Validation subjects (the ones just before the test subjects), held out from training "
                   "[default: 1, or 0 when only one subject is left for training].")
@click.option("--extra-train-subjects", type=int, default=0, show_default=True,
              help="More training subjects, numbered after --subjects; the validation and test subjects and "
                   "every sequence of the first --subjects stay exactly as without them.")
@click.option("--skin-tone", "skin_tones", multiple=True, callback=_skin_tones, metavar="SUBJECT=TONE",
              help="Render SUBJECT's skin in tone TONE (0 lightest .. 5 darkest) and change nothing else: a probe "
                   "of one tone, not a benchmark (repeatable).")
@click.option("--seed", type=int, default=0, show_default=True, help="Same seed, same bytes.")
@click.option("--sequences-per-action", type=int, default=4, show_default=True, help="Sequences per action and subject.")
@click.option("--frame-size", callback=_size, default=None,
              help="WIDTHxHEIGHT of the written frames [default: native, 1920x1080 fpha / 1280x720 h2o]; e.g. 480x270 "
                   "keeps the tree small (loaders scale the intrinsics from the actual image size).")
@click.option("--actions", default=None, help=f"Comma-separated subset of: {', '.join(a.name for a in ACTIONS)}.")
@click.option("--duration-scale", type=float, default=1.0, show_default=True, help="Scale sequence durations (<1: shorter).")
@click.option("--jpeg-quality", type=int, default=90, show_default=True, help="FPHA frames' JPEG quality.")
@click.option("--workers", type=int, default=1, show_default=True, help="Parallel processes (output does not depend on it).")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder (and an unfinished generation).")
@click.option("--resume", is_flag=True,
              help="Continue the unfinished generation of --out (cut short: a session's end, Ctrl-C; kept in "
                   "OUT.partial) from its finished sequences; give the same settings. The bytes are those of a "
                   "run that was not cut.")
@click.option("--quiet", is_flag=True, help="No progress output.")
def main(fmt, out, subjects, test_subjects, val_subjects, extra_train_subjects, skin_tones, seed, sequences_per_action, frame_size,
         actions, duration_scale, jpeg_quality, workers, overwrite, resume, quiet):
    """Generate subjects x actions x sequences with full ground truth (3D joints, actions,
    objects, per-frame hand types) in the real datasets' layouts, plus hand-type labels
    in both formats and synth_summary.{json,md}."""
    cfg = SynthConfig(format=fmt, out=out, subjects=subjects if subjects is not None else (6 if fmt == "fpha" else 4),
                      test_subjects=test_subjects, val_subjects=val_subjects,
                      extra_train_subjects=extra_train_subjects, skin_tones=skin_tones,
                      sequences_per_action=sequences_per_action, seed=seed,
                      frame_size=frame_size, actions=tuple(a.strip() for a in actions.split(",") if a.strip()) if actions else None,
                      duration_scale=duration_scale, jpeg_quality=jpeg_quality, workers=max(1, workers))
    if resume and overwrite:
        raise click.UsageError("--resume continues an unfinished generation and --overwrite starts over: give one")
    before = unfinished_work(cfg) if resume else None
    skipped_sequences, skipped_frames = before or (0, 0)
    if before and not quiet:
        click.echo(f"resuming: {skipped_sequences} sequences ({skipped_frames} frames) already written", err=True)
    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()

    def progress(done, total):
        if not quiet:
            click.echo(f"\r{done}/{total} sequences ({time.perf_counter() - t0:.0f} s)", nl=False, err=True)

    try:
        summary = generate(cfg, overwrite=overwrite, progress=progress, resume=resume)
    except OSError as e:
        raise FhtpError(f"{getattr(e, 'filename', None) or out}: {e.strerror or e}") from None
    dt = time.perf_counter() - t0
    cpu = _cpu_seconds() - cpu0
    if not quiet:
        click.echo("", err=True)
        made = summary["frames"] - skipped_frames  # the rate is of the frames this command rendered
        resumed = f" ({summary['sequences'] - skipped_sequences} sequences, {made} frames of them now)" if resume else ""
        click.echo(f"wrote {summary['sequences']} sequences, {summary['frames']} frames to {out}{resumed} in {dt:.1f} s: "
                   f"{made / dt:.1f} frames/s wall, {made / max(cpu, 1e-9):.1f} frames per CPU-second "
                   f"(per core) with {cfg.workers} worker(s)")
        val = ", ".join(map(str, summary["val_subjects"])) or "none (fhtp-train will train without validation)"
        click.echo(f"subjects: test {', '.join(map(str, summary['test_subjects']))}; validation {val}; train the rest"
                   + ("; FPHA's layout has no validation list: synth_summary.json names the validation subjects "
                      "(--data synth holds them out)" if fmt == "fpha" and summary["val_subjects"] else ""))


def _cpu_seconds() -> float:
    """CPU time of this process and its finished children (the worker pool)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
