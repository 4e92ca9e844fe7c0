"""fhtp-bench: a quick run on a tiny bundle writes every section of the report with
positive, finite numbers (times are reported, never asserted), and bad input fails in
one line. The timing helpers are checked on their own."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from click.testing import CliRunner

from fhtp.benchmarks.cli import main
from fhtp.benchmarks.graph_flops import costs_from_manifest
from fhtp.benchmarks.endtoend import stage_shares
from fhtp.benchmarks.peak import KernelResult, PeakRun, peak_section
from fhtp.benchmarks.timing import Latency, TimingPlan, time_calls
from runtime_support import needs_openvino, tiny_bundle

SECTIONS = ("run", "machine", "settings", "bundle", "load", "limits", "cost", "graphs", "profile", "end_to_end", "baselines",
            "scaling", "targets", "skipped", "files")


def positive(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return tiny_bundle(tmp_path_factory, int8=True)[0]


@pytest.fixture(scope="module")
def quick(bundle, tmp_path_factory):
    """One quick run of the CLI; its report, shared by the tests that read it."""
    out = tmp_path_factory.mktemp("bench")
    result = CliRunner().invoke(main, ["--model", str(bundle), "--out", str(out), "--quick", "--wait-quiet", "0"])
    assert result.exit_code == 0, result.output
    return out, json.loads((out / "bench.json").read_text())


# ---------------------------------------------------------------------- the quick run
def test_quick_report_has_every_section(quick):
    _, report = quick
    assert set(SECTIONS) <= set(report)
    assert report["run"]["mode"] == "quick"


def test_machine_section_names_cpu_cores_flags_ort_and_load(quick):
    m = quick[1]["machine"]
    assert m["cpu_model"] and m["cores"] >= 1 and m["versions"]["onnxruntime"]
    assert "avx512_vnni" in m["kernel_flags"] and "amx_int8" in m["kernel_flags"]
    assert len(m["load_average_at_start"]) == 3


def test_limits_give_fp32_and_int8_throughput_with_a_path_per_thread_count(quick):
    limits = quick[1]["limits"]["limits"]
    for threads in ("1", "2"):
        for key in ("fp32", "int8", "int8_conv"):
            assert positive(limits[threads][key]["gops"]) and limits[threads][key]["path"]


def test_every_graph_precision_and_thread_count_is_timed_with_ordered_percentiles(quick):
    graphs = quick[1]["graphs"]
    seen = {(g["graph"], g["precision"], g["threads"], g["batch"]) for g in graphs}
    for precision in ("fp32", "int8"):
        for threads in (1, 2):
            assert {("encoder", precision, threads, 1), ("encoder", precision, threads, 4),
                    ("local", precision, threads, 1), ("global", precision, threads, 1)} <= seen
    for g in graphs:
        assert positive(g["median_ms"]) and g["median_ms"] <= g["p95_ms"] <= g["p99_ms"]
        assert g["session"]["intra_op_threads"] == g["threads"] and g["session"]["spinning"] is False
        assert positive(g["share_of_limit"]) and positive(g["achieved_gops"])


def test_profile_splits_each_graphs_kernel_time_by_operator_type(quick):
    profile = quick[1]["profile"]["graphs"]
    assert set(profile) == {f"{g}_{p}" for g in ("encoder", "local", "global") for p in ("fp32", "int8")}
    for prof in profile.values():
        assert positive(prof["kernel_ms_per_call"]) and prof["ops"]
        assert 0 < sum(o["share"] for o in prof["ops"]) <= 1 + 1e-6


def test_profile_counts_every_encoder_convolution_flop(quick):
    report = quick[1]
    flops = report["cost"]["graphs"]["encoder"]["flops"] / 1e9
    for precision in ("fp32", "int8"):
        convs = report["profile"]["graphs"][f"encoder_{precision}"]["convs"]
        assert convs and all(positive(c["achieved_gops"]) for c in convs)
        # The exporter's count also has the projection matmul; ORT's blocked layout pads small
        # channel counts to 16, so it executes somewhat more than the model's own FLOPs.
        assert 0.8 * flops <= sum(c["gflop_per_call"] for c in convs) <= 2.0 * flops


def test_costs_come_from_the_manifest_for_each_graph(quick):
    cost = quick[1]["cost"]
    assert cost["source"].startswith("manifest")
    assert all(positive(cost["graphs"][g]["flops"]) for g in ("encoder", "local", "global"))


def test_file_runs_drop_nothing_and_report_throughput_memory_and_cold_start(quick):
    e2e = quick[1]["end_to_end"]
    assert {r["precision"] for r in e2e["file"]} == {"fp32", "int8"}
    for r in e2e["file"]:
        assert r["frames"]["dropped"] == 0 and r["frames"]["processed"] == r["frames"]["sampled"] > 0
        assert positive(r["sampled_fps"]) and positive(r["encoder_bound_fps"]) and positive(r["update_ms"])
        assert positive(r["peak_rss_mb"]) and positive(r["cpu_percent_of_one_core"])
        assert positive(r["frame_to_pose"]["median_ms"]) and positive(r["frame_to_action"]["median_ms"])
        assert positive(r["stage_shares"]["encoder"])
        c = r["cold_start_s"]
        assert 0 < c["interpreter_and_imports"] <= c["bundle_loaded"] <= c["first_result"]
    assert e2e["torch_imported_by_engine"] is False


def test_live_runs_at_30_fps_count_drops_and_cpu_load_in_both_pose_modes(quick):
    live = quick[1]["end_to_end"]["live"]
    assert {(r["precision"], r["pose_mode"]) for r in live} >= {("fp32", "segment"), ("int8", "segment"),
                                                                ("int8", "sliding")}
    for r in live:
        assert r["live"] and r["fps"] == 30
        assert r["frames"]["dropped"] >= 0 and positive(r["cpu_load_of_machine"])


def test_baselines_give_per_update_cost_ratios_against_the_whole_window_reference(quick):
    base = quick[1]["baselines"]
    pipelines = [row["pipeline"] for row in base["ratios"]]
    assert pipelines[0].startswith("PyTorch eager, whole window")
    assert any(p.startswith("PyTorch eager, streaming") for p in pipelines)
    assert sum(p.startswith("engine end to end") for p in pipelines) == 2
    assert all(positive(row["update_ms"]) and positive(row["speedup_vs_whole_window"]) for row in base["ratios"])
    assert all(positive(v) for v in base["gains"].values())


def test_scaling_covers_input_size_and_clip_length(quick):
    points = quick[1]["scaling"]["points"]
    for axis in ("input_size", "clip_length"):
        mine = [p for p in points if p["axis"] == axis]
        assert len(mine) >= 2 and all(positive(p["median_ms"]) for p in mine)


def test_targets_state_wanted_and_measured_values(quick):
    targets = quick[1]["targets"]
    names = " ".join(t["name"] for t in targets)
    for word in ("encoder FP32", "encoder INT8", "throughput", "cost per action update", "peak RSS", "first result",
                 "30 fps"):
        assert word in names
    assert all(t["met"] in (True, False) and t["wanted"] and t["measured"] and t["note"] for t in targets)


def test_markdown_and_plots_are_written(quick):
    out, report = quick
    md = (out / "bench.md").read_text()
    for heading in ("Machine limit", "Per graph", "End to end", "Cost per action update", "Scaling", "Targets"):
        assert heading in md
    for key in ("distribution_png", "scaling_png"):
        with open(report["files"][key], "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------------- without torch
def test_without_torch_the_report_says_what_is_skipped(bundle, tmp_path):
    out = tmp_path / "bench"
    code = ("import sys; sys.modules['torch'] = None\n"  # every `import torch` now raises ImportError
            "from fhtp.benchmarks.cli import main\n"
            f"main(['--model', {str(bundle)!r}, '--out', {str(out)!r}, '--quick', '--precision', 'fp32'])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "bench.json").read_text())
    assert any("torch is not installed" in s for s in report["skipped"])
    assert report["baselines"]["skipped"] and report["scaling"]["skipped"]
    assert report["graphs"] and report["end_to_end"]["file"]


# ---------------------------------------------------------------------- bad input
def test_a_missing_bundle_is_one_line_naming_it(tmp_path):
    result = CliRunner().invoke(main, ["--model", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--quick"])
    assert result.exit_code != 0 and "nope" in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_model_and_preset_are_exclusive(tmp_path, bundle):
    result = CliRunner().invoke(main, ["--model", str(bundle), "--preset", "tiny", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "exactly one of --model" in result.output


def test_an_unknown_preset_is_refused(tmp_path):
    result = CliRunner().invoke(main, ["--preset", "huge", "--out", str(tmp_path), "--quick"])
    assert result.exit_code != 0 and "huge" in result.output and "Traceback" not in result.output


def test_an_unwritable_out_folder_is_refused_before_measuring(tmp_path, bundle):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = CliRunner().invoke(main, ["--model", str(bundle), "--out", str(blocker / "sub"), "--quick"])
    assert result.exit_code == 2 and "--out" in result.output


def test_a_precision_the_bundle_lacks_is_refused(tmp_path, tmp_path_factory):
    fp32_only = tiny_bundle(tmp_path_factory)[0]
    result = CliRunner().invoke(main, ["--model", str(fp32_only), "--out", str(tmp_path), "--quick",
                                       "--precision", "int8"])
    assert result.exit_code != 0 and "int8" in result.output and "Traceback" not in result.output


# ---------------------------------------------------------------------- helpers
def test_latency_percentiles_are_exact_over_the_samples():
    lat = Latency.from_samples(list(range(1, 101)))
    assert (lat.n, lat.median_ms, lat.min_ms, lat.max_ms) == (100, 50.5, 1, 100)
    assert lat.p95_ms == pytest.approx(95.05) and lat.p99_ms == pytest.approx(99.01)


def test_time_calls_warms_up_then_keeps_at_least_min_runs():
    calls = []
    lat = time_calls(lambda: calls.append(1), TimingPlan(warmup=3, min_runs=7, max_runs=7, min_time_s=10.0))
    assert len(calls) == 10 and lat.n == 7


def test_stage_shares_split_wall_time_and_keep_decode_apart():
    latency = {"encoder": {"count": 10, "mean_ms": 50.0}, "local": {"count": 1, "mean_ms": 100.0},
               "global": {"count": 1, "mean_ms": 100.0}, "decode": {"count": 10, "mean_ms": 20.0}}
    shares = stage_shares(latency, 1.0)
    assert shares["encoder"] == pytest.approx(0.5) and shares["other"] == pytest.approx(0.3)
    assert shares["decode_thread"] == pytest.approx(0.2)


def test_manifest_costs_are_read_in_the_exporters_spelling_and_need_all_three_graphs():
    cost = {"encoder": {"flops": 10, "macs": 5, "params": 7, "per": "frame"}, "local": {"flops": 6, "macs": 3},
            "global": {"flops": 4, "macs": 2, "params": 2}}
    assert costs_from_manifest(cost) == {"encoder": {"flops": 10, "params": 7}, "local": {"flops": 6, "params": None},
                                         "global": {"flops": 4, "params": 2}}
    assert costs_from_manifest({"encoder": {"flops": 10}}) is None
    assert costs_from_manifest({**cost, "local": {"macs": 3}}) is None  # not a spelling the exporter writes


def test_a_target_is_judged_by_its_row_in_the_targets_table(monkeypatch):
    from fhtp.benchmarks import targets as T

    report = {"graphs": [], "baselines": {"ratios": []}, "bundle": {"k": 16, "spacing": 2},
              "end_to_end": {"file": [], "live": [], "cold_start": [
                  {"run": "file, segment", "engine": "ort", "precision": "fp32", "first_result": 1.2,
                   "interpreter_and_imports": 0.3, "bundle_loaded": 0.5}]}}
    (row,) = T.targets(report, 2)
    assert (row["key"], row["wanted"], row["value"], row["met"]) == ("first_result_s", "<= 1.5 s", 1.2, True)
    monkeypatch.setitem(T.TARGETS, "first_result_s", T.Target("<= 1.0 s", "<=", 1.0))
    (row,) = T.targets(report, 2)
    assert (row["wanted"], row["met"]) == ("<= 1.0 s", False)


def test_a_clip_that_is_not_a_video_is_refused_before_measuring(tmp_path, bundle):
    fake = tmp_path / "clip.mp4"
    fake.write_text("not a video")
    result = CliRunner().invoke(main, ["--model", str(bundle), "--out", str(tmp_path / "o"), "--quick",
                                       "--clip", str(fake)])
    assert result.exit_code != 0 and "clip.mp4" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "o" / "bench.json").exists()


def test_the_limit_keeps_the_faster_of_two_measurements_of_each_kernel():
    def kernel(name, precision, gops):
        return KernelResult(name, precision, 2, "n", 1e9, gops, gops, "lib", "path")

    first = PeakRun([kernel("ort_matmul", "fp32", 100.0), kernel("ort_qlinearconv3x3", "int8", 900.0)], [])
    second = PeakRun([kernel("ort_matmul", "fp32", 150.0), kernel("ort_qlinearconv3x3", "int8", 500.0)], [])
    limits = peak_section(first.best_with(second), {"avx512f": True, "avx512_vnni": True}, 2)["limits"]["2"]
    assert limits["fp32"]["gops"] == 150.0 and limits["int8_conv"]["gops"] == 900.0


def test_a_cpu_without_bf16_times_no_torch_bf16_kernel_and_says_why(monkeypatch):
    # There torch's bf16 matmul runs at about 1 GFLOP/s: timing it would stall the benchmark.
    import fhtp.train.loop
    from fhtp.benchmarks.peak import run_kernels

    monkeypatch.setattr(fhtp.train.loop, "cpu_has_bf16", lambda: False)
    run = run_kernels([1], quick=True, log=lambda line: None)
    kernels = {r.kernel for r in run.results}
    assert "torch_mm" in kernels and not any(k.startswith("torch") and "bf16" in k for k in kernels)
    assert any(note.startswith("torch bf16 matmul: this CPU has no bfloat16") for note in run.skipped)


# ---------------------------------------------------------------------- engines side by side
def test_an_unknown_engine_is_one_line_naming_the_option(tmp_path, bundle):
    result = CliRunner().invoke(main, ["--model", str(bundle), "--out", str(tmp_path), "--engines", "ort,tensorrt"])
    assert result.exit_code == 2
    assert "--engines" in result.output and "ort, openvino" in result.output


def test_openvino_runs_bf16_beside_the_bundles_precisions():
    from fhtp.benchmarks.suite import engine_precision_plan

    assert engine_precision_plan(("ort", "openvino"), ["fp32", "int8"]) == {"ort": ["fp32", "int8"],
                                                                            "openvino": ["fp32", "bf16", "int8"]}
    assert engine_precision_plan(("openvino",), ["fp32"]) == {"openvino": ["fp32", "bf16"]}


@needs_openvino
def test_the_per_graph_table_times_both_engines_in_the_same_rounds(bundle):
    from fhtp.benchmarks.graph_latency import bench_graphs
    from fhtp.runtime.bundle import load_manifest

    timings = bench_graphs(bundle, load_manifest(bundle), [], [1], 1, TimingPlan(1, 3, 3, 0.0), log=lambda m: None,
                           engine_precisions={"ort": ["fp32"], "openvino": ["bf16", "int8"]})
    seen = {(t.engine, t.precision, t.graph) for t in timings}
    assert seen == {(e, p, g) for e, p in (("ort", "fp32"), ("openvino", "bf16"), ("openvino", "int8"))
                    for g in ("encoder", "local", "global")}
    assert {t.latency.n for t in timings} == {3}  # one call each per round
    ov = [t.to_dict()["session"] for t in timings if t.engine == "openvino"]
    assert all(s["engine"] == "openvino" and s["intra_op_threads"] == 1 and s["inference_precision"] for s in ov)


@needs_openvino
def test_openvino_profile_names_the_kernel_of_every_layer(bundle):
    from fhtp.benchmarks.profile import openvino_profile
    from fhtp.runtime.bundle import load_manifest

    prof = openvino_profile(bundle, load_manifest(bundle), "encoder", "int8", 1, 2)
    assert positive(prof["kernel_ms_per_call"]) and 0.0 <= prof["amx_share"] <= 1.0
    assert prof["kernels"] and all(k["kernel"] and k["ms_per_call"] >= 0 for k in prof["kernels"])
    assert prof["ops"][0]["share"] > 0 and prof["ops"][0]["op"]


@needs_openvino
def test_openvino_limit_kernels_report_throughput_and_the_kernel_openvino_ran():
    import numpy as np

    from fhtp.benchmarks.peak import _openvino_kernels, _time_openvino

    kernels = _openvino_kernels(128, 32, 14, np.random.default_rng(0))
    assert {k[0] for k in kernels} == {"openvino_matmul_bf16", "openvino_conv3x3_bf16", "openvino_matmul_int8",
                                       "openvino_conv3x3_int8"}
    for name, precision, shape, ops, model, feed, ov_precision in kernels:
        r = _time_openvino(name, precision, shape, ops, model, feed, ov_precision, 1, TimingPlan(1, 3, 3, 0.0))
        assert positive(r.peak_gops) and r.path.startswith("OpenVINO ")


def test_without_mediapipe_the_peer_row_says_why(monkeypatch, tmp_path):
    from fhtp.benchmarks.peers import mediapipe_hands

    monkeypatch.setitem(sys.modules, "mediapipe", None)  # import mediapipe -> ImportError
    assert mediapipe_hands(tmp_path / "clip.mp4", 2) == {
        "skipped": "mediapipe is not installed (pip install mediapipe to add the peer row)"}


def test_the_engines_table_names_each_file_runs_decoder_threads_and_bound():
    from fhtp.benchmarks.engines import markdown

    graphs = [{"engine": "ort", "precision": "int8", "graph": g, "median_ms": 10.0, "p95_ms": 12.0}
              for g in ("encoder", "local", "global")]
    run = {"kind": "file", "engine": "ort", "precision": "int8", "compile_cache": None, "sampled_fps": 45.0,
           "bounds_fps": {"inference": 50.0, "decode": 300.0}, "bound_by": "inference", "bound_share": 0.9}
    table = markdown({"graphs": graphs, "end_to_end": [{**run, "decode_threads": 1, "decoder_threads": 1},
                                                       {**run, "decode_threads": 0, "decoder_threads": 2},
                                                       {**run, "kind": "live"}]})
    rows = [line for line in table.splitlines() if line.startswith("| ort |")]
    assert rows == ["| ort | int8 | - | 1 | 45.0 | 50.0 | 300.0 | 90 % (inference) |",
                    "| ort | int8 | - | 2 (FFmpeg default) | 45.0 | 50.0 | 300.0 | 90 % (inference) |"]


def test_pipeline_bounds_are_inference_per_sampled_frame_and_decoding():
    from fhtp.benchmarks.endtoend import pipeline_bounds

    # the encoder per frame (a call of 2 frames: 20 ms) and the transformers once per k = 16 frames
    assert pipeline_bounds(20.0, 8.0, 8.0, 16, micro_batch=2, decode_ms=5.0) == pytest.approx(
        {"inference": 1e3 / 11.0, "decode": 200.0})
    assert pipeline_bounds(10.0, 8.0, 8.0, 16) == pytest.approx({"inference": 1e3 / 11.0})
