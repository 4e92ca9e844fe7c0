"""The benchmark's targets: what each wants, as a table (TARGETS), and the rows of the
report that hold each one's measured value, whether it was met and what dominates it.

A target's bound lives in TARGETS only; the functions below find the measured value in
the report and `_target` compares it. fhtp-bench prints the rows and writes them as the
report's "targets" (bench.json) and its targets table (bench.md).
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    wanted: str  # the bound as the report prints it
    compare: str | None = None  # ">=", "<=" or "<": met when the measured value COMPARE bound
    bound: float | None = None  # None: judged where the row is made (see the agreement rows)

    def met(self, value: float | None) -> bool | None:
        if value is None or self.bound is None:
            return None
        return COMPARISONS[self.compare](value, self.bound)


COMPARISONS = {">=": operator.ge, "<=": operator.le, "<": operator.lt}
TARGETS = {
    # The encoder's share of the machine's measured FP32 / INT8 limit (same threads, batch 1).
    "encoder_share_fp32": Target(">= 85 %", ">=", 0.85),
    "encoder_share_int8": Target(">= 60 % (stretch 80 %)", ">=", 0.60),
    # The engine's file throughput against what the encoder alone allows.
    "engine_bound_share": Target(">= 90 %", ">=", 0.90),
    # Cost per action update, as a speed-up over re-running the whole window in PyTorch.
    "update_cost_ratio": Target(">= 25x lower", ">=", 25),
    "peak_rss_mb_fp32": Target("<= 250 MB", "<=", 250),
    "peak_rss_mb_int8": Target("<= 150 MB", "<=", 150),
    "first_result_s": Target("<= 1.5 s", "<=", 1.5),
    "live_cpu_load_int8": Target("< 40 %", "<", 0.40),  # share of the machine at a 30 fps source
    # The OpenVINO engine.
    "openvino_encoder_ms_int8": Target("<= 4.0 ms", "<=", 4.0),
    "openvino_encoder_ms_bf16": Target("<= 7.0 ms", "<=", 7.0),
    "openvino_pipeline_bound_share": Target(">= 90 %", ">=", 0.90),
    "openvino_update_cost_ratio": Target(">= 100x lower", ">=", 100),
    "openvino_live_cpu_load_int8": Target("<= 15 %", "<=", 0.15),
    # Agreement with FP32: the bound is the runtime's own (fhtp.runtime.agreement); met = it does not refuse.
    "agreement_recorded": Target("recorded at export"),
    "agreement_bf16": Target(">= 99 %, >= 99 %, <= 1 mm"),
    "agreement_int8": Target("as ORT INT8 (2 points, 1 mm margin)"),
}


def finite(x) -> float | None:
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def _target(key: str, name: str, measured: str, value: float | None, note: str = "", met: bool | None = None) -> dict:
    """One row: TARGETS[key]'s bound against `value` (or `met` as given, for targets judged elsewhere)."""
    target = TARGETS[key]
    if met is None:
        met = target.met(value)
    return {"key": key, "name": name, "wanted": target.wanted, "measured": measured, "met": met,
            "value": finite(value), "note": note}


def _graph_note(report: dict, graph: str, precision: str, median_ms: float) -> str:
    prof = report.get("profile", {}).get("graphs", {}).get(f"{graph}_{precision}")
    if not prof:
        return ""
    top = ", ".join(f"{o['op']} {100 * o['share']:.0f} %" for o in prof["ops"][:3])
    convs = "; ".join(f"{c['kernel']} convs {100 * c['share']:.0f} % of the time at {c['achieved_gops']:.0f} G(FL)OP/s"
                      for c in prof.get("convs", [])[:3] if c.get("achieved_gops"))
    return (f"ORT kernel time {prof['kernel_ms_per_call']:.1f} ms of the {median_ms:.1f} ms median; {top}"
            + (f"; {convs}" if convs else ""))


def _shares_note(r: dict) -> str:
    sh = r["stage_shares"]
    return (f"wall time: encoder {100 * sh['encoder']:.0f} %, local {100 * sh['local']:.0f} %, global "
            f"{100 * sh['global']:.0f} %, other {100 * sh['other']:.0f} %; the decode thread, on the same cores, "
            f"was busy {100 * sh['decode_thread']:.0f} % of it")


