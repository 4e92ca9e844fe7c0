"""Writing a benchmark report: bench.json (everything), bench.md (tables ready for the
README) and PNG plots (latency distribution per stage, scaling curves; matplotlib Agg)."""
from __future__ import annotations

import json
import math
from pathlib import Path

JSON_NAME, MARKDOWN_NAME = "bench.json", "bench.md"
DISTRIBUTION_PNG, SCALING_PNG = "latency_distribution.png", "scaling.png"


def _f(value, digits: int = 2, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}f}{unit}"


def _pct(value) -> str:
    return "–" if value is None else f"{100 * value:.0f} %"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


NOISY_FOREIGN_CORES = 0.3  # other processes keeping this much of a core busy disturb a 2-core run


def _noise_line(load: dict) -> str:
    noisy = [f"{s['section']} ({s['foreign_busy_cores']:.1f} cores)" for s in load.get("sections", [])
             if (s.get("foreign_busy_cores") or 0) > NOISY_FOREIGN_CORES]
    if not noisy:
        return "Other processes stayed below 0.3 busy cores in every section.  "
    return f"**Disturbed by other processes** (busy cores elsewhere while it ran): {', '.join(noisy)}  "


def markdown(report: dict) -> str:
    """The README-ready Markdown: how it was made, then one table per section."""
    m, b, s = report["machine"], report["bundle"], report["settings"]
    flags = ", ".join(k for k, v in m["kernel_flags"].items() if v)
    out = [f"### fhtp-bench ({report['run']['mode']} run, {report['run']['date']})", "",
           f"Command: `{report['run']['command']}`  ",
           f"Machine: {m['cpu_model']}, {m['cores']} cores{' (VM)' if m.get('hypervisor') else ''}, "
           f"onnxruntime {m['versions'].get('onnxruntime')}, torch {m['versions'].get('torch') or 'absent'}; "
           f"flags: {flags}  ",
           f"Load average at start: {' / '.join(str(x) for x in m['load_average_at_start'])}  ",
           _noise_line(report["load"]),
           f"Model: {b['description']}; input {b['input']}, k={b['k']}, K={b['K']}, spacing {b['spacing']}  ",
           f"ORT: {s['ort']}  ", f"Engines: {', '.join(s.get('engines', ['ort']))}", ""]

    lim = report["limits"]
    if lim.get("kernels"):
        out += ["**Machine limit** (fastest call of large kernels; 2 ops per multiply-accumulate)", ""]
        out += _table(["kernel", "precision", "threads", "shape", "peak G(FL)OP/s", "path"],
                      [[k["kernel"], k["precision"], k["threads"], k["shape"], _f(k["peak_gops"], 0), k["path"]]
                       for k in lim["kernels"]])

    g = report["graphs"]
    if g:
        out += ["**Per graph** (the engine's graph runners; all configurations of a thread count timed in "
                "interleaved rounds; ms per call)", ""]
        out += _table(["engine", "graph", "precision", "threads", "batch", "median", "p95", "p99", "G(FL)OP/s",
                       "share of limit"],
                      [[e.get("engine", "ort"), e["graph"], e["precision"], e["threads"], e["batch"], _f(e["median_ms"]),
                        _f(e["p95_ms"]),
                        _f(e["p99_ms"]), _f(e.get("achieved_gops"), 1),
                        f"{_pct(e.get('share_of_limit'))} of {e['limit_kernel']}" if e.get("limit_kernel") else "–"]
                       for e in g])

    prof = {k: v for k, v in report.get("profile", {}).get("graphs", {}).items() if not k.startswith("openvino ")}
    ov_prof = {k: v for k, v in report.get("profile", {}).get("graphs", {}).items() if k.startswith("openvino ")}
    if ov_prof:
        out += [f"**Where the time goes on OpenVINO** (its per-layer performance counters, "
                f"{report['profile']['threads']} threads, batch 1)", ""]
        out += _table(["graph", "layer ms", "AMX share", "kernels (share of layer time)", "slowest layers not on AMX"],
                      [[name.replace("openvino ", "").replace("_", " "), _f(p["kernel_ms_per_call"]), _pct(p["amx_share"]),
                        ", ".join(f"{k['kernel']} {100 * k['share']:.0f} %" for k in p["kernels"][:3]),
                        ", ".join(f"{x['op']} {x['kernel']} {x['ms_per_call']:.2f} ms" for x in p["slowest_not_amx"][:2])
                        or "–"] for name, p in ov_prof.items()])
    if prof:
        out += [f"**Where the time goes** (ORT profiler, {report['profile']['threads']} threads, batch 1; "
                "kernel time per call and the top operator types)", ""]
        out += _table(["graph", "kernel ms", "top operators (share of kernel time)"],
                      [[name.replace("_", " "), _f(p["kernel_ms_per_call"]),
                        ", ".join(f"{o['op']} {100 * o['share']:.0f} %" for o in p["ops"][:4])]
                       for name, p in prof.items()])
        conv_rows = [[name.replace("_", " "), c["kernel"], _pct(c["share"]), _f(c["ms_per_call"]), _f(c["gflop_per_call"], 3),
                      _f(c["achieved_gops"], 0)] for name, p in prof.items() for c in p.get("convs", [])]
        if conv_rows:
            out += ["Convolutions by kernel shape (throughput from the shapes ORT records per node):", ""]
            out += _table(["graph", "kernel", "share of kernel time", "ms per call", "GFLOP per call", "G(FL)OP/s"],
                          conv_rows)

    e2e = report["end_to_end"]
    runs = e2e.get("file", []) + e2e.get("live", [])
    if runs:
        out += [f"**End to end** (the engine in a fresh process on a generated {e2e['clip']['width']}x"
                f"{e2e['clip']['height']} clip at {e2e['clip']['fps']:.0f} fps, {e2e['clip']['seconds']:.0f} s)", ""]
        rows = []
        for r in runs:
            kind = f"live {r['fps']:.0f} fps" if r["live"] else "file"
            cache = f" (cache {r['compile_cache']})" if r.get("compile_cache") else ""
            rows.append([f"{kind}, {r['pose_mode']}", f"{r.get('engine', 'ort')}{cache}", r["precision"],
                         _f(r["sampled_fps"], 1),
                         _pct(r.get("bound_share")) if not r["live"] else "–",
                         f"{r['frames']['dropped']}/{r['frames']['sampled']}",
                         _f((r["frame_to_pose"] or {}).get("median_ms"), 0) + " / " +
                         _f((r["frame_to_pose"] or {}).get("p95_ms"), 0),
                         _f((r["frame_to_action"] or {}).get("median_ms"), 0) + " / " +
                         _f((r["frame_to_action"] or {}).get("p95_ms"), 0),
                         _pct(r["cpu_load_of_machine"]), _f(r["peak_rss_mb"], 0),
                         _f(r["cold_start_s"].get("first_result"), 2)])
        out += _table(["run", "engine", "precision", "sampled fps", "of encoder bound", "dropped", "frame→pose ms p50 / p95",
                       "frame→action ms p50 / p95", "CPU (of machine)", "peak RSS MB", "first result s"], rows)
        shares = [[r.get("engine", "ort"), r["precision"], *(_pct(r["stage_shares"].get(k)) for k in
                                                          ("encoder", "local", "global", "other", "decode_thread")),
                   _f((r.get("pipeline_bound") or {}).get("inference_fps"), 1),
                   _f((r.get("pipeline_bound") or {}).get("decode_fps"), 1), _pct(r.get("pipeline_bound_share"))]
                  for r in e2e.get("file", [])]
        if shares:
            out += ["Stage shares of the file runs' wall time (decode runs in its own thread, in parallel), and the "
                    "pipeline's bounds (inference: per-graph medians; decode: the reader's time per sampled frame):", ""]
            out += _table(["engine", "precision", "encoder", "local", "global", "other (inference thread)",
                           "decode thread", "inference bound fps", "decode bound fps", "of min(bounds)"], shares)

    base = report["baselines"]
    if base.get("ratios"):
        out += [f"**Cost per action update** ({base['threads']} threads; one update every k={b['k']} sampled frames)", ""]
        out += _table(["pipeline", "ms per update", "whole-window PyTorch ÷ this"],
                      [[row["pipeline"], _f(row["update_ms"], 1), _f(row.get("speedup_vs_whole_window"), 1, "×")]
                       for row in base["ratios"]])
    elif base.get("skipped"):
        out += [f"PyTorch baselines skipped: {base['skipped']}", ""]

    peer = (report.get("peers") or {}).get("mediapipe_hands") or {}
    if peer.get("rows"):
        out += [f"**Peer: MediaPipe Hands** {peer.get('version')} on the same generated clip "
                f"({peer['frame_size'][0]}x{peer['frame_size'][1]}, every frame; {peer['threads']})", ""]
        out += _table(["model", "frames", "median ms per frame", "p95"],
                      [[r["model"], r["frames"], _f(r["median_ms"]), _f(r["p95_ms"])] for r in peer["rows"]])
        out += [peer["note"] + ".", ""]
    elif peer.get("skipped"):
        out += [f"Peer row (MediaPipe Hands) skipped: {peer['skipped']}", ""]

    sc = report["scaling"]
    if sc.get("points"):
        out += [f"**Scaling** (FP32, {sc['threads']} threads, batch 1; ms median)", ""]
        out += _table(["graph", "axis", "value", "median", "p95", "source"],
                      [[p["graph"], p["axis"], p["value"], _f(p["median_ms"]), _f(p["p95_ms"]), p["source"]]
                       for p in sc["points"]])
    elif sc.get("skipped"):
        out += [f"Scaling skipped: {sc['skipped']}", ""]

    if report["targets"]:
        out += ["**Targets**", ""]
        out += _table(["target", "wanted", "measured", "met", "what dominates"],
                      [[t["name"], t["wanted"], t["measured"], "yes" if t["met"] else "**no**" if t["met"] is False else "–",
                        t["note"] or "–"] for t in report["targets"]])
    if report["skipped"]:
        out += ["Skipped: " + "; ".join(report["skipped"]), ""]
    return "\n".join(out)


