"""Training throughput on this CPU: train frames/s per backbone and setting, and the share
of the machine's matmul limit each setting reaches.

    python -m fhtp.benchmarks.train_throughput --backbones mobilenetv3_small_050,resnet18 --size 256x144

One step is what fhtp-train does per batch: the whole FHTP forward on B clips of K frames,
the HTT loss, backward and an Adam update, on a random-init model with random inputs (the
data loader is not measured; train_loop_throughput times fhtp-train's loop with it, whose
worker processes compete with the training threads for the cores). Settings:

  fp32      NCHW weights, float32
  fp32-cl   channels_last backbone weights, float32
  bf16-cl   channels_last backbone, bfloat16 autocast (oneDNN's AMX-BF16 kernels where present)

The limit is the fastest large torch.mm at the same thread count in the setting's precision;
the achieved share counts 3x the forward FLOPs per step (forward + two backward matmuls),
so it says how much of the step's arithmetic runs at the machine's peak rate.
"""
from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import torch

from .machine import usable_cores
from .timing import TimingPlan, time_calls

SETTINGS = ("fp32", "fp32-cl", "bf16-cl")


def _precision(setting: str) -> str:
    """The arithmetic a setting runs in: "bf16" or "fp32"."""
    return "bf16" if setting.startswith("bf16") else "fp32"


@dataclass(frozen=True)
class ThroughputRow:
    backbone: str
    setting: str
    input_size: str
    batch: str  # clips x frames
    step_ms_median: float
    step_ms_p95: float
    train_frames_per_s: float
    forward_gflop_per_frame: float
    achieved_gflops: float
    limit_gflops: float
    share_of_limit: float


LIMIT_PLAN = TimingPlan(1, 6, 6, 0.0)  # the fastest of 6 calls after one


def matmul_limits_gflops(precisions: tuple[str, ...], size: int = 2048,
                         plan: TimingPlan = LIMIT_PLAN) -> dict[str, float]:
    """{precision: GFLOP/s} of the fastest size x size torch.mm (peak.py's torch kernels) of the
    plan's calls, for each of precisions ("fp32", "bf16"). No default: bf16 on a CPU without bf16
    instructions runs at about 1 GFLOP/s, so callers name only what they can time. Draws from no
    global random stream (numpy's generator of seed 0)."""
    import numpy as np

    from .peak import _torch_kernels

    limits = {}
    for _, precision, _, ops, fn, _ in _torch_kernels(size, np.random.default_rng(0)):
        if precision in precisions:
            limits[precision] = ops / (time_calls(fn, plan).min_ms / 1e3) / 1e9
    return limits


def build_train_model(backbone: str, width: int, height: int, seed: int = 0):
    """The tiny preset's model with another backbone and input size, random init."""
    from fhtp.models.config import preset_config
    from fhtp.models.network import FHTP

    cfg = preset_config("tiny").replace(backbone=backbone, input_width=width, input_height=height,
                                        hand_type_feature="probs", text_encoder="onehot")
    torch.manual_seed(seed)
    return FHTP(cfg)


def random_batch(cfg, clips: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """A clip batch of the data layer's shapes, random content (fhtp.train.data.dataset's contract)."""
    g = torch.Generator().manual_seed(seed)
    K, H, W, J = cfg.clip_length, cfg.input_height, cfg.input_width, cfg.num_joints
    f = 0.9 * W
    intr = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]]).expand(clips, 3, 3).clone()
    xyz = torch.rand(clips, K, J, 3, generator=g) * torch.tensor([0.2, 0.2, 0.2]) + torch.tensor([-0.1, -0.1, 0.4])
    uv = (xyz[..., :2] / xyz[..., 2:]) * f + torch.tensor([W / 2, H / 2])
    return {
        "frames": torch.randint(0, 256, (clips, K, H, W, 3), dtype=torch.uint8, generator=g),
        "valid": torch.ones(clips, K, dtype=torch.bool),
        "intrinsics": intr,
        "joints2d": uv, "joints3d": xyz,
        "joints_valid": torch.ones(clips, K, cfg.num_hands, dtype=torch.bool),
        "action": torch.randint(0, cfg.num_actions, (clips,), generator=g),
        "object": torch.randint(0, cfg.num_objects, (clips, K), generator=g),
        "hand_type": torch.randint(0, cfg.num_hand_types, (clips, K, cfg.num_hands), generator=g),
    }


def forward_gflop_per_frame(model) -> float:
    """Forward FLOPs of the whole network per frame: the exporter's per-graph counts (encoder per
    frame, local graph per segment of k, global graph per clip of K) brought to one frame."""
    from fhtp.export.flop_count import count_costs

    cfg = model.cfg
    costs = count_costs(model)  # leaves the model in eval mode
    model.train()
    per_frame = (costs["encoder"]["flops"] + costs["local"]["flops"] / cfg.segment_length
                 + costs["global"]["flops"] / cfg.clip_length)
    return per_frame / 1e9