def targets(report: dict, T: int) -> list[dict]:
    """The issue's targets, each with what was measured, whether it was met, and a note
    on what dominates (from the profile, stage shares and cold-start split)."""
    out = []
    by = {(g["graph"], g["precision"], g["threads"], g["batch"]): g for g in report["graphs"] if g.get("engine") == "ort"}
    ort_file = [r for r in report["end_to_end"]["file"] if r.get("engine", "ort") == "ort"]
    for precision in ("fp32", "int8"):
        g = by.get(("encoder", precision, T, 1))
        if g is None:
            continue
        share = g.get("share_of_limit")
        extra = ""
        if g.get("share_of_best_int8") is not None:
            extra = f"; {100 * g['share_of_best_int8']:.0f} % of the best INT8 kernel ({g['best_int8_kernel']})"
        out.append(_target(f"encoder_share_{precision}", f"encoder {precision.upper()} share of the measured limit "
                           f"({T} threads)", "–" if share is None else
                           f"{100 * share:.0f} % ({g['achieved_gops']:.0f} of {g['limit_gops']:.0f} G(FL)OP/s, "
                           f"{g.get('limit_kernel')}){extra}", share,
                           _graph_note(report, "encoder", precision, g["median_ms"])))
    for r in ort_file:
        share = r.get("bound_share")
        out.append(_target("engine_bound_share", f"engine {r['precision'].upper()} sampled-frame throughput vs "
                           f"the encoder-only bound", "–" if share is None else
                           f"{100 * share:.0f} % ({r['sampled_fps']:.1f} of {r['encoder_bound_fps']:.1f} fps)", share,
                           _shares_note(r) + (f"; {100 * r['in_run_bound_share']:.0f} % of the bound set by the "
                                              f"engine's own encoder calls in this run"
                                              if r.get("in_run_bound_share") else "")))
    gains = "; ".join(f"{k.split(' (')[0].replace('_', ' ')} {v:.1f}x" for k, v in
                      report["baselines"].get("gains", {}).items() if v)
    for row in report["baselines"]["ratios"]:
        if row["pipeline"].startswith("engine end to end") and row.get("engine", "ort") == "ort" \
                and row.get("speedup_vs_whole_window") is not None:
            s = row["speedup_vs_whole_window"]
            out.append(_target("update_cost_ratio", f"cost per action update vs the whole-window PyTorch reference "
                               f"({row['pipeline'].split('(')[0].strip()})",
                               f"{s:.1f}x lower ({row['update_ms']:.0f} ms vs "
                               f"{report['baselines']['ratios'][0]['update_ms']:.0f} ms)", s,
                               f"gains: {gains}" if gains else ""))
    for r in ort_file:
        key = "peak_rss_mb_fp32" if r["precision"] == "fp32" else "peak_rss_mb_int8"
        out.append(_target(key, f"peak RSS {r['precision'].upper()} (engine process)", f"{r['peak_rss_mb']:.0f} MB",
                           r["peak_rss_mb"],
                           (f"{r['rss_after_load_mb']:.0f} MB after loading the bundle; " if r.get("rss_after_load_mb") else "")
                           + f"graph files {report['bundle']['graph_mb'].get(r['precision'], 0):.0f} MB on disk"))
    sliding = next((c for c in report["end_to_end"]["cold_start"] if "sliding" in c["run"]), None)
    for c in report["end_to_end"]["cold_start"]:
        if not c["run"].startswith("file") or c.get("engine", "ort") != "ort":
            continue
        v = c.get("first_result")
        note = "" if v is None else (
            f"imports {c['interpreter_and_imports']:.2f} s, bundle load {c['bundle_loaded'] - c['interpreter_and_imports']:.2f} s, "
            f"streaming to the first result {v - c['bundle_loaded']:.2f} s (segment mode waits for k="
            f"{report['bundle']['k']} sampled frames)")
        if sliding and sliding.get("first_result") is not None:
            note += f"; sliding pose mode ({sliding['precision'].upper()}, live): first result at {sliding['first_result']:.2f} s"
        out.append(_target("first_result_s", f"first result after process start ({c['precision'].upper()}, file, "
                           f"segment mode)", "–" if v is None else f"{v:.2f} s", v, note))
    for r in report["end_to_end"]["live"]:
        if r["precision"] == "int8" and r["pose_mode"] == "segment" and r.get("engine", "ort") == "ort":
            load = r["cpu_load_of_machine"]
            out.append(_target("live_cpu_load_int8", f"30 fps source at spacing {report['bundle']['spacing']}, INT8: "
                               f"CPU load", f"{100 * load:.0f} % of the machine, dropped {r['frames']['dropped']} frames",
                               load, f"{r['sampled_fps']:.1f} sampled frames/s processed"))
    out += openvino_targets(report, T)
    return out


