"""The work in each graph: FLOPs per call (2 per multiply-accumulate; the same count is
the INT8 graph's OPs) and parameters.

The exporter stores these in manifest["cost"] at export time; that is the first source.
Where a bundle lacks them, they are counted here with torch.utils.flop_counter on a model
of the bundle's config (the count depends on shapes, not weight values). Only matrix
products and convolutions are counted, which is the work the FMA / dot-product limit
bounds; elementwise ops, softmax and normalisation are not.
"""
from __future__ import annotations

from typing import Any

GRAPH_CALLS = {  # what one call of each graph computes, at batch 1
    "encoder": "1 frame",
    "local": "1 segment of k frames",
    "global": "1 window of K tokens",
}


def _number(entry: Any, *keys: str) -> float | None:
    if isinstance(entry, dict):
        for key in keys:
            value = entry.get(key)
            if isinstance(value, (int, float)) and value > 0:
                return float(value)
    return None


def costs_from_manifest(cost: dict) -> dict[str, dict] | None:
    """Per-graph {"flops", "params"} from a manifest's cost section, or None when it does
    not give FLOPs for all three graphs. Accepts "flops" or "macs" (x2) per graph, at
    batch 1, optionally under a "graphs" key."""
    graphs = cost.get("graphs", cost) if isinstance(cost, dict) else {}
    out: dict[str, dict] = {}
    for name in GRAPH_CALLS:
        entry = graphs.get(name)
        flops = _number(entry, "flops", "flops_per_call")
        if flops is None:
            macs = _number(entry, "macs", "macs_per_call")
            flops = 2 * macs if macs is not None else None
        if flops is None:
            return None
        out[name] = {"flops": flops, "params": _number(entry, "params", "parameters")}
    return out


def count_costs(model) -> dict[str, dict]:
    """Count FLOPs of encode (1 frame), local_step (1 segment) and global_step (1 window)
    of an FHTP model with torch's FLOP counter."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    cfg = model.cfg
    k, K, D = cfg.segment_length, cfg.clip_length, cfg.d_model
    frames = torch.zeros(1, cfg.input_height, cfg.input_width, 3, dtype=torch.uint8)
    intrinsics = torch.eye(3)[None]
    calls = {
        "encoder": lambda: model.encode(frames),
        "local": lambda: model.local_step(torch.zeros(1, k, D), torch.ones(1, k, dtype=torch.bool), intrinsics),
        "global": lambda: model.global_step(torch.zeros(1, K, D), torch.ones(1, K, dtype=torch.bool)),
    }
    encoder_params = sum(p.numel() for p in model.encoder.parameters())
    global_params = (sum(p.numel() for p in model.global_transformer.parameters())
                     + sum(p.numel() for p in model.action_classifier.parameters()) + model.action_token.numel())
    total = sum(p.numel() for p in model.parameters())
    params = {"encoder": encoder_params, "global": global_params, "local": total - encoder_params - global_params}
    out = {}
    with torch.no_grad():
        for name, fn in calls.items():
            counter = FlopCounterMode(display=False)
            with counter:
                fn()
            out[name] = {"flops": float(counter.get_total_flops()), "params": float(params[name])}
    return out


def graph_costs(manifest, model=None) -> dict:
    """The cost section: per graph {"flops", "params", "call"} and where the counts came from."""
    found = costs_from_manifest(manifest.cost or {})
    if found is not None:
        source = "manifest (counted at export)"
    elif model is not None:
        found = count_costs(model)
        source = "counted by fhtp-bench with torch.utils.flop_counter (the manifest has no cost section)"
    else:
        return {"graphs": {}, "source": None,
                "skipped": "the manifest has no cost section and torch is not installed to count FLOPs"}
    for name, entry in found.items():
        entry["call"] = GRAPH_CALLS[name]
    return {"graphs": found, "source": source}
