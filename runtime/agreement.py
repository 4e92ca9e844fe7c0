"""Which precision may run: its agreement with FP32, measured at export, against its bound.

The exporter measures, on generated held-out clips, how often a precision's action,
hand-type and object argmax agree with the FP32 ONNX Runtime chain and how far its 3D
joints move (`manifest.quantization["agreement"]` for ORT INT8, `manifest.engines
["openvino"]["agreement"][precision]` for OpenVINO). The runtime refuses a precision whose
figures miss the bound below, or were never measured, unless the user allows it.

Bounds:
  bf16 (OpenVINO's inference precision on the FP32 graphs): action and hand-type argmax
      agreement >= 99 %, or one decision of the sample short of all where that is more (a
      99 % bound on 36 action updates would refuse a single flip: 35 of 36 is 97.2 %),
      joints mean shift <= 1 mm (object agreement likewise).
  int8 on OpenVINO: the INT8 graphs are ORT's own; they must agree with FP32 as well as
      ORT runs them does, within INT8_MARGIN (argmax agreement at most 2 points lower, or one
      decision of the sample where that is more: 1 of 19 action updates is 5.3 points;
      joints shift at most 1 mm more). ORT INT8 itself is the reference: its figures are
      recorded and it is offered as exported, as before.
  fp32 needs no figure: it is the bundle's own precision, checked by the export's parity.
"""
from __future__ import annotations

from .bundle import Manifest

BF16_BOUNDS = {"action_agreement": 0.99, "hand_type_agreement": 0.99, "object_agreement": 0.99,
               "joints_mean_diff_mm": 1.0}
INT8_MARGIN = {"action_agreement": 0.02, "hand_type_agreement": 0.02, "object_agreement": 0.02,
               "joints_mean_diff_mm": 1.0}
_COUNTS = {"action_agreement": "action_updates", "hand_type_agreement": "frames", "object_agreement": "frames"}
_NAMES = {"action_agreement": "action", "hand_type_agreement": "hand type", "object_agreement": "object",
          "joints_mean_diff_mm": "joints mean shift"}


def agreement_bounds(manifest: Manifest, engine: str, precision: str,
                     figures: dict | None = None) -> dict[str, float] | None:
    """The bounds that `precision` on `engine` must meet (None: no figure is needed). figures:
    the precision's measured agreement, whose sample sizes set the bf16 bounds' resolution
    (None: the figures the manifest records)."""
    if precision == "bf16":
        figures = engine_agreement(manifest, engine, precision) if figures is None else figures
        bounds = dict(BF16_BOUNDS)
        for key, count_key in _COUNTS.items():
            count = (figures or {}).get(count_key) or 0
            if count:  # a bound cannot be finer than one decision of the sample
                bounds[key] = min(bounds[key], 1.0 - 1.0 / count)
        return bounds
    if precision == "int8" and engine == "openvino":
        reference = (manifest.quantization or {}).get("agreement") or {}
        bounds = {}
        for key, margin in INT8_MARGIN.items():
            if key in reference:
                value = float(reference[key])
                if key.endswith("_mm"):
                    bounds[key] = value + margin
                else:  # a flip of one decision is the resolution of an agreement figure
                    count = reference.get(_COUNTS[key]) or 0
                    bounds[key] = max(0.0, value - max(margin, 1.0 / count if count else 0.0))
        return bounds
    return None


def agreement_misses(figures: dict, bounds: dict[str, float]) -> list[str]:
    """The bounds that `figures` miss, as phrases ('hand type 97.3 % < 99.0 %')."""
    misses = []
    for key, bound in bounds.items():
        if key not in figures or figures[key] is None:
            continue
        value = float(figures[key])
        if key.endswith("_mm"):
            if value > bound + 1e-9:
                misses.append(f"{_NAMES[key]} {value:.2f} mm > {bound:.2f} mm")
        elif value < bound - 1e-9:  # 17/19 against 18/19 - 1/19 must not fail on rounding
            misses.append(f"{_NAMES[key]} {100 * value:.1f} % < {100 * bound:.1f} %")
    return misses


def engine_agreement(manifest: Manifest, engine: str, precision: str) -> dict | None:
    """The agreement figures the manifest records for `precision` on `engine` (None: none)."""
    if engine == "ort":
        return (manifest.quantization or {}).get("agreement") if precision == "int8" else None
    section = (manifest.engines or {}).get(engine) or {}
    return (section.get("agreement") or {}).get(precision)


def precision_refusal(manifest: Manifest, engine: str, precision: str) -> str | None:
    """Why `precision` on `engine` should not run on this bundle (None: it may), one phrase."""
    figures = engine_agreement(manifest, engine, precision)
    bounds = agreement_bounds(manifest, engine, precision, figures)
    if bounds is None:
        return None
    label = f"{'OpenVINO' if engine == 'openvino' else 'ONNX Runtime'} {precision}"
    if not figures or "error" in figures:
        why = (figures or {}).get("error") or ((manifest.engines or {}).get(engine) or {}).get("skipped")
        return (f"{label} agreement with FP32 was not measured at export"
                + (f" ({why})" if why else " (OpenVINO was not installed there)")
                + "; re-export the bundle with OpenVINO installed")
    misses = agreement_misses(figures, bounds)
    if misses:
        return f"{label} agreement with FP32 is below its bound ({'; '.join(misses)})"
    return None
