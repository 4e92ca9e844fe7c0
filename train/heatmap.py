"""A training-only auxiliary head: 2D joint heatmaps on the backbone's stride-16 feature map.

The exported pose comes from pooled features through the transformer and the pose head;
this head adds a supervision that keeps the image's layout: from the feature map of the
backbone stage at stride 16, a small convolution predicts one map per joint, upsampled 2x,
and a spatial softmax over it is pulled towards a Gaussian around the true 2D joint. The
backbone has to find the hand to lower it, and the pooled features then carry where it is.

The head is not part of FHTP: its weights live in the training state
(last.state.safetensors) alone, so checkpoints, fhtp-export and the exported graphs never
see it. Joints outside the frame, of an unannotated hand or on padded frames carry no loss.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fhtp.models.backbone import stage_at_stride
from fhtp.models.config import ConfigError
from fhtp.models.network import FHTP

from .losses import supervised_joints

STRIDE = 16
UPSAMPLE = 2
SIGMA_CELLS = 1.0  # the target Gaussian's sigma, in cells of the upsampled map (stride 8)
WIDTH = 64


class JointHeatmapHead(nn.Module):
    """The head for one model; `attach` starts capturing the tap's output in training mode."""

    def __init__(self, model: FHTP):
        super().__init__()
        stage = stage_at_stride(model.encoder.backbone, STRIDE)
        if stage is None:
            raise ConfigError(f"training setting heatmap_weight: backbone {model.cfg.backbone} has no stage at "
                              f"stride {STRIDE} for the heatmap head; set heatmap_weight=0")
        tap = stage[1]
        self.tap = tap["module"]
        self.num_joints = model.cfg.num_joints
        self.net = nn.Sequential(nn.Conv2d(tap["num_chs"], WIDTH, 3, padding=1), nn.BatchNorm2d(WIDTH),
                                 nn.ReLU(), nn.Conv2d(WIDTH, self.num_joints, 1))
        self._captured: torch.Tensor | None = None
        self._handle = None

    def attach(self, model: FHTP) -> "JointHeatmapHead":
        """Capture the tap's output of `model` (after any copy of it, e.g. the EMA's, was made)."""
        self.detach()
        self._handle = model.encoder.backbone.get_submodule(self.tap).register_forward_hook(self._capture)
        return self

    def detach(self) -> None:
        if self._handle is not None:
            self._handle.remove()
            self._handle = None

    def _capture(self, module: nn.Module, inputs, output: torch.Tensor) -> None:
        if module.training:
            self._captured = output

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The mean over supervised joints of KL(target || softmax(map)) for the forward just run.

        batch: the collated clip batch the forward saw (frames (B, K, H, W, 3), joints2d
        (B, K, J, 2) input pixels, joints_valid (B, K, hands), valid (B, K)).
        """
        fmap, self._captured = self._captured, None
        if fmap is None:
            raise RuntimeError("heatmap head: no feature map captured (attach() it and run a training forward first)")
        B, K, H, W, _ = batch["frames"].shape
        J = self.num_joints
        logits = self.net(fmap.float())  # (B*K, J, h, w)
        logits = F.interpolate(logits, scale_factor=UPSAMPLE, mode="bilinear", align_corners=False)
        h, w = logits.shape[-2:]
        joints = batch["joints2d"].reshape(B * K, J, 2).float()
        # Cell centres of the upsampled map, in input pixels.
        ys = (torch.arange(h, device=logits.device, dtype=torch.float32) + 0.5) * (H / h)
        xs = (torch.arange(w, device=logits.device, dtype=torch.float32) + 0.5) * (W / w)
        sigma_px = SIGMA_CELLS * 0.5 * (H / h + W / w)
        gx = torch.exp(-0.5 * ((xs[None, None, :] - joints[..., :1]) / sigma_px) ** 2)  # (N, J, w)
        gy = torch.exp(-0.5 * ((ys[None, None, :] - joints[..., 1:]) / sigma_px) ** 2)  # (N, J, h)
        target = gy[..., :, None] * gx[..., None, :]  # (N, J, h, w)
        target = target / target.flatten(2).sum(-1).clamp(min=1e-12)[..., None, None]

        mask = supervised_joints(batch, J).reshape(B * K, J)
        inside = (joints[..., 0] >= 0) & (joints[..., 0] < W) & (joints[..., 1] >= 0) & (joints[..., 1] < H)
        mask = (mask & inside).float()
        log_p = F.log_softmax(logits.flatten(2), dim=-1)  # (N, J, h*w)
        t = target.flatten(2)
        kl = (t * (torch.log(t.clamp(min=1e-12)) - log_p)).sum(-1)  # (N, J)
        return (kl * mask).sum() / mask.sum().clamp(min=1.0)
