"""The OpenVINO engine beside ONNX Runtime: same bundle, same contract checks, results within
the agreement bounds the export recorded, refusals and errors as one line, a compile cache
that survives being corrupted. A random-init tiny model (k = 4, K = 8), FP32 + INT8.

Tests that need OpenVINO skip, saying so, where the openvino extra is not installed; the
ones about its absence simulate it with a stand-in package that fails to import."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fhtp.runtime import ActionResult, Engine, EngineError, EngineOptions, FrameResult
from fhtp.runtime.agreement import agreement_misses, precision_refusal
from fhtp.runtime.bundle import BundleError, graph_file, load_manifest
from fhtp.runtime.sessions import used_precision
from runtime_support import needs_openvino, tiny_bundle, write_clip


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return tiny_bundle(tmp_path_factory, int8=True)


def stream(engine: Engine, n: int = 16, seed: int = 0):
    W, H = engine.input_size
    frames = np.random.default_rng(seed).integers(0, 256, (n, H, W, 3), dtype=np.uint8)
    s = engine.open_stream(np.array([[0.9 * W, 0, W / 2], [0, 0.9 * W, H / 2], [0, 0, 1]], np.float32))
    results = []
    for i, f in enumerate(frames):
        results += s.push(f, frame_index=i)
    results += s.finish()
    return ([r for r in results if isinstance(r, FrameResult)], [r for r in results if isinstance(r, ActionResult)])


def openvino(folder, tmp_path, **options) -> Engine:
    return Engine.load(folder, EngineOptions(engine="openvino", cache_dir=str(tmp_path / "cache"), **options))


def hidden_openvino_env(tmp_path: Path) -> dict:
    """An environment in which `import openvino` fails, as where the extra is not installed."""
    fake = tmp_path / "no-openvino" / "openvino"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named openvino')\n")
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(fake.parent), os.environ.get("PYTHONPATH", "")])}


def fhtp_run(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fhtp.runtime", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=300)


# ---------------------------------------------------------------------- same results
@needs_openvino
def test_openvino_fp32_gives_the_results_of_onnx_runtime(bundle, tmp_path):
    folder, _ = bundle
    ort_frames, ort_actions = stream(Engine.load(folder))
    ov_frames, ov_actions = stream(openvino(folder, tmp_path))
    for a, b in zip(ort_frames, ov_frames, strict=True):
        np.testing.assert_allclose(b.joints2d_input, a.joints2d_input, rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(b.hand_type_prob, a.hand_type_prob, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(b.object_prob, a.object_prob, rtol=1e-4, atol=1e-5)
    for a, b in zip(ort_actions, ov_actions, strict=True):
        np.testing.assert_allclose(b.action_prob, a.action_prob, rtol=1e-4, atol=1e-5)


@needs_openvino
@pytest.mark.parametrize("precision", ["bf16", "int8"])
def test_openvino_bf16_and_int8_stay_within_the_bounds_the_export_recorded(bundle, tmp_path, precision):
    folder, _ = bundle
    manifest = load_manifest(folder)
    record = manifest.engines["openvino"]["agreement"][precision]
    assert record["passed"] and record["bounds"] and record["precision_used"] in (precision, "fp32")
    ref_frames, ref_actions = stream(Engine.load(folder))
    frames, actions = stream(openvino(folder, tmp_path, precision=precision))
    same_action = np.mean([a.action_prob.argmax() == b.action_prob.argmax() for a, b in zip(ref_actions, actions)])
    same_type = np.mean([np.array_equal(a.hand_type_prob.argmax(-1), b.hand_type_prob.argmax(-1))
                         for a, b in zip(ref_frames, frames, strict=True)])
    shift_mm = np.mean([1000 * np.linalg.norm(np.concatenate([h.joints3d_m for h in a.hands])
                                              - np.concatenate([h.joints3d_m for h in b.hands]), axis=-1).mean()
                        for a, b in zip(ref_frames, frames)])
    figures = {"action_agreement": same_action, "hand_type_agreement": same_type, "joints_mean_diff_mm": shift_mm}
    assert agreement_misses(figures, record["bounds"]) == []


# ---------------------------------------------------------------------- what reaches the user
@needs_openvino
def test_the_engine_choice_and_its_settings_reach_summary_json(bundle, tmp_path):
    folder, _ = bundle
    clip = write_clip(tmp_path / "clip.avi", frames=12, width=128, height=96)
    for run in (1, 2):  # the second start loads every graph from the compile cache
        r = fhtp_run(clip, "--model", folder, "--out", tmp_path / f"out{run}", "--engine", "openvino", "--precision", "int8",
                     "--cache-dir", tmp_path / "cache", "--threads", 1)
        assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "out2" / "summary.json").read_text())
    settings, engine = summary["settings"], summary["model"]["engine"]
    assert settings["engine"] == "openvino" and settings["precision"] == "int8"
    assert settings["precision_used"] == "int8" and settings["intra_op_threads"] == 1
    assert settings["latency_hint"] == "LATENCY" and settings["cache_dir"] == str(tmp_path / "cache")
    assert {g["loaded_from_cache"] for g in engine["graphs"].values()} == {True}
    assert "3/3 graphs from the compile cache" in r.stderr


def test_onnx_runtime_summary_names_its_engine(bundle, tmp_path):
    folder, _ = bundle
    clip = write_clip(tmp_path / "clip.avi", frames=8, width=128, height=96)
    r = fhtp_run(clip, "--model", folder, "--out", tmp_path / "out", "--threads", 1)
    assert r.returncode == 0, r.stderr
    settings = json.loads((tmp_path / "out" / "summary.json").read_text())["settings"]
    assert settings["engine"] == "ort" and settings["spinning"] is False and settings["precision_used"] == "fp32"


def test_without_the_extra_openvino_is_one_line_naming_it(bundle, tmp_path):
    clip = write_clip(tmp_path / "clip.avi", frames=4)
    r = fhtp_run(clip, "--model", bundle[0], "--out", tmp_path / "out", "--engine", "openvino",
                 env=hidden_openvino_env(tmp_path))
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        "fhtp-run: error: --engine openvino: OpenVINO is not installed; install the extra: pip install 'fhtp[openvino]'"]


def test_bf16_on_onnx_runtime_is_a_usage_error_naming_openvino(bundle, tmp_path):
    clip = write_clip(tmp_path / "clip.avi", frames=4)
    r = fhtp_run(clip, "--model", bundle[0], "--out", tmp_path / "out", "--precision", "bf16")
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("fhtp-run: error: precision bf16: ONNX Runtime does not offer it") and "--engine openvino" in line


# ---------------------------------------------------------------------- agreement refusals
PERFECT = {"action_agreement": 1.0, "hand_type_agreement": 1.0, "object_agreement": 1.0, "joints_mean_diff_mm": 0.0}


def with_agreement(manifest, precision, **figures):
    """The manifest with OpenVINO `precision` recorded at `figures` (perfect agreement otherwise)."""
    return dataclasses.replace(manifest, engines={"openvino": {"agreement": {precision: {**PERFECT, **figures}}}})


def test_a_precision_below_its_bound_is_refused_with_the_figure(bundle):
    manifest = with_agreement(load_manifest(bundle[0]), "bf16", hand_type_agreement=0.973)
    reason = precision_refusal(manifest, "openvino", "bf16")
    assert reason == "OpenVINO bf16 agreement with FP32 is below its bound (hand type 97.3 % < 99.0 %)"
    assert precision_refusal(manifest, "openvino", "fp32") is None  # FP32 is the bundle's own


def test_one_decision_of_a_small_sample_is_within_the_bf16_bound(bundle):
    """36 action updates: a 99 % bound would refuse one flip; 35 of 36 runs, 34 of 36 does not.
    On 264 frames one decision is finer than 1 %, so the hand type keeps its 99 %."""
    manifest = load_manifest(bundle[0])
    counts = {"action_updates": 36, "frames": 264}
    assert precision_refusal(with_agreement(manifest, "bf16", action_agreement=35 / 36, **counts),
                             "openvino", "bf16") is None
    refused = precision_refusal(with_agreement(manifest, "bf16", action_agreement=34 / 36, **counts), "openvino", "bf16")
    assert refused == "OpenVINO bf16 agreement with FP32 is below its bound (action 94.4 % < 97.2 %)"
    refused = precision_refusal(with_agreement(manifest, "bf16", hand_type_agreement=261 / 264, **counts),
                                "openvino", "bf16")
    assert refused == "OpenVINO bf16 agreement with FP32 is below its bound (hand type 98.9 % < 99.0 %)"


def test_an_unmeasured_precision_is_refused_and_says_why(bundle):
    manifest = dataclasses.replace(load_manifest(bundle[0]), engines={"openvino": {"skipped": "OpenVINO is not installed"}})
    assert precision_refusal(manifest, "openvino", "int8") == (
        "OpenVINO int8 agreement with FP32 was not measured at export (OpenVINO is not installed); "
        "re-export the bundle with OpenVINO installed")


def test_openvino_int8_is_held_to_what_onnx_runtime_int8_reaches(bundle):
    manifest = load_manifest(bundle[0])
    ort_action = manifest.quantization["agreement"]["action_agreement"]
    low = with_agreement(manifest, "int8", action_agreement=ort_action - 0.05)
    assert "action" in precision_refusal(low, "openvino", "int8")
    assert precision_refusal(with_agreement(manifest, "int8", action_agreement=ort_action - 0.01), "openvino", "int8") is None


def test_one_decision_of_a_small_sample_is_within_the_int8_margin(bundle):
    """19 action updates: ORT INT8 agrees on 18, so OpenVINO may agree on 17 (one decision), not 16."""
    manifest = load_manifest(bundle[0])
    manifest = dataclasses.replace(manifest, quantization={**manifest.quantization, "agreement": {
        **manifest.quantization["agreement"], "action_agreement": 18 / 19, "action_updates": 19}})
    assert precision_refusal(with_agreement(manifest, "int8", action_agreement=17 / 19), "openvino", "int8") is None
    refused = precision_refusal(with_agreement(manifest, "int8", action_agreement=16 / 19), "openvino", "int8")
    assert refused == "OpenVINO int8 agreement with FP32 is below its bound (action 84.2 % < 89.5 %)"


@needs_openvino
def test_allow_low_agreement_runs_it_and_says_so(bundle, tmp_path):
    folder, _ = bundle
    manifest = with_agreement(load_manifest(folder), "bf16", action_agreement=0.5)
    options = EngineOptions(engine="openvino", precision="bf16", cache_dir=str(tmp_path))
    with pytest.raises(EngineError, match=r"action 50\.0 % < 99\.0 %\); pass --allow-low-agreement"):
        Engine(folder, manifest, options)
    engine = Engine(folder, manifest, dataclasses.replace(options, allow_low_agreement=True))
    assert "below its bound" in engine.engine_facts()["agreement_below_bound"]
    assert len(stream(engine, 8)[0]) == 8


def test_bf16_asked_on_a_cpu_without_bf16_is_reported_as_fp32():
    assert used_precision("bf16", "fp32") == "fp32"
    assert used_precision("bf16", "bf16") == "bf16" and used_precision("int8", "fp32") == "int8"


# ---------------------------------------------------------------------- bad graphs, bad caches
@needs_openvino
def test_a_corrupt_compile_cache_is_rebuilt_not_fatal(bundle, tmp_path):
    folder, _ = bundle
    first = openvino(folder, tmp_path, precision="int8")
    want = stream(first)[1][-1].action_prob.copy()
    blobs = list((tmp_path / "cache").rglob("*.blob"))
    assert len(blobs) == 3
    for i, blob in enumerate(blobs):
        blob.write_bytes(b"" if i == 0 else os.urandom(4096))  # truncated, and garbage
    again = openvino(folder, tmp_path, precision="int8")
    notes = [g["cache_note"] for g in again.engine_facts()["graphs"].values()]
    assert all(n and "rebuilt" in n for n in notes)
    np.testing.assert_array_equal(stream(again)[1][-1].action_prob, want)
    third = openvino(folder, tmp_path, precision="int8")  # the rebuilt entries are used
    assert {g["loaded_from_cache"] for g in third.engine_facts()["graphs"].values()} == {True}


@needs_openvino
def test_an_unwritable_cache_folder_compiles_without_a_cache(bundle, tmp_path):
    (tmp_path / "cache").write_text("a file where the folder should be")
    engine = openvino(bundle[0], tmp_path)
    graphs = engine.engine_facts()["graphs"].values()
    assert all("compiled without a cache" in g["cache_note"] and g["cache"] is None for g in graphs)


@needs_openvino
def test_a_graph_openvino_cannot_read_is_one_line_with_its_name(bundle, tmp_path):
    import shutil

    import onnx

    folder = tmp_path / "bundle"
    shutil.copytree(bundle[0], folder)
    proto = onnx.load_model(str(folder / graph_file("local")))
    proto.graph.node[0].op_type = "NoSuchOperator"  # still ONNX, manifest inside; no engine has the op
    onnx.save_model(proto, str(folder / graph_file("local")))
    with pytest.raises(BundleError) as e:
        Engine.load(folder, EngineOptions(engine="openvino", verify=False, cache_dir=str(tmp_path / "cache")))
    message = str(e.value)
    assert message.startswith(f"{folder / 'local.onnx'}: OpenVINO cannot read the local graph (") and "\n" not in message


# ---------------------------------------------------------------------- the exporter's record
def test_without_openvino_the_export_records_why_it_was_not_measured(bundle, monkeypatch):
    from fhtp.export import agreement

    monkeypatch.setattr(agreement, "openvino_missing", lambda: "OpenVINO is not installed")
    folder, _ = bundle
    section = agreement.openvino_agreement(folder, load_manifest(folder), reference=None, log=lambda m: None)
    assert section == {"skipped": "OpenVINO is not installed where the bundle was exported"}
