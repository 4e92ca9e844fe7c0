"""HTT's 2.5D hand-pose parameterisation and its decoding to 3D camera-space joints.

The pose head predicts per joint a raw triple (u, v, s):
    2D pixel      x = pose_scale_px * u + W / 2,   y = pose_scale_px * v + H / 2
                  (the image centre, not the principal point, as HTT does)
    depth (m)     z = fx * s * depth_scale + depth_offset_m
                  or, with f0 = depth_offset_fx_ratio * W > 0, z = fx * (s * depth_scale + depth_offset_m / f0):
                  the same at fx = f0, and z / fx (what the image shows) depends on s alone
    3D (m)        X = (x - cx) * z / fx,   Y = (y - cy) * z / fx   (fx for both axes, as HTT)
All pixel quantities are at the model's input size; intrinsics must be scaled to it.
"""
from __future__ import annotations

import torch

from .config import FHTPConfig


def decode_joints(raw: torch.Tensor, intrinsics: torch.Tensor, cfg: FHTPConfig) -> dict[str, torch.Tensor]:
    """raw (..., J, 3) and intrinsics (..., 3, 3) broadcastable over the leading dims.

    Returns joints2d (..., J, 2) in input pixels, depth_m (..., J) and joints3d (..., J, 3) in metres.
    """
    centre = raw.new_tensor([cfg.input_width / 2.0, cfg.input_height / 2.0])
    joints2d = raw[..., :2] * cfg.pose_scale_px + centre  # (..., J, 2)
    fx = intrinsics[..., 0, 0].unsqueeze(-1)  # (..., 1)
    cx = intrinsics[..., 0, 2].unsqueeze(-1)
    cy = intrinsics[..., 1, 2].unsqueeze(-1)
    if cfg.depth_offset_fx_ratio > 0:
        depth = fx * (raw[..., 2] * cfg.depth_scale + _offset_over_focal(cfg))  # (..., J)
    else:
        depth = fx * raw[..., 2] * cfg.depth_scale + cfg.depth_offset_m
    x = (joints2d[..., 0] - cx) * depth / fx
    y = (joints2d[..., 1] - cy) * depth / fx
    joints3d = torch.stack([x, y, depth], dim=-1)
    return {"joints2d": joints2d, "depth_m": depth, "joints3d": joints3d}


def encode_joints(joints3d: torch.Tensor, intrinsics: torch.Tensor, cfg: FHTPConfig) -> torch.Tensor:
    """The inverse of `decode_joints` under its fx-for-both-axes convention: (..., J, 3) metres -> raw (u, v, s).

    Training targets take their (u, v) from the dataset's true 2D projection (which uses fy)
    and s from the depth; this function is the exact algebraic inverse used for checks.
    """
    fx = intrinsics[..., 0, 0].unsqueeze(-1)
    cx = intrinsics[..., 0, 2].unsqueeze(-1)
    cy = intrinsics[..., 1, 2].unsqueeze(-1)
    z = joints3d[..., 2]
    x = joints3d[..., 0] * fx / z + cx
    y = joints3d[..., 1] * fx / z + cy
    return raw_from_2d_depth(torch.stack([x, y], dim=-1), z, intrinsics, cfg)


def raw_from_2d_depth(joints2d: torch.Tensor, depth_m: torch.Tensor, intrinsics: torch.Tensor,
                      cfg: FHTPConfig) -> torch.Tensor:
    """2D joints (..., J, 2) in input pixels and depth (..., J) in metres -> raw (..., J, 3) targets."""
    centre = joints2d.new_tensor([cfg.input_width / 2.0, cfg.input_height / 2.0])
    fx = intrinsics[..., 0, 0].unsqueeze(-1)
    uv = (joints2d - centre) / cfg.pose_scale_px
    if cfg.depth_offset_fx_ratio > 0:
        s = (depth_m / fx - _offset_over_focal(cfg)) / cfg.depth_scale
    else:
        s = (depth_m - cfg.depth_offset_m) / (fx * cfg.depth_scale)
    return torch.cat([uv, s.unsqueeze(-1)], dim=-1)


def _offset_over_focal(cfg: FHTPConfig) -> float:
    """depth_offset_m / f0, f0 = depth_offset_fx_ratio * input_width: the offset in z / fx units."""
    return cfg.depth_offset_m / (cfg.depth_offset_fx_ratio * cfg.input_width)
