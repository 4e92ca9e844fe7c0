"""fhtp_loss on constructed outputs: what is masked and what is not.

(Padded frames and unknown object / hand-type labels are covered in test_network.py.)"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from support import small_config

from fhtp.train.losses import fhtp_loss


def outputs_and_batch(cfg, B=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    K, J, T = cfg.clip_length, cfg.num_joints, cfg.num_hand_types
    outputs = {
        "action_logits": torch.randn(B, cfg.num_actions, generator=g),
        "pose_raw": torch.randn(B, K, J, 3, generator=g),
        "object_logits": torch.randn(B, K, cfg.num_objects, generator=g),
        "hand_type_logits": torch.randn(B, K, cfg.num_typed_hands, T, generator=g),
    }
    W, H = cfg.input_size
    intr = torch.tensor([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]]).expand(B, 3, 3).clone()
    joints3d = torch.stack([torch.rand(B, K, J, generator=g) * 0.1 - 0.05, torch.rand(B, K, J, generator=g) * 0.1 - 0.05,
                            0.3 + torch.rand(B, K, J, generator=g) * 0.2], dim=-1)
    batch = {
        "valid": torch.ones(B, K, dtype=torch.bool), "intrinsics": intr, "joints3d": joints3d,
        "joints2d": joints3d[..., :2] * 100.0 / joints3d[..., 2:] + torch.tensor([W / 2, H / 2]),
        "joints_valid": torch.ones(B, K, cfg.num_hands, dtype=torch.bool),
        "object": torch.randint(0, cfg.num_objects, (B, K), generator=g),
        "hand_type": torch.randint(0, T, (B, K, cfg.num_hands), generator=g),
        "action": torch.randint(0, cfg.num_actions, (B,), generator=g),
    }
    return outputs, batch


def test_an_unknown_action_label_is_ignored():
    cfg = small_config()
    outputs, batch = outputs_and_batch(cfg)
    batch["action"][1] = -1
    expected = F.cross_entropy(outputs["action_logits"][[0, 2]], batch["action"][[0, 2]])
    torch.testing.assert_close(fhtp_loss(outputs, batch, cfg)["action"], expected)


def test_a_clip_with_no_known_label_gives_zero_loss_not_nan():
    cfg = small_config()
    outputs, batch = outputs_and_batch(cfg, B=1)
    batch["action"][:] = -1
    batch["object"][:] = -1
    batch["hand_type"][:] = -1
    losses = fhtp_loss(outputs, batch, cfg)
    for key in ("action", "object", "hand_type"):
        assert losses[key].item() == 0.0


def test_an_unannotated_hand_carries_no_pose_loss():
    cfg = small_config(num_hands=2)
    outputs, batch = outputs_and_batch(cfg)
    batch["joints_valid"][:, :, 0] = False  # the left hand is never annotated
    moved = {**batch, "joints2d": batch["joints2d"].clone(), "joints3d": batch["joints3d"].clone()}
    moved["joints2d"][:, :, :21] += 40.0
    moved["joints3d"][:, :, :21, 2] += 0.2
    a, b = fhtp_loss(outputs, batch, cfg), fhtp_loss(outputs, moved, cfg)
    torch.testing.assert_close(a["pose2d"], b["pose2d"])
    torch.testing.assert_close(a["depth"], b["depth"])


def test_right_only_hand_types_read_the_right_hands_labels():
    cfg = small_config(num_hands=2, hand_type_right_only=True)
    outputs, batch = outputs_and_batch(cfg)
    expected = F.cross_entropy(outputs["hand_type_logits"][:, :, 0].flatten(0, 1), batch["hand_type"][:, :, 1].flatten())
    torch.testing.assert_close(fhtp_loss(outputs, batch, cfg)["hand_type"], expected)
