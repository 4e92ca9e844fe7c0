"""fhtp-bench: CPU latency, throughput and memory of a bundle, against the PyTorch
reference and the machine's limit.

    fhtp-bench --model BUNDLE --out bench/            # a bundle you exported
    fhtp-bench --preset paper-fpha --out bench/       # a random-init bundle, exported here (torch)
    fhtp-bench --preset tiny --quick --out /tmp/b     # smoke test, under a minute
"""
from __future__ import annotations

import shlex
from pathlib import Path

import click

from fhtp.runtime.bundle import PRECISIONS
from fhtp.runtime.errors import FhtpCommand

from .options import BenchOptions
from .suite import run_benchmark


def _command(ctx: click.Context) -> str:
    """The command line that reproduces this run (the options that differ from their defaults)."""
    words = ["fhtp-bench"]
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if value is None or value == () or value == param.default or not isinstance(param, click.Option):
            continue
        if param.is_flag:
            if value:
                words.append(param.opts[0])
            elif param.secondary_opts:
                words.append(param.secondary_opts[0])
        else:
            for v in value if isinstance(value, tuple) else (value,):
                words += [param.opts[0], str(v)]
    return shlex.join(words)


def _engines(value: str) -> tuple[str, ...]:
    """--engines as a tuple of known, installed engines (BadParameter otherwise)."""
    from fhtp.runtime.sessions import ENGINES, OPENVINO_EXTRA, openvino_missing

    names = tuple(dict.fromkeys(v.strip() for v in value.split(",") if v.strip()))
    unknown = [n for n in names if n not in ENGINES]
    if not names or unknown:
        raise click.BadParameter(f"{value!r}: give engines from {', '.join(ENGINES)}, comma-separated", param_hint="--engines")
    if "openvino" in names and (missing := openvino_missing()):
        raise click.BadParameter(f"openvino: {missing}; install the extra: {OPENVINO_EXTRA}", param_hint="--engines")
    return names


def _writable_dir(path: Path) -> Path:
    """The output folder, created; BadParameter when it cannot be."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".fhtp-bench-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise click.BadParameter(f"{path}: cannot write here ({e.strerror or e})", param_hint="--out") from None
    return path


@click.command("fhtp-bench", cls=FhtpCommand, interrupted="interrupted; no report written")
@click.option("--model", "model", type=click.Path(path_type=Path), help="Bundle folder to benchmark.")
@click.option("--preset", help="Export a random-init bundle of this preset (paper-fpha, paper-h2o, tiny) and benchmark it; needs torch.")
@click.option("--checkpoint", type=click.Path(path_type=Path, dir_okay=False),
              help="Weights for the PyTorch baselines (default: random init of the bundle's config; latency does not depend on weights).")
@click.option("--out", "out", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="Folder for bench.json, bench.md and the plots.")
@click.option("--quick", is_flag=True, help="Smoke test: few runs, short clip, two scaling points (under a minute on a tiny bundle).")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="Intra-op threads for the end-to-end, baseline and scaling runs (default min(2, cores)); the per-graph table also gets it beside 1 and 2.")
@click.option("--micro-batch", type=click.IntRange(min=1), default=4, show_default=True,
              help="Encoder batch timed beside batch 1 in the per-graph table.")
@click.option("--engine-micro-batch", type=click.IntRange(min=1), default=1, show_default=True,
              help="The engine's micro-batch in the end-to-end runs.")
@click.option("--precision", "precisions", type=click.Choice(PRECISIONS), multiple=True,
              help="Precision(s) to time (default: every one the bundle has).")
@click.option("--int8/--no-int8", default=True, show_default=True, help="With --preset: also export INT8 graphs.")
@click.option("--clip", type=click.Path(path_type=Path, dir_okay=False, exists=True),
              help="Video for the end-to-end runs, e.g. from fhtp-synth (default: one rendered at twice the input size, 30 fps).")
@click.option("--engines", default="ort", show_default=True, metavar="ort[,openvino]",
              help="Engines to measure side by side (openvino: fp32, bf16 and int8; needs the openvino extra).")
@click.option("--spinning", is_flag=True, help="Let ORT threads busy-wait (the engine's default is off).")
@click.option("--max-load", type=click.FloatRange(min=0), default=0.7, show_default=True,
              help="Wait for the 1-minute load average to fall to this before measuring.")
@click.option("--wait-quiet", "wait_quiet_s", type=click.FloatRange(min=0), default=None,
              help="Seconds to wait at most for a quiet machine (default 0 with --quick, else 600).")
def main(model, preset, checkpoint, out, quick, threads, micro_batch, engine_micro_batch, precisions, int8, clip,
         engines, spinning, max_load, wait_quiet_s):
    """Benchmark a bundle on this CPU: per-graph latency (FP32/INT8, 1 and 2 threads), the
    engine end to end (file and a live 30 fps source), PyTorch baselines, the machine's
    FP32/INT8 limit, scaling with input size and K. Writes JSON, Markdown and PNG plots."""
    if checkpoint is not None and not checkpoint.is_file():
        raise click.BadParameter(f"{checkpoint}: file not found", param_hint="--checkpoint")
    engines = _engines(engines)
    options = BenchOptions(out=out, model=model, preset=preset, checkpoint=checkpoint, quick=quick, threads=threads,
                           engines=engines, micro_batch=micro_batch, engine_micro_batch=engine_micro_batch,
                           precisions=tuple(precisions) or None, int8=int8, clip=clip, spinning=spinning, max_load=max_load,
                           wait_quiet_s=wait_quiet_s, command=_command(click.get_current_context()))
    _writable_dir(out)
    run_benchmark(options, log=lambda line: click.echo(line, err=True))


if __name__ == "__main__":
    main()
