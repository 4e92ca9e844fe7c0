"""fhtp-export --int8: INT8 graphs beside FP32 made with onnxruntime.quantization, a measured
choice for the transformers, and agreement with FP32 on generated clips recorded and true.

One briefly trained one-hand model (support.small_config) exported with --int8 once per
session, calibrated on generated frames; one more export calibrates on an image folder.
"""
from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from click.testing import CliRunner

from fhtp.export import ExportError
from fhtp.export.cli import main as export_cli
from fhtp.export.quantize import int8_not_advised, within_bounds
from fhtp.runtime.bundle import GRAPHS, MANIFEST_NAME, TEXT_TABLE_INITIALIZER, graph_file, load_manifest
from test_export_support import briefly_trained, export_config, export_model

QUANTIZED_OPS = {"QuantizeLinear", "DequantizeLinear", "DynamicQuantizeLinear", "MatMulInteger", "QLinearMatMul"}


@pytest.fixture(scope="session")
def int8(tmp_path_factory):
    model = briefly_trained(export_config(num_hands=1), steps=6, seed=3)
    return export_model(model, tmp_path_factory.mktemp("int8") / "bundle", int8=True)


def ops(path):
    return {n.op_type for n in onnx.load(str(path)).graph.node}


def session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_int8_bundle_keeps_fp32_beside_int8_and_hashes_both(int8):
    manifest = load_manifest(int8.folder, verify=True)
    assert manifest.precisions == ["fp32", "int8"]
    expected = {graph_file(g.name, p) for g in GRAPHS for p in ("fp32", "int8")}
    assert set(manifest.files) == expected
    assert {p.name for p in int8.folder.iterdir()} == expected | {MANIFEST_NAME}


def test_int8_graphs_have_the_fp32_graphs_inputs_and_outputs(int8):
    for spec in GRAPHS:
        fp32 = session(int8.folder / graph_file(spec.name))
        q = session(int8.folder / graph_file(spec.name, "int8"))
        for a, b in ((fp32.get_inputs(), q.get_inputs()), (fp32.get_outputs(), q.get_outputs())):
            assert [(x.name, x.type, x.shape) for x in a] == [(x.name, x.type, x.shape) for x in b]


def test_encoder_is_static_qdq_with_u8_activations_and_s8_per_channel_weights(int8):
    proto = onnx.load(str(int8.folder / "encoder_int8.onnx"))
    inits = {i.name: i for i in proto.graph.initializer}
    quantize = [n for n in proto.graph.node if n.op_type == "QuantizeLinear"]
    assert quantize, "no QuantizeLinear: not a QDQ graph"
    assert all(inits[n.input[2]].data_type == onnx.TensorProto.UINT8 for n in quantize)  # u8 activation zero points
    conv_weights = [n for n in proto.graph.node if n.op_type == "DequantizeLinear" and n.input[0] in inits
                    and inits[n.input[0]].data_type == onnx.TensorProto.INT8 and len(inits[n.input[0]].dims) == 4]
    assert conv_weights
    assert all(len(inits[n.input[1]].dims) == 1 and inits[n.input[1]].dims[0] > 1 for n in conv_weights)  # per channel
    record = int8.manifest.quantization["encoder"]
    assert record["activation_type"] == "QUInt8" and record["weight_type"] == "QInt8" and record["per_channel"]
    assert "generated" in record["calibration"]


def test_transformer_choice_is_measured_recorded_and_what_the_file_holds(int8):
    for graph in ("local", "global"):
        record = int8.manifest.quantization[graph]
        assert record["method"] in ("fp32", "dynamic", "qdq") and record["reason"]
        candidates = record["candidates"]
        assert set(candidates) == {"fp32", "dynamic", "qdq"}
        assert all(c["latency_ms"] > 0 and "agreement" in c for c in candidates.values())
        held = ops(int8.folder / graph_file(graph, "int8"))
        if record["method"] == "fp32":
            assert not held & QUANTIZED_OPS
        elif record["method"] == "dynamic":
            assert "DynamicQuantizeLinear" in held
        else:
            assert "QuantizeLinear" in held


def test_int8_local_graph_keeps_the_text_table_exact(int8):
    proto = onnx.load(str(int8.folder / "local_int8.onnx"))
    table = next(i for i in proto.graph.initializer if i.name == TEXT_TABLE_INITIALIZER)
    np.testing.assert_array_equal(onnx.numpy_helper.to_array(table), int8.model.hand_type_text_table.numpy())


