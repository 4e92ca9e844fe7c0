"""FHTP: the whole network, in the three pieces that export splits it into.

    frames (B, K, H, W, 3) uint8
      └─ encode ──────────── F_I (B·K, D)                      per frame
      └─ local_step ──────── per segment of k frames:
           F_H = local transformer(F_I)                          (B·S, k, D)
           pose head ─ raw (u, v, s) ─ 2D pixels, depth, 3D camera-space joints
           object head, hand-type head (on F_H, or on F_I when hand_type_input=image)
           token F_agg = fusion[F_H ⊕ F_P ⊕ F_O ⊕ F_T]         (B·S, k, D)
      └─ global_step ─────── [action token, K tokens] ─ action logits (B, A)

The forward returns predictions only; losses live in fhtp.train.
"""
from __future__ import annotations

import torch
from torch import nn

from .backbone import FrameEncoder
from .config import FHTPConfig
from .pose import decode_joints
from .transformer import TransformerEncoder


def random_text_table(num_types: int, dim: int, seed: int = 0) -> torch.Tensor:
    """Unit-norm random rows: the table of a random-init model (benchmarks, tests)."""
    g = torch.Generator().manual_seed(seed)
    table = torch.randn(num_types, dim, generator=g)
    return table / table.norm(dim=1, keepdim=True)


