"""fhtp-train and fhtp-eval.

    fhtp-train --preset tiny --data synth --root /data/synth-fpha --out runs/tiny
    fhtp-train --out runs/tiny --resume --epochs 20
    torchrun --nproc_per_node 2 -m fhtp.train.cli --preset tiny --data synth --root ... --out ...
    fhtp-eval runs/tiny --data synth --root /data/synth-fpha --split test --out runs/tiny/eval
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from fhtp.models.config import ConfigError, available_presets, preset_config
from fhtp.runtime.errors import FhtpCommand, FhtpError
from fhtp.runtime.sessions import ALL_PRECISIONS, ENGINES

DATA_KINDS = ("fpha", "h2o", "synth")


def _set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(threads)




def _device(name: str):
    from . import distributed as D

    try:
        return D.init_distributed(name)
    except (RuntimeError, ValueError) as e:
        raise FhtpError(str(e)) from None


def _option_name(param: str) -> str:
    """The current command's option for a parameter name (skin_tone_prob -> --skin-tone-augment)."""
    return next(max(p.opts, key=len) for p in click.get_current_context().command.params if p.name == param)


# ---------------------------------------------------------------------- fhtp-train
@click.command("fhtp-train", cls=FhtpCommand)
@click.option("--preset", type=click.Choice(available_presets()), help="Model preset (required unless --resume).")
@click.option("--data", "data_kind", type=click.Choice(DATA_KINDS), help="Dataset format; synth = a tree written by fhtp-synth.")
@click.option("--root", type=click.Path(file_okay=False), help="Dataset root folder.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Model config override (repeatable), e.g. --set d_model=64.")
@click.option("--out", "run_dir", required=True, type=click.Path(file_okay=False), help="Run directory (created).")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last checkpoint, bit-exactly.")
@click.option("--epochs", type=click.IntRange(min=1), help="Epochs in total (with --resume: extends the run).")
@click.option("--batch-size", type=click.IntRange(min=1), help="Clips per step per process.")
@click.option("--frame-batch-size", type=click.IntRange(min=1),
              help="Single frames per step per process in the single-frame stage (tiny: 64).")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), help="Initial learning rate.")
@click.option("--lr-step", "lr_step_epochs", type=click.IntRange(min=1), help="Multiply the lr by --lr-gamma every N epochs.")
@click.option("--lr-gamma", type=click.FloatRange(min=0, max=1, min_open=True), help="The step schedule's factor (paper: 0.1).")
@click.option("--grad-clip", "grad_clip_norm", type=click.FloatRange(min=0), help="Max gradient L2 norm (0 = off).")
@click.option("--workers", type=click.IntRange(min=0), help="DataLoader workers per process.")
@click.option("--cache-dir", type=click.Path(file_okay=False), help="Decoded-frame cache of the data layer.")
@click.option("--text-cache-dir", type=click.Path(file_okay=False), help="Where CLIP weights are cached (never downloaded).")
@click.option("--hand-type-labels", type=click.Path(exists=True), help="Hand-type labels (FHTP's CSV or a plain label file/folder).")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--amp/--no-amp", default=None,
              help="Mixed precision: float16 on CUDA, bfloat16 on a CPU with AVX512-BF16/AMX (default: the preset's).")
@click.option("--channels-last/--no-channels-last", default=None,
              help="The backbone in NHWC memory layout, oneDNN's fast convolutions (default: the preset's).")
@click.option("--sync-batchnorm/--no-sync-batchnorm", default=None,
              help="With several processes (torchrun), BatchNorm statistics over every process's batch, as one "
                   "process computes them (default: on; --no-sync-batchnorm: each process's own); no effect on one "
                   "process.")
@click.option("--frame-epochs", type=click.IntRange(min=0),
              help="How many of the epochs are the single-frame stage that comes first (default: the preset's).")
@click.option("--frame-mix-every", "frame_mix_every", type=click.IntRange(min=0),
              help="In the clip stage, one single-frame batch after every N clip batches (0 = clips alone; "
                   "default: the preset's).")
@click.option("--heatmap-weight", type=click.FloatRange(min=0),
              help="Weight of the training-only joint-heatmap head's loss (0 = no head; never exported).")
@click.option("--skin-tone-augment", "skin_tone_prob", type=click.FloatRange(min=0, max=1),
              help="Share of the training clips whose hand is re-coloured to another skin tone of the generator "
                   "(--data synth only; default: the preset's, 0 = off).")
@click.option("--seed", type=int, help="Seed of initialisation, data order and augmentation.")
@click.option("--threads", type=click.IntRange(min=1),
              help="CPU threads per process for PyTorch (default: its own choice, every core; on cores shared "
                   "with other jobs --threads 1 is far faster, see the README).")
