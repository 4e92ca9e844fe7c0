"""Helpers shared by test modules (importable: pyproject puts tests/ on the path)."""
from __future__ import annotations


def small_config(num_hands: int = 1, **overrides):
    """The tiny preset shrunk further so a forward pass takes milliseconds."""
    from fhtp.models.config import preset_config

    base = dict(input_width=64, input_height=48, d_model=32, num_heads=2, ff_dim=64,
                segment_length=4, clip_length=8, num_hands=num_hands, num_objects=5, num_actions=6,
                text_encoder="onehot", text_dim=31, pose_scale_px=16.0, dropout=0.0)
    base.update(overrides)
    return preset_config("tiny", **base)