class FHTP(nn.Module):
    def __init__(self, cfg: FHTPConfig, text_table: torch.Tensor | None = None, text_table_source: str | None = None):
        """text_table (T, E): the hand-type embeddings (text mode); None gives random rows, to be
        overwritten by loaded weights. text_table_source names the encoder that made it."""
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        d, J, T, Hn = cfg.d_model, cfg.num_joints, cfg.num_hand_types, cfg.num_typed_hands

        # One value for all channels (HTT's 0.5 / 1.0) is kept as a scalar: the same numbers, but an
        # exported graph then normalises with scalar ops, which stay fast when ONNX Runtime moves
        # the INT8 encoder to channels-last (a per-channel (1, 3, 1, 1) broadcast there costs ~10 ms).
        for name, values in (("input_mean", cfg.input_mean), ("input_std", cfg.input_std)):
            t = torch.tensor(values[0]) if len(set(values)) == 1 else torch.tensor(values).view(1, 3, 1, 1)
            self.register_buffer(name, t, persistent=False)
        self.encoder = FrameEncoder(cfg)

        self.local_transformer = TransformerEncoder(d, cfg.num_heads, cfg.ff_dim, cfg.local_layers,
                                                    cfg.dropout, max_len=cfg.segment_length)
        self.pose_head = nn.Sequential(nn.Linear(d, d), nn.LeakyReLU(), nn.Linear(d, d), nn.LeakyReLU(),
                                       nn.Linear(d, J * 3))
        self.object_embed = nn.Linear(d, d)
        self.object_classifier = nn.Linear(d, cfg.num_objects)
        self.hand_type_classifier = nn.Linear(d, Hn * T) if cfg.has_hand_type_head else None

        fusion_width = d * len(cfg.global_cues)
        self.pose_to_token = nn.Linear(J * 2, d) if "pose" in cfg.global_cues else None
        self.object_to_token = nn.Linear(cfg.num_objects, d) if "object" in cfg.global_cues else None
        self.hand_type_to_token = None
        if cfg.hand_type_feature == "text":
            if text_table is None:
                text_table = random_text_table(T, cfg.text_dim)
            if tuple(text_table.shape) != (T, cfg.text_dim):
                raise ValueError(f"text table has shape {tuple(text_table.shape)}, config wants ({T}, {cfg.text_dim})")
            self.register_buffer("hand_type_text_table", text_table.detach().clone().float())
            self.hand_type_to_token = nn.Linear(cfg.text_dim, d)
            fusion_width += d * Hn
        elif cfg.hand_type_feature == "probs":
            self.hand_type_to_token = nn.Linear(T, d)
            fusion_width += d * Hn
        self.text_table_source = (text_table_source or "random") if cfg.hand_type_feature == "text" else None
        self.fusion = nn.Linear(fusion_width, d)

        self.action_token = nn.Parameter(torch.zeros(1, 1, d))
        nn.init.normal_(self.action_token, std=0.02)
        self.global_transformer = TransformerEncoder(d, cfg.num_heads, cfg.ff_dim, cfg.global_layers,
                                                     cfg.dropout, max_len=cfg.clip_length + 1)
        self.action_classifier = nn.Linear(d, cfg.num_actions)

    # ------------------------------------------------------------------ stage 1
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 frames (N, H, W, 3) in cfg.color_order -> F_I (N, D). Normalisation is part of the model."""
        x = frames.permute(0, 3, 1, 2).float() / 255.0  # a division, bit-exact with HTT's to_tensor
        x = (x - self.input_mean) / self.input_std
        return self.encoder(x)

    # ------------------------------------------------------------------ stage 2
    def local_step(self, features: torch.Tensor, valid: torch.Tensor, intrinsics: torch.Tensor) -> dict[str, torch.Tensor]:
        """One batch of segments.

        features (B, k, D) F_I; valid (B, k) bool; intrinsics (B, 3, 3) at the input size.
        Returns pose_raw (B, k, J, 3), joints2d (B, k, J, 2) input px, depth_m (B, k, J),
        joints3d (B, k, J, 3) m, object_logits (B, k, O), hand_type_logits (B, k, Hn, T)
        when the model has a hand-type head, and token F_agg (B, k, D).
        """
        cfg = self.cfg
        B, k, _ = features.shape
        # The first frame of a segment is always attended to, so no row is fully masked;
        # padding only ever follows real frames.
        key_valid = torch.cat([torch.ones_like(valid[:, :1]), valid[:, 1:]], dim=1)
        f_h = self.local_transformer(features, key_valid)  # (B, k, D)

        pose_raw = self.pose_head(f_h).view(B, k, cfg.num_joints, 3)
        out = decode_joints(pose_raw, intrinsics[:, None], cfg)
        out["pose_raw"] = pose_raw
        object_logits = self.object_classifier(self.object_embed(f_h))
        out["object_logits"] = object_logits

        cues = []
        if "hand_feature" in cfg.global_cues:
            cues.append(f_h)
        if self.pose_to_token is not None:
            cues.append(self.pose_to_token(pose_raw[..., :2].flatten(2)))
        if self.object_to_token is not None:
            cues.append(self.object_to_token(object_logits.softmax(dim=-1)))
        if self.hand_type_classifier is not None:
            source = features if cfg.hand_type_input == "image" else f_h
            logits = self.hand_type_classifier(source).view(B, k, cfg.num_typed_hands, cfg.num_hand_types)
            out["hand_type_logits"] = logits
            if cfg.hand_type_feature == "text":
                # The prior: the text embedding of the predicted type, a Gather on the table.
                # (embedding, not indexing: both ONNX exporters then emit a plain Gather on the table)
                embedding = nn.functional.embedding(logits.argmax(dim=-1), self.hand_type_text_table)  # (B, k, Hn, E)
                cues.append(self.hand_type_to_token(embedding).flatten(2))
            elif cfg.hand_type_feature == "probs":
                cues.append(self.hand_type_to_token(logits.softmax(dim=-1)).flatten(2))
        out["token"] = self.fusion(torch.cat(cues, dim=-1))
        return out

    # ------------------------------------------------------------------ stage 3
    def global_step(self, tokens: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """tokens (B, K, D), valid (B, K) bool with valid[:, 0] True -> action logits (B, A)."""
        B = tokens.shape[0]
        x = torch.cat([self.action_token.expand(B, -1, -1), tokens], dim=1)
        key_valid = torch.cat([torch.ones_like(valid[:, :1]), valid], dim=1)  # the action token is never masked
        return self.action_classifier(self.global_transformer(x, key_valid)[:, 0])

    # ------------------------------------------------------------------ whole clip
    def forward(self, frames: torch.Tensor, valid: torch.Tensor, intrinsics: torch.Tensor,
                segment_length: int | None = None) -> dict[str, torch.Tensor]:
        """frames (B, K, H, W, 3) uint8; valid (B, K) bool, padding only at the end; intrinsics (B, 3, 3).

        Returns the local outputs with the segment axis merged back, (B, K, ...), plus
        action_logits (B, A). segment_length: frames per local segment (default k); training's
        single-frame stage passes 1, so each frame goes through the local graph alone.
        """
        cfg = self.cfg
        B, K = valid.shape
        k = segment_length or cfg.segment_length
        if K % k:
            raise ValueError(f"clip of {K} frames is not a whole number of {k}-frame segments")
        S = K // k
        features = self.encode(frames.flatten(0, 1)).view(B * S, k, cfg.d_model)
        local = self.local_step(features, valid.reshape(B * S, k), intrinsics.repeat_interleave(S, dim=0))
        out = {name: value.reshape(B, K, *value.shape[2:]) for name, value in local.items()}
        out["features"] = features.reshape(B, K, cfg.d_model)
        out["action_logits"] = self.global_step(out["token"], valid)
        return out