@click.option("--no-progress", is_flag=True, help="No progress bar (one line per epoch still).")
def train_main(preset, data_kind, root, overrides, run_dir, resume, epochs, batch_size, frame_batch_size, lr,
               lr_step_epochs, lr_gamma, grad_clip_norm, workers, cache_dir, text_cache_dir, hand_type_labels, device,
               amp, channels_last, sync_batchnorm, frame_epochs, frame_mix_every, heatmap_weight, skin_tone_prob, seed,
               threads, no_progress):
    """Train an FHTP model; writes config.json, metrics.jsonl, best/last checkpoints into --out.

    Training settings are the preset's (paper: Adam, lr 3e-5 /10 every 15 epochs, 45 epochs,
    batch 4; tiny: see fhtp.train.optim.TRAIN_PRESETS) unless an option below says otherwise;
    model settings are the preset's plus --set. Multi-process: launch with torchrun.
    """
    from fhtp.models.config import FHTPConfig

    from . import distributed as D
    from .experiment import DataSpec, build_model, checkpoint_extra, prepare_data
    from fhtp.models.checkpoint import load_checkpoint

    from .loop import LAST, fit, read_run_config
    from .optim import TrainConfig, train_preset

    cli_train = dict(epochs=epochs, batch_size=batch_size, frame_batch_size=frame_batch_size, lr=lr,
                     lr_step_epochs=lr_step_epochs, lr_gamma=lr_gamma, grad_clip_norm=grad_clip_norm, workers=workers,
                     seed=seed, amp=amp, channels_last=channels_last, sync_batchnorm=sync_batchnorm,
                     frame_epochs=frame_epochs,
                     frame_mix_every=frame_mix_every, heatmap_weight=heatmap_weight, skin_tone_prob=skin_tone_prob)
    _set_threads(threads)
    if resume:
        if overrides:
            raise click.UsageError("--resume continues the run with its own config; drop --set")
        saved = read_run_config(run_dir)
        cfg = FHTPConfig.from_dict(saved["model"], source=f"{run_dir}/config.json")
        if preset and preset != cfg.preset:
            raise click.UsageError(f"--preset {preset}: the run in {run_dir} was made with preset {cfg.preset}; "
                                   f"--resume continues it with its own (drop --preset or choose another --out)")
        saved_train = TrainConfig.from_saved(saved["train"], source=f"{run_dir}/config.json")
        differing = [k for k, v in cli_train.items() if v is not None and k != "epochs" and v != getattr(saved_train, k)]
        if differing:
            k = differing[0]
            raise click.UsageError(f"{_option_name(k)} {cli_train[k]}: the run in {run_dir} was trained with "
                                   f"{k}={getattr(saved_train, k)}; --resume keeps the run's training settings "
                                   f"(only --epochs may change)")
        train_cfg = saved_train.replace(epochs=epochs)
        d = saved.get("data") or {}
        spec = DataSpec(data=data_kind or d.get("data"), root=root or d.get("root"),
                        cache_dir=cache_dir or d.get("cache_dir"),
                        hand_type_labels=hand_type_labels or d.get("hand_type_labels"))
        overrides = ()
    else:
        if not preset:
            raise click.UsageError("--preset is required (or --resume to continue a run)")
        if not data_kind or not root:
            raise click.UsageError("--data and --root are required")
        cfg = preset_config(preset).with_overrides(list(overrides))
        train_cfg = train_preset(preset).with_epochs(**cli_train)
        spec = DataSpec(data=data_kind, root=root, cache_dir=cache_dir, hand_type_labels=hand_type_labels)
    if not spec.data or not spec.root:
        raise click.UsageError("--data and --root are required")
    if not Path(spec.root).is_dir():
        raise click.BadParameter(f"{spec.root}: not a folder", param_hint="--root")
    if not resume and (Path(run_dir) / LAST).exists():
        raise click.UsageError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --out")

    ctx = _device(device)
    try:
        prepared = prepare_data(spec, cfg, list(overrides), seed=train_cfg.seed, skin_tone_prob=train_cfg.skin_tone_prob)
        if resume:
            if _label_sizes(prepared.cfg) != _label_sizes(cfg):
                raise ConfigError(f"{spec.root}: the data's label spaces {_label_sizes(prepared.cfg)} differ from "
                                  f"the run's {_label_sizes(cfg)}")
            # The weights (text table included) come from the run's last checkpoint.
            model = load_checkpoint(Path(run_dir) / LAST).model
        else:
            model = build_model(prepared.cfg, prepared.taxonomy, text_cache_dir, seed=train_cfg.seed)
        if ctx.is_main:
            n = sum(p.numel() for p in model.parameters())
            click.echo(f"fhtp-train: {model.cfg.preset} model, {n / 1e6:.2f} M parameters, "
                       f"{len(prepared.train_set.sequences)} training sequences ({len(prepared.train_set)} clips per epoch), "
                       f"{len(prepared.val_set) if prepared.val_set is not None else 0} validation windows, "
                       f"{ctx.world_size} process(es) on {ctx.device}", err=True)
            if prepared.val_note:
                click.echo(f"fhtp-train: {prepared.val_note}", err=True)
        result = fit(model, prepared.train_set, prepared.val_set, train_cfg, run_dir,
                     labels=prepared.train_set.labels, taxonomy=prepared.taxonomy, run_info=spec.to_dict(),
                     extra=checkpoint_extra(prepared, spec), ctx=ctx, resume=resume, progress=not no_progress,
                     log=lambda line: click.echo(line, err=True))
    finally:
        D.shutdown(ctx)
    if ctx.is_main:
        best = result.best
        click.echo(json.dumps({"run_dir": str(result.run_dir), "epochs": result.epochs, "best": best,
                               "elapsed_s": round(result.elapsed_s, 1)}))


