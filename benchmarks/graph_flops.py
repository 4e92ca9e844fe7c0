"""The work in each graph, for the report's shares of the machine limit: FLOPs per call
(2 per multiply-accumulate; the same count is the INT8 graph's OPs) and parameters.

The exporter counts them once, into the manifest's `cost` section (export/flop_count.py:
`{graph: {"flops", "macs", "params", "per"}}`, per unit of the batch axis); that is what
is read here. Only a bundle without the section (an older export) is counted again, with
the exporter's own counter on a model of the bundle's config (the count depends on shapes,
not weight values), which needs torch. Only matrix products and convolutions are counted,
which is the work the FMA / dot-product limit bounds; elementwise ops, softmax and
normalisation are not.
"""
from __future__ import annotations

from fhtp.runtime.graph_spec import GRAPHS_BY_NAME


def _positive(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0 else None


def costs_from_manifest(cost: dict) -> dict[str, dict] | None:
    """Per-graph {"flops", "params"} from a manifest's cost section, or None when it does not
    give FLOPs for all three graphs."""
    out: dict[str, dict] = {}
    for name in GRAPHS_BY_NAME:
        entry = cost.get(name) if isinstance(cost, dict) else None
        flops = _positive(entry.get("flops")) if isinstance(entry, dict) else None
        if flops is None:
            return None
        out[name] = {"flops": flops, "params": _positive(entry.get("params"))}
    return out


def bench_costs(manifest, model=None) -> dict:
    """The report's cost section: per graph {"flops", "params", "call"} and where the counts came from."""
    found = costs_from_manifest(manifest.cost or {})
    if found is not None:
        source = "manifest (counted at export)"
    elif model is not None:
        from fhtp.export.flop_count import count_costs

        found = costs_from_manifest(count_costs(model))
        source = "counted by fhtp-bench with the exporter's counter (the manifest has no cost section)"
    else:
        return {"graphs": {}, "source": None,
                "skipped": "the manifest has no cost section and torch is not installed to count FLOPs"}
    for name, entry in found.items():
        entry["call"] = GRAPHS_BY_NAME[name].unit_description
    return {"graphs": found, "source": source}
