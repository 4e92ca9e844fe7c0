"""The training objective (paper eq. 1, 2, 4, 5):

    L_total = λ_act L_act + mean over real frames of (λ_pose L_pose + λ_obj L_obj + λ_type L_type)
    L_pose  = L1 on the raw 2D joints (u, v) + λ_depth L1 on the raw depth s

Padded frames carry no loss, and neither does any label marked unknown (-1 for classes,
joints_valid False for hands): unknown is ignored, never read as class 0.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from fhtp.models.config import FHTPConfig
from fhtp.models.pose import raw_from_2d_depth


def fhtp_loss(outputs: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], cfg: FHTPConfig) -> dict[str, torch.Tensor]:
    """outputs: FHTP.forward's dict; batch: a collated clip batch (see fhtp.train data docs).

    Returns the weighted "total" and each unweighted term ("action", "pose2d", "depth",
    "object", "hand_type"), each a scalar tensor.
    """
    valid = batch["valid"]  # (B, K) bool
    B, K = valid.shape
    losses: dict[str, torch.Tensor] = {}

    losses["action"] = _masked_cross_entropy(outputs["action_logits"], batch["action"])

    # Pose: per hand, only real frames where that hand is annotated.
    target = raw_from_2d_depth(batch["joints2d"], batch["joints3d"][..., 2], batch["intrinsics"][:, None], cfg)
    joint_mask = supervised_joints(batch, cfg.num_joints).float()  # (B, K, J)
    err = (outputs["pose_raw"] - target).abs()  # (B, K, J, 3)
    denom = joint_mask.sum().clamp(min=1.0)
    losses["pose2d"] = (err[..., :2].sum(-1) * joint_mask).sum() / denom / 2.0
    losses["depth"] = (err[..., 2] * joint_mask).sum() / denom

    objects = torch.where(valid, batch["object"], torch.full_like(batch["object"], -1))
    losses["object"] = _masked_cross_entropy(outputs["object_logits"].flatten(0, 1), objects.flatten())

    if cfg.has_hand_type_head:
        types = batch["hand_type"][:, :, -cfg.num_typed_hands:]  # right hand alone when right-only
        types = torch.where(valid[:, :, None], types, torch.full_like(types, -1))
        losses["hand_type"] = _masked_cross_entropy(outputs["hand_type_logits"].flatten(0, 2), types.flatten())
    else:
        losses["hand_type"] = outputs["action_logits"].new_zeros(())

    losses["total"] = (cfg.lambda_action * losses["action"]
                       + cfg.lambda_pose * (losses["pose2d"] + cfg.lambda_depth * losses["depth"])
                       + cfg.lambda_object * losses["object"]
                       + cfg.lambda_hand_type * losses["hand_type"])
    return losses


def supervised_joints(batch: dict[str, torch.Tensor], num_joints: int) -> torch.Tensor:
    """(B, K, J) bool: the joints that carry a pose loss, those of annotated hands on real frames."""
    hands = batch["joints_valid"].shape[-1]
    return (batch["joints_valid"] & batch["valid"][..., None]).repeat_interleave(num_joints // hands, dim=-1)


def _masked_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy over targets != -1; zero (with a gradient path) when there are none."""
    keep = target >= 0
    if not bool(keep.any()):
        return logits.sum() * 0.0
    return F.cross_entropy(logits[keep].float(), target[keep])