def _label_sizes(cfg) -> dict:
    return {k: getattr(cfg, k) for k in ("num_hands", "num_actions", "num_objects", "num_hand_types")}


# ---------------------------------------------------------------------- fhtp-eval
@click.command("fhtp-eval", cls=FhtpCommand)
@click.argument("checkpoint", type=click.Path(dir_okay=True))
@click.option("--data", "data_kind", type=click.Choice(DATA_KINDS), required=True)
@click.option("--root", type=click.Path(file_okay=False), required=True)
@click.option("--split", type=click.Choice(["train", "val", "test"]), default="test", show_default=True)
@click.option("--out", "out_dir", type=click.Path(file_okay=False),
              help="Where metrics.json, metrics.md and the PNGs go (default: beside the checkpoint, eval-SPLIT/; "
                   "for a bundle eval-SPLIT-BUNDLE/ in the working folder).")
@click.option("--per-action", is_flag=True, help="Add a breakdown by ground-truth action.")
@click.option("--sample-videos", type=click.IntRange(min=1), metavar="N",
              help="Evaluate N of the split's videos, drawn at random with a fixed seed: a sample of a large split, "
                   "such as the training split when the question is how well the model fits it.")
@click.option("--batch-size", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--workers", type=click.IntRange(min=0), default=2, show_default=True)
@click.option("--cache-dir", type=click.Path(file_okay=False), help="Decoded-frame cache of the data layer.")
@click.option("--hand-type-labels", type=click.Path(exists=True))
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--amp", is_flag=True)
@click.option("--threads", type=click.IntRange(min=1),
              help="CPU threads for PyTorch, or per graph for a bundle (default: one per core).")
@click.option("--engine", type=click.Choice(ENGINES),
              help="A bundle only: the runtime engine that streams it [default: ort].")
@click.option("--precision", type=click.Choice(ALL_PRECISIONS),
              help="A bundle only: fp32, its INT8 graphs, or OpenVINO's bf16 [default: fp32].")
@click.option("--allow-low-agreement", is_flag=True,
              help="A bundle only: evaluate a precision whose agreement with FP32, measured at export, is below "
                   "its bound (how much it costs on the split is what this measures).")
def eval_main(checkpoint, data_kind, root, split, out_dir, per_action, sample_videos, batch_size, workers, cache_dir,
              hand_type_labels, device, amp, threads, engine, precision, allow_low_agreement):
    """Evaluate CHECKPOINT on one split: JSON, Markdown and PNG plots. CHECKPOINT is an fhtp
    .safetensors, a run folder (its best.safetensors), or an exported bundle's folder, which is
    streamed video by video through the runtime as fhtp-run does (--engine, --precision)."""
    from fhtp.models.checkpoint import resolve_checkpoint

    from fhtp.runtime.engine import EngineOptions

    from .allocator import keep_freed_memory
    from .evaluate_bundle import is_bundle

    if not Path(root).is_dir():
        raise click.BadParameter(f"{root}: not a folder", param_hint="--root")
    if is_bundle(checkpoint):
        ctx = click.get_current_context()
        given = [_option_name(name) for name in ("batch_size", "workers", "cache_dir", "device", "amp")
                 if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT]
        if given:
            raise click.BadParameter(f"{checkpoint} is an exported bundle, which the runtime streams frame by frame; "
                                     f"{' and '.join(given)} apply to checkpoints", param_hint=given[0])
        options = EngineOptions(engine=engine or "ort", precision=precision or "fp32", intra_op_threads=threads or 0,
                                allow_low_agreement=allow_low_agreement)
        _eval_bundle(checkpoint, data_kind, root, split, out_dir, per_action, hand_type_labels, options,
                     sample_videos)
        return
    given = [name for name, value in (("--engine", engine), ("--precision", precision),
                                      ("--allow-low-agreement", allow_low_agreement or None)) if value is not None]
    if given:
        raise click.BadParameter(f"{checkpoint} is a checkpoint, not an exported bundle (a folder with manifest.json); "
                                 f"{' and '.join(given)} apply to bundles", param_hint=given[0])
    _set_threads(threads)
    keep_freed_memory()  # as in training (the demo test split: 12-13 s instead of 29-42 s with malloc's defaults)
    checkpoint = resolve_checkpoint(checkpoint, log=lambda line: click.echo(f"fhtp-eval: {line}", err=True))
    report, paths = evaluate_checkpoint(checkpoint, data_kind, root, split, out_dir=out_dir, per_action=per_action,
                                        batch_size=batch_size, workers=workers, cache_dir=cache_dir,
                                        hand_type_labels=hand_type_labels, device=device, amp=amp,
                                        sample_videos=sample_videos)
    from .evaluate import report_markdown

    title = f"{Path(checkpoint).name} on {data_kind} {_split_name(split, sample_videos)}"
    click.echo(report_markdown(report, title=title))
    click.echo(f"wrote {', '.join(str(p) for p in paths)}", err=True)


def _split_name(split: str, sample_videos: int | None) -> str:
    return split if sample_videos is None else f"{split} (a sample of {sample_videos} videos)"


def _eval_bundle(bundle, data_kind, root, split, out_dir, per_action, hand_type_labels, options, sample_videos):
    from .evaluate import report_markdown
    from .evaluate_bundle import evaluate_bundle

    def progress(done: int, total: int, video: str) -> None:
        click.echo(f"fhtp-eval: {done}/{total} {video}", err=True)

    report, paths = evaluate_bundle(bundle, data_kind, root, split, options=options, out_dir=out_dir,
                                    per_action=per_action, hand_type_labels=hand_type_labels, progress=progress,
                                    sample_videos=sample_videos)
    title = (f"bundle {Path(bundle).name} ({options.engine}, {options.precision}) on {data_kind} "
             f"{_split_name(split, sample_videos)}")
    click.echo(report_markdown(report, title=title))
    click.echo(f"wrote {', '.join(str(p) for p in paths)}", err=True)


def evaluate_checkpoint(checkpoint, data_kind: str, root: str, split: str = "test", *, out_dir=None,
                        per_action: bool = False, batch_size: int = 4, workers: int = 0, cache_dir=None,
                        hand_type_labels=None, device: str = "cpu", amp: bool = False,
                        sample_videos: int | None = None):
    """Load, check against the data, predict, report (sample_videos:
    fhtp.train.data.dataset.load_split). Returns (EvalReport, written paths)."""

    from fhtp.models.checkpoint import CheckpointError, load_checkpoint

    from .evaluate import compute_report, predict, write_report
    from .experiment import DataSpec, data_misfit, open_split

    ckpt = load_checkpoint(checkpoint)  # refuses pickles and mis-shaped weights with one line
    from .data.dataset import clip_loader, describe_dataset

    cfg = ckpt.config
    misfit = data_misfit(cfg.to_dict(), ckpt.labels, describe_dataset(data_kind, root, ckpt.taxonomy), ckpt.taxonomy, root)
    if misfit:
        raise CheckpointError(f"{checkpoint}: {misfit}")
    spec = DataSpec(data=data_kind, root=root, cache_dir=cache_dir, hand_type_labels=hand_type_labels)
    dataset = open_split(spec, split, cfg, ckpt.taxonomy, training=False, sample_videos=sample_videos)
    ctx_device = _device(device).device
    model = ckpt.model.to(ctx_device)
    loader = clip_loader(dataset, batch_size=batch_size, workers=workers)
    report = compute_report(predict(model, loader, ctx_device, amp), ckpt.labels, per_action=per_action,
                            subjects={r.sequence: r.subject for r in dataset.records})
    out = Path(out_dir) if out_dir else Path(checkpoint).resolve().parent / f"eval-{split}"
    paths = write_report(report, out, ckpt.labels, extra={"checkpoint": str(checkpoint), "data": data_kind,
                                                           "root": str(root), "split": split,
                                                           "sample_videos": sample_videos})
    return report, paths


if __name__ == "__main__":  # torchrun -m fhtp.train.cli ...
    sys.exit(train_main())
