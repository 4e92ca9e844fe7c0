"""fhtp-export: a checkpoint (or a random-init preset) -> a bundle; --verify re-checks one.

    fhtp-export CHECKPOINT|RUN_DIR --out BUNDLE_DIR [--force] [--int8 [--calib DIR|synth]]
    fhtp-export --preset NAME --random-init --out BUNDLE_DIR [--set key=value ...]
    fhtp-export --verify BUNDLE_DIR [--checkpoint CHECKPOINT]

Bad input is one line on stderr and a non-zero exit; nothing half-written is left
looking like a bundle.
"""
from __future__ import annotations

from pathlib import Path

import click

from fhtp.runtime.errors import FhtpCommand, FhtpError

from .graph_export import DEFAULT_EXPORTER, EXPORTERS


def _log(message: str) -> None:
    click.echo(message)


@click.command("fhtp-export", cls=FhtpCommand, interrupted="interrupted; no bundle written")
@click.argument("checkpoint", required=False, type=click.Path(path_type=Path, dir_okay=True))
@click.option("--out", type=click.Path(path_type=Path), help="Bundle folder to write (must not exist unless --force).")
@click.option("--force", is_flag=True, help="Replace an existing bundle at --out.")
@click.option("--int8", is_flag=True, help="Also write INT8 graphs (static QDQ encoder; best-measured transformers).")
@click.option("--calib", metavar="DIR|synth", default=None,
              help="Calibration frames for --int8: an image folder, or 'synth' for generated frames (default).")
@click.option("--preset", metavar="NAME", help="With --random-init: the preset to build (paper-fpha, paper-h2o, tiny).")
@click.option("--random-init", is_flag=True, help="Export an untrained model of --preset (benchmarks; generic labels).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="With --random-init: config overrides.")
@click.option("--seed", type=int, default=0, show_default=True, help="With --random-init: the weight seed.")
@click.option("--verify", "verify_bundle_dir", type=click.Path(path_type=Path), metavar="BUNDLE",
              help="Re-check a bundle's hashes and graphs instead of exporting.")
@click.option("--checkpoint", "verify_checkpoint", type=click.Path(path_type=Path), metavar="CHECKPOINT",
              help="With --verify: also re-measure parity against this checkpoint.")
@click.option("--exporter", type=click.Choice(EXPORTERS), default=DEFAULT_EXPORTER, show_default=True,
              help="torch.onnx exporter.")
@click.option("--no-parity", is_flag=True, help="Skip the parity check (benchmark bundles only; the manifest says so).")
def main(checkpoint, out, force, int8, calib, preset, random_init, overrides, seed, verify_bundle_dir,
         verify_checkpoint, exporter, no_parity) -> None:
    """Export an FHTP checkpoint (a .safetensors file, or a run folder: its best.safetensors) to a
    bundle of three ONNX graphs with a verified manifest."""
    try:
        if verify_bundle_dir is not None:
            if checkpoint is not None or out is not None or int8 or preset or random_init:
                raise click.UsageError("--verify takes a bundle and optionally --checkpoint; nothing else")
            from .verify import verify_bundle

            try:
                verify_bundle(verify_bundle_dir, verify_checkpoint, log=_log)
            except OSError as e:
                raise FhtpError(f"{e.filename or verify_bundle_dir}: {e.strerror or e}") from None
            click.echo(f"OK: {verify_bundle_dir} verified")
            return
        _export(checkpoint, out, force, int8, calib, preset, random_init, overrides, seed, exporter, no_parity,
                verify_checkpoint)
    except OSError as e:  # disk full, permissions, ... while writing: the partial folder is already gone
        where = f"{e.filename}: " if e.filename else ""
        raise FhtpError(f"{where}{e.strerror or e}; no bundle written") from None


def _export(checkpoint, out, force, int8, calib, preset, random_init, overrides, seed, exporter, no_parity,
            verify_checkpoint) -> None:
    if verify_checkpoint is not None:
        raise click.UsageError("--checkpoint goes with --verify; to export a checkpoint pass it as the argument")
    if out is None:
        raise click.UsageError("--out BUNDLE_DIR is required")
    if calib is not None and not int8:
        raise click.UsageError("--calib is for --int8")
    if (checkpoint is None) == (not random_init):
        raise click.UsageError("pass a CHECKPOINT, or --preset NAME --random-init (not both)")
    if random_init and not preset:
        raise click.UsageError("--random-init needs --preset NAME")
    if (overrides or seed) and not random_init:
        raise click.UsageError("--set and --seed apply to --random-init; a checkpoint carries its own config")
    if preset and not random_init:
        raise click.UsageError("--preset needs --random-init (a checkpoint carries its own config)")
    # Refuse an existing destination before loading anything heavy.
    from .exporter import check_destination, export_bundle

    check_destination(Path(out), force)
    from fhtp.models.checkpoint import load_checkpoint, random_init_checkpoint, resolve_checkpoint

    if random_init:
        from fhtp.models.config import preset_config

        ckpt = random_init_checkpoint(preset_config(preset).with_overrides(overrides), seed)
    else:
        ckpt = load_checkpoint(resolve_checkpoint(checkpoint, log=_log))
    manifest = export_bundle(ckpt.model, ckpt.labels, ckpt.taxonomy, out, int8=int8, calibration=calib, force=force,
                             check_parity=not no_parity, extra=ckpt.extra, log=_log, exporter=exporter)
    precision = ""
    if int8:
        from .quantize import int8_not_advised

        reason = int8_not_advised(manifest.quantization)
        if reason:
            _log(f"note: run this bundle in FP32 (the default): {reason}")
        else:
            precision = " --precision int8"
    click.echo("next:")
    click.echo(f"  fhtp-run VIDEO --model {out}{precision} --video annotated.mp4   # a video file, camera index or stream")
    click.echo(f"  fhtp-bench --model {out} --out bench   # latency, throughput and memory on this machine")
    click.echo(f"  fhtp-export --verify {out}   # re-check the hashes later (add --checkpoint CKPT for parity)")


if __name__ == "__main__":
    main()
