"""The PyTorch baselines (eager, CPU), timed per action update.

whole_window: what the official HTT/FHTP code implies for a live stream: every action
    update re-runs the whole window, K frames through the encoder, the local transformer
    on all K/k segments and the global transformer (FHTP.forward on one clip).
streaming: eager PyTorch with the engine's caching: each sampled frame is encoded once
    (in the engine's micro-batches), the local transformer runs once per segment, the
    global transformer once per update on the cached tokens. An update costs
    k/micro_batch encoder calls + 1 local + 1 global.
Comparing whole_window with streaming isolates what the streaming design gains;
streaming against the ORT engine isolates what ONNX Runtime (and INT8) gains.
Latency does not depend on weight values, so a random-init model of the bundle's config
stands in when no checkpoint is given.
"""
from __future__ import annotations

from dataclasses import dataclass

from .timing import Latency, TimingPlan, time_calls


def reference_model(manifest_config: dict, checkpoint: str | None = None):
    """The FHTP model to time: the checkpoint's, or a random-init model of the config
    (pretrained-weight sources switched off: nothing loads from disk or network)."""
    from fhtp.models.checkpoint import load_checkpoint, random_init_checkpoint
    from fhtp.models.config import FHTPConfig

    if checkpoint is not None:
        return load_checkpoint(checkpoint).model.eval()
    return random_init_checkpoint(FHTPConfig.from_dict(manifest_config, source="bundle config")).model


@dataclass
class ReferenceResult:
    threads: int
    k: int  # segment length
    K: int  # clip length
    micro_batch: int  # frames per encoder call
    whole_window: Latency  # one action update = one full forward of K frames
    encoder: Latency  # one call of micro_batch frames
    local: Latency  # one segment
    global_: Latency  # one window of K tokens

    @property
    def streaming_update_ms(self) -> float:
        """Median cost of one update with caching: k frames encoded, one local, one global."""
        return (self.k / self.micro_batch) * self.encoder.median_ms + self.local.median_ms + self.global_.median_ms

    def to_dict(self) -> dict:
        return {
            "threads": self.threads, "k": self.k, "K": self.K, "micro_batch": self.micro_batch,
            "whole_window_update": self.whole_window.to_dict(),
            "streaming": {"encoder_call": self.encoder.to_dict(), "local": self.local.to_dict(),
                          "global": self.global_.to_dict(),
                          "update_ms": round(self.streaming_update_ms, 3),
                          "update_formula": "k/micro_batch * encoder + local + global (medians)"},
            "whole_window_over_streaming": round(self.whole_window.median_ms / self.streaming_update_ms, 2),
        }


def bench_reference(model, threads: int, micro_batch: int, plan: TimingPlan, window_plan: TimingPlan) -> ReferenceResult:
    """Time both PyTorch baselines at `threads` intra-op threads (torch.set_num_threads)."""
    import torch

    cfg = model.cfg
    k, K, D, H, W = cfg.segment_length, cfg.clip_length, cfg.d_model, cfg.input_height, cfg.input_width
    g = torch.Generator().manual_seed(0)
    clip = torch.randint(0, 256, (1, K, H, W, 3), generator=g, dtype=torch.uint8)
    f = 0.8 * W
    intrinsics = torch.tensor([[[f, 0.0, W / 2], [0.0, f, H / 2], [0.0, 0.0, 1.0]]])
    valid = torch.ones(1, K, dtype=torch.bool)
    frames = clip[0, :micro_batch].contiguous()
    features = torch.randn(1, k, D, generator=g)
    tokens = torch.randn(1, K, D, generator=g)

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.inference_mode():
            whole = time_calls(lambda: model(clip, valid, intrinsics), window_plan)
            enc = time_calls(lambda: model.encode(frames), plan)
            loc = time_calls(lambda: model.local_step(features, valid[:, :k], intrinsics), plan)
            glo = time_calls(lambda: model.global_step(tokens, valid), plan)
    finally:
        torch.set_num_threads(previous)
    return ReferenceResult(threads, k, K, micro_batch, whole, enc, loc, glo)
