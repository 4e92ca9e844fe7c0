"""BatchNorm whose batch statistics span every process of a run, on any device.

Under DistributedDataParallel each process normalises over its own share of the batch: with
two processes, the tiny preset's single-frame steps see 32 frames and its clip steps 2 clips
instead of 64 and 4, and both two-process demo runs lost 1.3-2.0 mm of MEPE against one
process (README, Results). torch.nn.SyncBatchNorm fixes that on GPUs only: it refuses CPU
tensors. SyncedBatchNorm2d does it with BatchNorm's own eval-mode kernels and two small
all-reduces per layer and step, one in the forward and one in the backward (through gloo or
shared memory on the CPU, NCCL on CUDA; only the CPU's are tested here):

- forward: each process's per-channel count, sum and sum of squares, all-reduced (combined in
  float64: the variance is E[x^2] - E[x]^2), then BatchNorm's fused eval-mode kernel with the
  combined mean and variance;
- backward: BatchNorm's gradient written out, its per-channel sums of dy and dy * (x - mean)
  all-reduced, so that with DDP's averaging of the parameter gradients a step of N processes
  equals one process's step over the whole batch.

It costs time: the all-reduces, and more ops per layer than BatchNorm's fused training kernel.
Through gloo, whose small all-reduce is slow on this project's 2-core machine, two processes
with it were about as fast as one, so fhtp.train.distributed.sync_batchnorm hands the layers a
shared-memory sum when every rank is on one machine (fhtp.train.shared_memory_reduce); the
measured costs are in the README's train-throughput section. fhtp-train uses it for several
processes unless --no-sync-batchnorm.

Only in training mode, and only while the process group has several ranks; otherwise the
layer is the BatchNorm2d it replaced, so evaluation on one rank and the exported graphs are
unchanged. The state-dict keys and tensors are the replaced layer's own (a checkpoint reads
as before); the running statistics are updated from the combined statistics, with the
unbiased variance, as BatchNorm2d does.
"""
from __future__ import annotations

import torch
import torch.distributed as dist
from torch import nn


