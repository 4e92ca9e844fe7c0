"""The transformer used by both levels of the hierarchy: pre-norm, DETR style.

The sinusoidal positional encoding is added to queries and keys in every layer, never
to values. Attention is written out with matmuls rather than nn.MultiheadAttention so
that export has no fast path, no fused kernel and a mask that is an ordinary Where; the
parameters keep nn.MultiheadAttention's names (`self_attn.in_proj_weight`, ...) so
official HTT checkpoints map one-to-one.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def sinusoidal_encoding(length: int, dim: int) -> torch.Tensor:
    """(length, dim): pe[p, 2i] = sin(p / 10000^(2i/dim)), pe[p, 2i+1] = cos(...)."""
    position = torch.arange(length, dtype=torch.float32).unsqueeze(1)
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(length, dim)
    pe[:, 0::2] = torch.sin(position * div)
    pe[:, 1::2] = torch.cos(position * div[: dim // 2])
    return pe


class SelfAttention(nn.Module):
    def __init__(self, d_model: int, num_heads: int, dropout: float):
        super().__init__()
        self.num_heads = num_heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        self.dropout = nn.Dropout(dropout)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, qk: torch.Tensor, v: torch.Tensor, key_valid: torch.Tensor) -> torch.Tensor:
        """qk, v (B, L, D); key_valid (B, L) bool, at least one True per row -> (B, L, D)."""
        B, L, D = v.shape
        h = self.num_heads
        w_q, w_k, w_v = self.in_proj_weight.chunk(3, dim=0)
        b_q, b_k, b_v = self.in_proj_bias.chunk(3, dim=0)
        q = F.linear(qk, w_q, b_q).view(B, L, h, D // h).transpose(1, 2)  # (B, h, L, dh)
        k = F.linear(qk, w_k, b_k).view(B, L, h, D // h).transpose(1, 2)
        v = F.linear(v, w_v, b_v).view(B, L, h, D // h).transpose(1, 2)
        scores = (q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(D // h))  # (B, h, L, L)
        # A finite minimum rather than -inf: a row is never fully masked (callers keep one
        # key valid), and finite values keep fp16 and exported graphs free of NaN.
        scores = scores.masked_fill(~key_valid[:, None, None, :], torch.finfo(scores.dtype).min)
        attn = self.dropout(scores.softmax(dim=-1))
        out = (attn @ v).transpose(1, 2).reshape(B, L, D)
        return self.out_proj(out)


class EncoderLayer(nn.Module):
    """x += Attn(q=k=LN(x)+pos, v=LN(x)); x += FFN(LN(x))."""

    def __init__(self, d_model: int, num_heads: int, ff_dim: int, dropout: float):
        super().__init__()
        self.self_attn = SelfAttention(d_model, num_heads, dropout)
        self.linear1 = nn.Linear(d_model, ff_dim)
        self.linear2 = nn.Linear(ff_dim, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, pos: torch.Tensor, key_valid: torch.Tensor) -> torch.Tensor:
        y = self.norm1(x)
        x = x + self.dropout1(self.self_attn(y + pos, y, key_valid))
        y = self.norm2(x)
        x = x + self.dropout2(self.linear2(self.dropout(F.relu(self.linear1(y)))))
        return x


class TransformerEncoder(nn.Module):
    """A stack of pre-norm layers with a final LayerNorm and a fixed sinusoidal encoding."""

    def __init__(self, d_model: int, num_heads: int, ff_dim: int, num_layers: int, dropout: float, max_len: int):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(d_model, num_heads, ff_dim, dropout) for _ in range(num_layers))
        self.norm = nn.LayerNorm(d_model)
        # Recomputable, so not saved with the weights.
        self.register_buffer("pos", sinusoidal_encoding(max_len, d_model), persistent=False)

    def forward(self, x: torch.Tensor, key_valid: torch.Tensor) -> torch.Tensor:
        """x (B, L, D), key_valid (B, L) bool -> (B, L, D). Outputs at invalid positions are meaningless."""
        pos = self.pos[: x.shape[1]].unsqueeze(0)  # (1, L, D)
        for layer in self.layers:
            x = layer(x, pos, key_valid)
        return self.norm(x)
