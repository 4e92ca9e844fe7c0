"""Loading a state dict with every missing, unexpected and mis-shaped key named."""
from __future__ import annotations

import torch


def load_state_exactly(model: torch.nn.Module, state: dict[str, torch.Tensor], context: str,
                       error: type[Exception]) -> None:
    """load_state_dict(strict=True), raising error("<context>: ...") in one line that names
    every kind of mismatch with examples."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    mismatched = [f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}" for k in sorted(set(own) & set(state))
                  if tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or mismatched:
        parts = []
        if mismatched:
            parts.append(f"{len(mismatched)} shape mismatch(es), e.g. {'; '.join(mismatched[:3])}")
        if missing:
            parts.append(f"{len(missing)} missing key(s), e.g. {', '.join(missing[:3])}")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected key(s), e.g. {', '.join(unexpected[:3])}")
        raise error(f"{context}: {'; '.join(parts)}")
    model.load_state_dict(state, strict=True)