def run_chain(folder, precision, clips, cfg):
    """Encoder -> local -> global over whole clips; returns joints3d, hand type and object argmax, action argmax."""
    enc, loc, glo = (session(folder / graph_file(g.name, precision)) for g in GRAPHS)
    B, K = clips["valid"].shape
    k = cfg.segment_length
    (feature,) = enc.run(None, {"image": clips["frames"].reshape(B * K, *clips["frames"].shape[2:])})
    local = loc.run(None, {"feature": feature.reshape(-1, k, cfg.d_model), "valid": clips["valid"].reshape(-1, k),
                           "intrinsics": np.repeat(clips["intrinsics"], K // k, axis=0)})
    joints2d, joints3d, obj, hand_type, token = local
    (action,) = glo.run(None, {"token": token.reshape(B, K, -1), "valid": clips["valid"]})
    return {"joints3d": joints3d.reshape(B, K, -1, 3), "object": obj.argmax(-1).reshape(B, K),
            "hand_type": hand_type.argmax(-1).reshape(B, K, -1), "action": action.argmax(-1)}


def generated(cfg):
    from fhtp.train.data.dataset import collate_clips, open_dataset
    from fhtp.train.data.synth import SynthConfig, generate

    import tempfile
    from pathlib import Path

    root = Path(tempfile.mkdtemp()) / "tree"
    generate(SynthConfig(format="fpha", out=str(root), subjects=2, sequences_per_action=1, frame_size=(64, 48),
                         duration_scale=0.3, seed=123, actions=("open_juice_bottle", "pour_milk", "squeeze_sponge",
                                                                "write_with_pen")))
    ds = open_dataset("synth", root, "test", cfg, training=False)
    batch = collate_clips([ds[i] for i in range(len(ds))])
    return {k: batch[k].numpy() for k in ("frames", "valid", "intrinsics")}


def test_int8_agrees_with_fp32_on_fresh_generated_clips(int8):
    cfg = int8.model.cfg
    clips = generated(cfg)
    fp32, q = run_chain(int8.folder, "fp32", clips, cfg), run_chain(int8.folder, "int8", clips, cfg)
    valid = clips["valid"]
    action = float((fp32["action"] == q["action"]).mean())
    obj = float((fp32["object"] == q["object"])[valid].mean())
    shift_mm = float(np.linalg.norm(fp32["joints3d"] - q["joints3d"], axis=-1)[valid].mean() * 1000)
    assert action >= 0.75 and obj >= 0.8 and shift_mm < 5.0, (action, obj, shift_mm)
    recorded = int8.manifest.quantization["agreement"]
    assert recorded["joints_mean_diff_mm"] < 5.0 and recorded["action_updates"] > 0
    assert abs(recorded["joints_mean_diff_mm"] - shift_mm) < 2.0  # the manifest's figure is the same kind of number
    assert int8.manifest.quantization["validation"]["source"].startswith("generated")


def test_manifest_records_agreement_and_mepe_change_against_fp32(int8):
    figures = int8.manifest.quantization["agreement"]
    for key in ("action_agreement", "hand_type_agreement", "object_agreement"):
        assert 0.0 <= figures[key] <= 1.0
    assert figures["mepe_change_mm"] == pytest.approx(figures["mepe_int8_mm"] - figures["mepe_fp32_mm"])
    assert "encoder_int8_only" in figures
    # The encoder's own figures against the transformers' bounds, as the exporter reads them.
    assert int8.manifest.quantization["encoder"]["misses"] == within_bounds(figures["encoder_int8_only"])


def test_int8_is_advised_only_when_faster_and_within_the_bounds():
    within = {"action_agreement": 1.0, "hand_type_agreement": 0.995, "object_agreement": 1.0, "joints_mean_diff_mm": 0.4}
    faster = {"fp32": 0.9, "int8": 0.6}
    assert int8_not_advised({"encoder": {"latency_ms": faster}, "agreement": within}) is None
    slower = int8_not_advised({"encoder": {"latency_ms": {"fp32": 0.56, "int8": 0.84}}, "agreement": within})
    assert "slower than FP32 (0.84 vs 0.56 ms)" in slower
    outside = int8_not_advised({"encoder": {"latency_ms": faster},
                                "agreement": {**within, "hand_type_agreement": 0.92, "joints_mean_diff_mm": 13.0}})
    assert "hand type agreement 0.920 < 0.99" in outside and "joints mean diff mm 13.000 > 1.0" in outside


def test_calibration_from_an_image_folder(tmp_path, int8):
    import cv2

    folder = tmp_path / "calib"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(10):  # 4:3 and 16:9 images of another size: centre-cropped and resized
        h, w = (120, 160) if i % 2 else (90, 160)
        cv2.imwrite(str(folder / f"img_{i}.png"), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    result = export_model(int8.model, tmp_path / "b", int8=True, calibration=folder, check_parity=False)
    assert result.manifest.quantization["encoder"]["calibration"].startswith(f"8 images from {folder}")  # 10 found, whole passes of 8 used
    assert load_manifest(tmp_path / "b").precisions == ["fp32", "int8"]


def test_calibration_folder_of_unreadable_images_is_refused(tmp_path, int8):
    folder = tmp_path / "calib"
    folder.mkdir()
    (folder / "broken.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(ExportError, match="could be read"):
        export_model(int8.model, tmp_path / "b", int8=True, calibration=folder, check_parity=False)
    assert not (tmp_path / "b").exists()


def test_verify_refuses_an_int8_bundle_with_a_changed_int8_graph(int8, tmp_path):
    import shutil

    bundle = tmp_path / "b"
    shutil.copytree(int8.folder, bundle)
    path = bundle / "encoder_int8.onnx"
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF
    path.write_bytes(bytes(data))
    result = CliRunner().invoke(export_cli, ["--verify", str(bundle)])
    assert result.exit_code != 0 and "encoder_int8.onnx" in result.output


def test_verify_accepts_the_intact_int8_bundle(int8):
    result = CliRunner().invoke(export_cli, ["--verify", str(int8.folder)])
    assert result.exit_code == 0, result.output
    assert "fp32, int8" in result.output