def plot_distributions(report: dict, samples: dict[str, list[float]], path: Path) -> Path:
    """Box plots (log scale) of every stage's latency samples: graphs and end-to-end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, v in samples.items() if v]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(names) + 2), 4.5))
    if names:
        ax.boxplot([samples[n] for n in names], whis=(1, 99), showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=8)
        ax.set_yscale("log")
    ax.set_ylabel("latency (ms, log)")
    ax.set_title(f"fhtp latency per stage ({report['bundle']['description']}); whiskers p1–p99", fontsize=9)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_scaling(report: dict, path: Path) -> Path:
    """Encoder latency vs pixels per frame, global latency and engine update cost vs K."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = report["scaling"].get("points", [])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    size = [p for p in points if p["axis"] == "input_size"]
    if size:
        a.plot([p["x"] / 1e6 for p in size], [p["median_ms"] for p in size], "o-", label="encoder FP32 (median)")
        a.fill_between([p["x"] / 1e6 for p in size], [p["median_ms"] for p in size], [p["p95_ms"] for p in size],
                       alpha=0.2, label="median–p95")
        for p in size:
            a.annotate(p["value"], (p["x"] / 1e6, p["median_ms"]), fontsize=8, textcoords="offset points",
                       xytext=(4, -10))
    a.set_xlabel("input megapixels per frame")
    a.set_ylabel("ms per frame")
    a.set_title("encoder vs input size", fontsize=10)
    a.legend(fontsize=8)
    a.grid(True, alpha=0.3)
    clip = [p for p in points if p["axis"] == "clip_length"]
    if clip:
        b.plot([p["x"] for p in clip], [p["median_ms"] for p in clip], "o-", label="global graph (median)")
        upd = [p for p in clip if p.get("update_ms") is not None]
        if upd:
            b.plot([p["x"] for p in upd], [p["update_ms"] for p in upd], "s--", label="engine update (k frames + local + global)")
    b.set_xlabel("clip length K (tokens)")
    b.set_ylabel("ms (log)")
    b.set_yscale("log")
    b.set_title("global transformer vs K", fontsize=10)
    b.legend(fontsize=8)
    b.grid(True, alpha=0.3)
    fig.suptitle(f"fhtp scaling, {report['scaling'].get('threads')} threads", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(report: dict, samples: dict[str, list[float]], out: Path) -> dict[str, str]:
    """Write bench.json, bench.md and the plots into `out`; returns {kind: path}."""
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": str(out / JSON_NAME), "markdown": str(out / MARKDOWN_NAME)}
    try:
        files["distribution_png"] = str(plot_distributions(report, samples, out / DISTRIBUTION_PNG))
        if report["scaling"].get("points"):
            files["scaling_png"] = str(plot_scaling(report, out / SCALING_PNG))
    except ImportError:
        report["skipped"].append("plots: matplotlib is not installed")
    report["files"] = files
    (out / MARKDOWN_NAME).write_text(markdown(report) + "\n", encoding="utf-8")
    (out / JSON_NAME).write_text(json.dumps(report, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return files