def openvino_targets(report: dict, T: int) -> list[dict]:
    """Issue 14's targets for the OpenVINO engine (empty when it was not measured)."""
    out = []
    ov = {(g["graph"], g["precision"]): g for g in report["graphs"]
          if g.get("engine") == "openvino" and g["threads"] == T and g["batch"] == 1}
    if not ov:
        return out
    ort = {(g["graph"], g["precision"]): g for g in report["graphs"]
           if g.get("engine") == "ort" and g["threads"] == T and g["batch"] == 1}
    prof = report.get("profile", {}).get("graphs", {})
    for precision in ("int8", "bf16"):
        g = ov.get(("encoder", precision))
        if g is None:
            continue
        p = prof.get(f"openvino encoder_{precision}") or {}
        kernels = ", ".join(f"{k['kernel']} {100 * k['share']:.0f} %" for k in p.get("kernels", [])[:3])
        slow = "; ".join(f"{x['op']} ({x['kernel']}) {x['ms_per_call']:.2f} ms" for x in p.get("slowest_not_amx", [])[:2])
        base = ort.get(("encoder", "fp32"))
        note = (f"OpenVINO counters: {p['kernel_ms_per_call']:.1f} ms of layer time, AMX kernels "
                f"{100 * p['amx_share']:.0f} %: {kernels}" + (f"; not on AMX: {slow}" if slow else "")) if p else ""
        if g.get("share_of_limit") is not None:
            note += f"; {100 * g['share_of_limit']:.0f} % of {g['limit_kernel']}"
        if base:
            note += f"; ORT FP32 {base['median_ms']:.1f} ms in the same rounds"
        out.append(_target(f"openvino_encoder_ms_{precision}", f"OpenVINO encoder {precision.upper()} per frame "
                           f"({T} threads, batch 1, median)", f"{g['median_ms']:.2f} ms (p95 {g['p95_ms']:.2f})",
                           g["median_ms"], note))
    for r in report["end_to_end"]["file"]:
        if r.get("engine") != "openvino" or not r.get("pipeline_bound"):
            continue
        b = r["pipeline_bound"]
        share = r["pipeline_bound_share"]
        out.append(_target("openvino_pipeline_bound_share", f"engine OpenVINO {r['precision'].upper()} file "
                           f"throughput vs min(inference, decode) bound",
                           f"{100 * share:.0f} % ({r['sampled_fps']:.1f} of {b['fps']:.1f} fps, bound by "
                           f"{b['bound_by']}: inference {b.get('inference_fps', 0):.1f}, decode "
                           f"{b.get('decode_fps', 0):.1f} fps)", share, _shares_note(r)))
    for row in report["baselines"]["ratios"]:
        if row.get("engine") == "openvino" and row.get("precision") == "int8" \
                and row["pipeline"].startswith("engine end to end") and row.get("speedup_vs_whole_window"):
            s = row["speedup_vs_whole_window"]
            out.append(_target("openvino_update_cost_ratio", "cost per action update vs the whole-window PyTorch "
                               "reference (OpenVINO INT8, end to end)", f"{s:.1f}x lower ({row['update_ms']:.0f} ms vs "
                               f"{report['baselines']['ratios'][0]['update_ms']:.0f} ms)", s))
    for name, a in report.get("agreement", {}).items():
        if not name.startswith("openvino"):
            continue
        f = a["figures"]
        if "action_agreement" not in f:
            out.append(_target("agreement_recorded", f"agreement with FP32 ORT ({name})", "not measured", None,
                               a.get("refused_at_run_time") or "", met=False))
            continue
        measured = (f"action {100 * f['action_agreement']:.1f} %, hand type "
                    f"{100 * (f.get('hand_type_agreement') or 1):.1f} %, joints {f['joints_mean_diff_mm']:.2f} mm")
        out.append(_target(f"agreement_{'bf16' if 'bf16' in name else 'int8'}", f"agreement with FP32 ORT ({name})",
                           measured, None, a["refused_at_run_time"] or "within the bound the runtime enforces",
                           met=a["refused_at_run_time"] is None))
    for r in report["end_to_end"]["live"]:
        if r.get("engine") == "openvino" and r["precision"] == "int8" and r["pose_mode"] == "segment":
            load = r["cpu_load_of_machine"]
            out.append(_target("openvino_live_cpu_load_int8", f"30 fps source at spacing {report['bundle']['spacing']}, "
                               f"OpenVINO INT8: CPU load", f"{100 * load:.0f} % of the machine, dropped "
                               f"{r['frames']['dropped']} frames", load, f"{r['sampled_fps']:.1f} sampled frames/s processed"))
    return out