class SyncedBatchNorm2d(nn.BatchNorm2d):
    """A BatchNorm2d (or timm's BatchNormAct2d: its drop and act follow) over every rank's batch."""

    def __init__(self, source: nn.BatchNorm2d, all_reduce=None):
        super().__init__(source.num_features, source.eps, source.momentum, source.affine,
                         source.track_running_stats)
        # The source's own tensors, not copies: the optimizer holds these.
        self.weight, self.bias = source.weight, source.bias
        for name in ("running_mean", "running_var", "num_batches_tracked"):
            setattr(self, name, getattr(source, name))
        self.training = source.training
        # A sum over the ranks, in place, of a float64 vector: the process group's all-reduce,
        # or a faster one for ranks of one machine (fhtp.train.shared_memory_reduce).
        self.all_reduce = all_reduce or dist.all_reduce
        for name in ("drop", "act"):  # timm's BatchNormAct2d
            if hasattr(source, name):
                self.add_module(name, getattr(source, name))

    def _synced(self) -> bool:
        return self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self._normalise(x) if self._synced() else super().forward(x)
        if hasattr(self, "drop"):
            x = self.drop(x)
        if hasattr(self, "act"):
            x = self.act(x)
        return x

    def _normalise(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4:
            raise ValueError(f"SyncedBatchNorm2d: expected a 4-D input, got {x.ndim}-D")
        update = None
        if self.track_running_stats:
            self.num_batches_tracked.add_(1)
            factor = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
            update = (self.running_mean, self.running_var, factor)
        return _SyncedBatchNorm.apply(x, self.weight, self.bias, self.eps, update, self.all_reduce)


class _SyncedBatchNorm(torch.autograd.Function):
    """Batch normalisation over every rank's batch, with the backward written out: per channel,
    the local sums of x and x^2 (forward) and of dy and dy * (x - mean) (backward) are
    all-reduced, one small all-reduce per pass."""

    @staticmethod
    def forward(ctx, x, weight, bias, eps, update, all_reduce):
        channels = x.shape[1]
        xf = x if x.dtype == torch.float32 else x.float()
        count = x.numel() // channels
        sums = torch.cat([xf.sum(dim=(0, 2, 3)), (xf * xf).sum(dim=(0, 2, 3))]).double()
        sums = torch.cat([sums, sums.new_full((1,), float(count))])
        all_reduce(sums)
        n = float(sums[-1])
        if n < 2:
            raise ValueError(f"SyncedBatchNorm2d: {int(n)} value(s) per channel over all ranks; need at least 2")
        mean = sums[:channels] / n
        # E[x^2] - E[x]^2 from float32 sums: exact enough while |mean| is not far above the
        # standard deviation, as after a convolution.
        var = (sums[channels:2 * channels] / n - mean * mean).clamp_min(0)
        if update is not None:
            running_mean, running_var, factor = update
            running_mean.mul_(1 - factor).add_(mean.to(running_mean.dtype), alpha=factor)
            running_var.mul_(1 - factor).add_((var * (n / (n - 1))).to(running_var.dtype), alpha=factor)
        mean = mean.float()
        w = torch.ones_like(mean) if weight is None else weight.detach().float()
        b = torch.zeros_like(mean) if bias is None else bias.detach().float()
        # The eval-mode kernel with the combined statistics: one fused pass (in float32: a bf16
        # or fp16 input comes from autocast, which runs BatchNorm in float32 too).
        y = torch.batch_norm(xf, w, b, mean, var.float(), False, 0.0, eps, False).to(x.dtype)
        ctx.save_for_backward(x, w, mean, var.float())
        ctx.n, ctx.eps, ctx.all_reduce, ctx.affine = n, eps, all_reduce, weight is not None
        return y

    @staticmethod
    def backward(ctx, dy):
        x, w, mean, var = ctx.saved_tensors
        channels = x.shape[1]
        shape = (1, channels, 1, 1)
        # The eval-mode kernel, given the combined statistics as its running ones, gives in one
        # pass dy * w * invstd and this rank's sums of dy * (x - mean) * invstd and of dy.
        xf = x if x.dtype == torch.float32 else x.float()
        dx, grad_weight, grad_bias = torch.ops.aten.native_batch_norm_backward(
            dy if dy.dtype == torch.float32 else dy.float(), xf, w, mean, var, None, None, False, ctx.eps,
            [True, True, True])
        invstd = torch.rsqrt(var + ctx.eps)
        both = torch.cat([grad_bias.float(), grad_weight.float()]).double()
        ctx.all_reduce(both)
        mean_dy = (both[:channels] / ctx.n).float()
        mean_dy_xhat = (both[channels:] / ctx.n).float()
        # dx = w * invstd * (dy - mean(dy) - (x - mean) * invstd * mean(dy * xhat)): the kernel
        # gave the first term; the statistics' terms are x * b + c per channel.
        a = w * invstd
        b = -a * invstd * mean_dy_xhat
        c = -a * mean_dy - b * mean
        dx.addcmul_(xf, b.view(shape)).add_(c.view(shape))
        if not ctx.affine:
            grad_weight = grad_bias = None
        # The weight's and bias's gradients are this rank's own sums: DDP averages them.
        return dx.to(dy.dtype), grad_weight, grad_bias, None, None, None


def convert_to_synced_batchnorm(module: nn.Module, all_reduce=None) -> nn.Module:
    """Replace every BatchNorm2d inside module (timm's BatchNormAct2d included) by a
    SyncedBatchNorm2d sharing its tensors; returns module (or its replacement if it is one).
    all_reduce: the in-place sum over the ranks to use (default: dist.all_reduce)."""
    if isinstance(module, nn.BatchNorm2d) and not isinstance(module, SyncedBatchNorm2d):
        return SyncedBatchNorm2d(module, all_reduce)
    for name, child in module.named_children():
        replaced = convert_to_synced_batchnorm(child, all_reduce)
        if replaced is not child:
            setattr(module, name, replaced)
    return module


def count_synced(module: nn.Module) -> int:
    return sum(isinstance(m, SyncedBatchNorm2d) for m in module.modules())

