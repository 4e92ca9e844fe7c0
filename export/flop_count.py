"""What each graph costs: FLOPs, MACs and parameters, counted at export time into the
manifest's `cost` section, `{graph: {"flops", "macs", "params", "per"}}` (the one place
fhtp counts them; fhtp-bench reads them back, benchmarks/graph_flops.py).

FLOPs are torch's FlopCounterMode count (2 per multiply-accumulate of every matmul and
convolution; element-wise work is not counted), per unit of the graph's batch axis
(`GraphSpec.unit`): one frame for the encoder, one segment of k frames for the local
graph, one clip of K tokens for the global graph. fhtp-bench divides them by a measured peak.
"""
from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode

from fhtp.models.network import FHTP
from fhtp.runtime.graph_spec import GRAPHS

from .graph_export import WRAPPERS, trace_inputs


def graph_parameters(model: FHTP) -> dict[str, int]:
    """Parameter counts per graph: the encoder, the global transformer with its action token and
    classifier, and the local graph everything else (transformer, heads, fusion)."""
    def count(modules) -> int:
        return sum(p.numel() for m in modules for p in (m.parameters() if hasattr(m, "parameters") else [m]))

    total = count([model])
    encoder = count([model.encoder])
    global_ = count([model.global_transformer, model.action_classifier, model.action_token])
    return {"encoder": encoder, "local": total - encoder - global_, "global": global_}


@torch.no_grad()
def count_costs(model: FHTP) -> dict[str, dict]:
    """{graph: {"flops", "macs", "params", "per"}} with FLOPs for one unit of the batch axis."""
    model.eval()
    params = graph_parameters(model)
    costs = {}
    for spec in GRAPHS:
        wrapper = WRAPPERS[spec.name](model)
        counter = FlopCounterMode(display=False)
        with counter:
            wrapper(*trace_inputs(spec.name, model, batch=1))
        flops = int(counter.get_total_flops())
        costs[spec.name] = {"flops": flops, "macs": flops // 2, "params": params[spec.name], "per": spec.unit}
    return costs