def measure_setting(backbone: str, setting: str, width: int, height: int, clips: int, steps: int,
                    limits: dict[str, float]) -> ThroughputRow:
    """Median and p95 of `steps` training steps (after two warm-up steps) under one setting."""
    from fhtp.train.loop import TrainStep
    from fhtp.train.optim import TrainConfig

    model = build_train_model(backbone, width, height)
    gflop = forward_gflop_per_frame(model)
    train_cfg = TrainConfig(amp=_precision(setting) == "bf16", channels_last=setting.endswith("-cl"))
    step = TrainStep(model, train_cfg, torch.device("cpu"))
    batch = random_batch(model.cfg, clips)
    latency = time_calls(lambda: step(batch), TimingPlan(warmup=2, min_runs=steps, max_runs=steps, min_time_s=0.0))
    median, p95 = latency.median_ms / 1e3, latency.p95_ms / 1e3
    frames = clips * model.cfg.clip_length
    achieved = 3.0 * gflop * frames / median
    limit = limits[_precision(setting)]
    return ThroughputRow(backbone, setting, f"{width}x{height}", f"{clips}x{model.cfg.clip_length}",
                         round(1e3 * median, 1), round(1e3 * p95, 1), round(frames / median, 1), round(gflop, 4),
                         round(achieved, 1), round(limit, 1), round(achieved / limit, 4))


def markdown(rows: list[ThroughputRow], threads: int) -> str:
    lines = [f"train step = forward + loss + backward + Adam; {threads} thread(s); share = 3 x forward FLOPs "
             f"per step / the torch.mm limit of the setting's precision", "",
             "| backbone | setting | input | batch | step median / p95 | train frames/s | GFLOP/frame (fwd) | "
             "achieved GFLOP/s | limit GFLOP/s | share |", "|---|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r.backbone} | {r.setting} | {r.input_size} | {r.batch} | {r.step_ms_median:.0f} / "
                     f"{r.step_ms_p95:.0f} ms | {r.train_frames_per_s:.0f} | {r.forward_gflop_per_frame:.3f} | "
                     f"{r.achieved_gflops:.0f} | {r.limit_gflops:.0f} | {100 * r.share_of_limit:.1f} % |")
    return "\n".join(lines)


@click.command("train_throughput", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--backbones", default="mobilenetv3_small_050,resnet18", show_default=True,
              help="Comma-separated timm backbone names.")
@click.option("--settings", default=",".join(SETTINGS), show_default=True, help=f"Comma-separated, of {', '.join(SETTINGS)}.")
@click.option("--size", help="Input size WxH (default: the tiny preset's input).")
@click.option("--clips", type=click.IntRange(min=1), default=4, show_default=True, help="Clips per step.")
@click.option("--steps", type=click.IntRange(min=1), default=5, show_default=True, help="Measured steps per setting.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch threads (default: all cores).")
@click.option("--out", type=click.Path(dir_okay=False), help="Also write the rows as JSON here.")
def main(backbones, settings, size, clips, steps, threads, out):
    """Train frames/s per backbone and setting, and the share of the machine's limit."""
    threads = threads or usable_cores()
    torch.set_num_threads(threads)
    from fhtp.train.allocator import keep_freed_memory

    keep_freed_memory()  # as fhtp-train's fit does, so the steps measured are the steps trained
    if size is None:
        from fhtp.models.config import preset_config

        tiny = preset_config("tiny")
        width, height = tiny.input_width, tiny.input_height
    else:
        try:
            width, height = (int(v) for v in size.lower().split("x"))
        except ValueError:
            raise click.BadParameter(f"{size!r}: expected WxH, e.g. 256x144", param_hint="--size") from None
    wanted = [s.strip() for s in settings.split(",") if s.strip()]
    bad = [s for s in wanted if s not in SETTINGS]
    if bad:
        raise click.BadParameter(f"{', '.join(bad)}: not one of {', '.join(SETTINGS)}", param_hint="--settings")
    import timm

    names = [b.strip() for b in backbones.split(",") if b.strip()]
    unknown = [b for b in names if not timm.is_model(b)]
    if unknown:
        raise click.BadParameter(f"{', '.join(unknown)}: not a timm model name", param_hint="--backbones")
    from fhtp.train.loop import cpu_has_bf16

    bf16 = [s for s in wanted if _precision(s) == "bf16"]
    if bf16 and not cpu_has_bf16():
        click.echo(f"note: this CPU has no bfloat16 instructions (AVX512-BF16 or AMX), so fhtp-train's --amp trains "
                   f"in float32 here; skipping {', '.join(bf16)}", err=True)
        wanted = [s for s in wanted if s not in bf16]
        if not wanted:
            raise click.BadParameter("only bfloat16 settings, and this CPU has no bfloat16 instructions: add fp32 or "
                                     "fp32-cl", param_hint="--settings")
    precisions = tuple(dict.fromkeys(_precision(s) for s in wanted))
    limits = matmul_limits_gflops(precisions=precisions)
    click.echo(f"limits ({threads} threads): " + ", ".join(f"{p} {limits[p]:.0f} GFLOP/s" for p in precisions),
               err=True)
    rows = []
    for backbone in names:
        for setting in wanted:
            row = measure_setting(backbone, setting, width, height, clips, steps, limits)
            click.echo(f"{backbone} {setting}: {row.train_frames_per_s:.0f} train frames/s "
                       f"({100 * row.share_of_limit:.1f} % of the {_precision(setting)} limit)", err=True)
            rows.append(row)
    click.echo(markdown(rows, threads))
    if out:
        Path(out).write_text(json.dumps({"threads": threads, "limits_gflops": limits,
                                         "rows": [asdict(r) for r in rows]}, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    sys.exit(main())
