"""fhtp-export: the three graphs follow the contract, the table is baked in, parity holds on
fresh inputs, the manifest carries the facts, and bundles are written atomically and verified.

Small models (support.small_config: k=4, K=8, 64x48) exported once per session: a random-init
one-hand model, a briefly trained two-hand model with attention pooling in its encoder (dynamo
exporter, so both exporters are covered), and a model without a hand-type head.
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from click.testing import CliRunner

from fhtp.export import ExportError, export_bundle
from fhtp.export.cli import main as export_cli
from fhtp.export.graph_export import OPSET, graph_opset
from fhtp.models.checkpoint import Labels, save_checkpoint
from fhtp.models.taxonomy import load_taxonomy
from fhtp.runtime.bundle import (GRAPHS, LOCAL, MANIFEST_NAME, METADATA_KEY, TEXT_TABLE_INITIALIZER, StreamSpec,
                                 load_manifest)
from test_export_support import briefly_trained, export_config, export_model, random_model

ONNX_TYPES = {"uint8": onnx.TensorProto.UINT8, "float32": onnx.TensorProto.FLOAT, "bool": onnx.TensorProto.BOOL}
ORT_TYPES = {"uint8": "tensor(uint8)", "float32": "tensor(float)", "bool": "tensor(bool)"}
RTOL, ATOL = 1e-3, 1e-4


@pytest.fixture(scope="session")
def one_hand(tmp_path_factory):
    # A dilated final stage (stride 16) in the one-hand bundle: the graphs carry dilated convolutions.
    model = random_model(export_config(num_hands=1, backbone_output_stride=16))
    return export_model(model, tmp_path_factory.mktemp("export") / "one_hand")


@pytest.fixture(scope="session")
def two_hands(tmp_path_factory):
    model = briefly_trained(export_config(num_hands=2, encoder_attention_maps=4))
    return export_model(model, tmp_path_factory.mktemp("export") / "two_hands", exporter="dynamo")


@pytest.fixture(scope="session")
def no_head(tmp_path_factory):
    model = random_model(export_config(hand_type_feature="none"))
    return export_model(model, tmp_path_factory.mktemp("export") / "no_head")


@pytest.fixture(params=["one_hand", "two_hands"])
def exported(request):
    return request.getfixturevalue(request.param)


def session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def expected_outputs(spec, has_hand_type):
    return [t for t in spec.outputs if has_hand_type or t.name not in spec.optional_outputs]


# ------------------------------------------------------------------ the contract
def test_bundle_holds_three_graphs_and_a_manifest_that_verifies(exported):
    names = sorted(p.name for p in exported.folder.iterdir())
    assert names == sorted([MANIFEST_NAME, "encoder.onnx", "local.onnx", "global.onnx"])
    manifest = load_manifest(exported.folder, verify=True)
    assert set(manifest.files) == {"encoder.onnx", "local.onnx", "global.onnx"}
    assert manifest.precisions == ["fp32"]


def test_graph_inputs_and_outputs_follow_the_contract_in_onnx(exported):
    manifest = exported.manifest
    for spec in GRAPHS:
        proto = onnx.load(str(exported.folder / spec.file))
        assert graph_opset(proto) == manifest.versions["onnx_opset"] == OPSET
        onnx.checker.check_model(proto, full_check=True)
        for values, tensors in ((proto.graph.input, spec.inputs),
                                (proto.graph.output, expected_outputs(spec, manifest.has_hand_type))):
            assert [v.name for v in values] == [t.name for t in tensors]
            for v, t in zip(values, tensors):
                assert v.type.tensor_type.elem_type == ONNX_TYPES[t.dtype], (spec.name, t.name)
                dims = [d.dim_value if d.HasField("dim_value") else d.dim_param for d in v.type.tensor_type.shape.dim]
                assert tuple(dims) == manifest.resolve_shape(t), (spec.name, t.name)


def test_graphs_run_in_ort_with_contract_types_and_any_batch_size(exported):
    manifest = exported.manifest
    rng = np.random.default_rng(5)
    for spec in GRAPHS:
        sess = session(exported.folder / spec.file)
        assert [(i.name, i.type) for i in sess.get_inputs()] == [(t.name, ORT_TYPES[t.dtype]) for t in spec.inputs]
        for batch in (1, 3):
            free = {"N": batch, "B": batch}
            feeds = {}
            for t in spec.inputs:
                shape = manifest.resolve_shape(t, **free)
                if t.dtype == "uint8":
                    feeds[t.name] = rng.integers(0, 256, shape, dtype=np.uint8)
                elif t.dtype == "bool":
                    feeds[t.name] = np.ones(shape, bool)
                else:
                    feeds[t.name] = rng.standard_normal(shape).astype(np.float32)
            if "intrinsics" in feeds:
                feeds["intrinsics"] = np.tile(np.array([[60, 0, 32], [0, 60, 24], [0, 0, 1]], np.float32), (batch, 1, 1))
            outs = sess.run(None, feeds)
            for out, t in zip(outs, expected_outputs(spec, manifest.has_hand_type)):
                assert out.dtype == np.dtype(t.dtype)
                assert out.shape == manifest.resolve_shape(t, **free), (spec.name, t.name)


def test_local_graph_holds_the_models_text_table_as_a_gathered_initializer(exported):
    proto = onnx.load(str(exported.folder / "local.onnx"))
    tables = [i for i in proto.graph.initializer if i.name == TEXT_TABLE_INITIALIZER]
    assert len(tables) == 1
    table = onnx.numpy_helper.to_array(tables[0])
    cfg = exported.model.cfg
    assert table.shape == (cfg.num_hand_types, cfg.text_dim)
    np.testing.assert_allclose(np.linalg.norm(table, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(table, exported.model.hand_type_text_table.numpy())
    readers = [n for n in proto.graph.node if TEXT_TABLE_INITIALIZER in n.input]
    assert [n.op_type for n in readers] == ["Gather"]
    assert exported.manifest.text_table["rows"] == cfg.num_hand_types


def test_model_without_hand_type_head_exports_no_hand_type_output(no_head):
    proto = onnx.load(str(no_head.folder / "local.onnx"))
    assert [o.name for o in proto.graph.output] == [t.name for t in LOCAL.outputs if t.name != "hand_type_prob"]
    assert not any(i.name == TEXT_TABLE_INITIALIZER for i in proto.graph.initializer)
    assert not no_head.manifest.has_hand_type


def test_graphs_hold_no_training_only_op_and_no_label_input(exported):
    for spec in GRAPHS:
        proto = onnx.load(str(exported.folder / spec.file))
        ops = {n.op_type for n in proto.graph.node}
        assert not ops & {"Dropout", "SoftmaxCrossEntropyLoss", "NegativeLogLikelihoodLoss"}
        assert not any("label" in i.name or "target" in i.name for i in proto.graph.input)


# ------------------------------------------------------------------ parity on fresh inputs
def fresh_clips(cfg, lengths, seed):
    rng = np.random.default_rng(seed)
    B, K = len(lengths), cfg.clip_length
    frames = rng.integers(0, 256, (B, K, cfg.input_height, cfg.input_width, 3), dtype=np.uint8)
    valid = np.arange(K)[None] < np.array(lengths)[:, None]
    fx = rng.uniform(50, 80, B)
    intrinsics = np.zeros((B, 3, 3), np.float32)
    intrinsics[:, 0, 0], intrinsics[:, 1, 1] = fx, fx
    intrinsics[:, 0, 2], intrinsics[:, 1, 2], intrinsics[:, 2, 2] = cfg.input_width / 2 + 1, cfg.input_height / 2 - 2, 1
    return frames, valid, intrinsics


def assert_close(got, want, what):
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL, err_msg=what)


def test_each_graph_matches_pytorch_on_fresh_partly_padded_inputs(exported):
    model, cfg = exported.model, exported.model.cfg
    k, K = cfg.segment_length, cfg.clip_length
    frames, valid, intrinsics = fresh_clips(cfg, [K, k + 1, 1], seed=99)  # full; partly padded segment; one frame
    with torch.no_grad():
        ref = model(torch.from_numpy(frames), torch.from_numpy(valid), torch.from_numpy(intrinsics))
    enc, loc, glo = (session(exported.folder / g.file) for g in GRAPHS)

    (feature,) = enc.run(None, {"image": frames.reshape(-1, *frames.shape[2:])})
    assert_close(feature, ref["features"].reshape(feature.shape).numpy(), "encoder feature")

    S = K // k
    feeds = {"feature": ref["features"].reshape(-1, k, cfg.d_model).numpy(), "valid": valid.reshape(-1, k),
             "intrinsics": np.repeat(intrinsics, S, axis=0)}
    names = [t.name for t in expected_outputs(LOCAL, True)]
    local = dict(zip(names, loc.run(None, feeds)))
    assert_close(local["joints2d"], ref["joints2d"].reshape(-1, k, cfg.num_joints, 2).numpy(), "joints2d")
    assert_close(local["joints3d"], ref["joints3d"].reshape(-1, k, cfg.num_joints, 3).numpy(), "joints3d")
    assert_close(local["object_prob"], ref["object_logits"].softmax(-1).reshape(-1, k, cfg.num_objects).numpy(), "object")
    ref_type = ref["hand_type_logits"].softmax(-1).reshape(local["hand_type_prob"].shape).numpy()
    assert_close(local["hand_type_prob"], ref_type, "hand_type_prob")
    np.testing.assert_array_equal(local["hand_type_prob"].argmax(-1), ref_type.argmax(-1))
    assert_close(local["token"], ref["token"].reshape(-1, k, cfg.d_model).numpy(), "token")

    (action,) = glo.run(None, {"token": ref["token"].numpy(), "valid": valid})
    assert_close(action, ref["action_logits"].softmax(-1).numpy(), "action_prob")
    np.testing.assert_array_equal(action.argmax(-1), ref["action_logits"].argmax(-1).numpy())


def test_export_records_passing_parity_per_graph_and_end_to_end(exported):
    parity = exported.manifest.parity
    assert parity["passed"] is True
    assert parity["tolerance"] == {"rtol": RTOL, "atol": ATOL}
    lengths = parity["inputs"]["valid_lengths"]
    assert max(lengths) == exported.model.cfg.clip_length and min(lengths) % exported.model.cfg.segment_length
    for graph in ("encoder", "local", "global", "end_to_end"):
        assert parity[graph], graph
    e2e = parity["end_to_end"]
    assert e2e["joints3d"]["max_diff_mm"] < 0.1
    assert e2e["action_argmax"]["decisive_disagreements"] == 0
    assert e2e["hand_type_argmax"]["decisive_disagreements"] == 0


def test_export_uses_eval_mode_even_when_given_a_training_model(tmp_path):
    model = random_model(export_config())
    model.train()
    result = export_model(model, tmp_path / "b")  # dropout 0.1: train-mode graphs would not match
    assert result.manifest.parity["passed"]


# ------------------------------------------------------------------ the manifest
def test_manifest_carries_the_model_facts(two_hands):
    m, cfg = two_hands.manifest, two_hands.model.cfg
    assert m.config == cfg.to_dict()
    assert m.labels.to_dict() == {"actions": two_hands.labels.actions, "objects": two_hands.labels.objects,
                                  "hand_types": two_hands.labels.hand_types}
    assert m.input.size == (cfg.input_width, cfg.input_height)
    assert m.input.layout == "NHWC" and m.input.dtype == "uint8"
    assert m.stream == StreamSpec(spacing=cfg.spacing, segment_length=cfg.segment_length, clip_length=cfg.clip_length)
    assert m.hands.hand_names == ("left", "right") and m.hands.typed_hands == ("left", "right")
    assert len(m.hands.joint_names) == 21 and len(m.hands.bones) == 20
    assert m.dims["J"] == 42 and m.dims["Hn"] == 2 and m.dims["T"] == cfg.num_hand_types
    assert m.taxonomy["types"][0]["name"] == m.labels.hand_types[0]
    assert m.versions["torch"] and m.versions["onnxruntime"] and m.created


def test_manifest_counts_flops_and_parameters_per_graph(one_hand):
    cost = one_hand.manifest.cost
    model = one_hand.model
    assert {g: cost[g]["per"] for g in cost} == {"encoder": "frame", "local": "segment", "global": "clip"}
    assert all(cost[g]["flops"] > 0 and cost[g]["macs"] * 2 == cost[g]["flops"] for g in cost)
    assert sum(cost[g]["params"] for g in cost) == sum(p.numel() for p in model.parameters())


def test_fhtp_bench_counts_a_bundle_without_costs_with_the_exporters_counter(one_hand):
    from fhtp.benchmarks.graph_flops import bench_costs

    counted = bench_costs(SimpleNamespace(cost={}), one_hand.model)
    assert counted["source"].startswith("counted by fhtp-bench")
    assert {g: e["flops"] for g, e in counted["graphs"].items()} == {g: e["flops"] for g, e in one_hand.manifest.cost.items()}


def test_default_intrinsics_are_fpha_unless_the_checkpoint_says(one_hand, tmp_path):
    assert one_hand.manifest.default_intrinsics == {"fx": 1395.749023, "fy": 1395.749268, "cx": 935.732544,
                                                    "cy": 540.681030, "width": 1920, "height": 1080}
    camera = {"fx": 600.0, "fy": 601.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    result = export_model(one_hand.model, tmp_path / "b", extra={"default_intrinsics": camera}, check_parity=False)
    assert result.manifest.default_intrinsics == camera
    assert result.manifest.parity["measured"] is False


def test_every_graph_embeds_the_manifest_without_hashes(exported):
    on_disk = json.loads((exported.folder / MANIFEST_NAME).read_text())
    on_disk.pop("files")
    for spec in GRAPHS:
        props = {p.key: p.value for p in onnx.load(str(exported.folder / spec.file)).metadata_props}
        assert json.loads(props[METADATA_KEY]) == on_disk
        assert session(exported.folder / spec.file).get_modelmeta().custom_metadata_map[METADATA_KEY] == props[METADATA_KEY]


# ------------------------------------------------------------------ writing and verifying bundles
def test_existing_output_folder_is_refused_without_force(one_hand):
    with pytest.raises(ExportError, match="exists"):
        export_bundle(one_hand.model, one_hand.labels, load_taxonomy(), one_hand.folder, log=lambda m: None)


def test_force_replaces_a_bundle_but_never_a_folder_that_is_not_one(one_hand, tmp_path):
    target = tmp_path / "bundle"
    target.mkdir()
    (target / MANIFEST_NAME).write_text("{}")
    export_model(one_hand.model, target, force=True, check_parity=False)
    assert load_manifest(target).dims == one_hand.manifest.dims
    other = tmp_path / "photos"
    other.mkdir()
    (other / "holiday.jpg").write_bytes(b"x")
    with pytest.raises(ExportError, match="not an fhtp bundle"):
        export_model(one_hand.model, other, force=True, check_parity=False)
    assert (other / "holiday.jpg").read_bytes() == b"x"


def test_an_interrupted_export_leaves_nothing_behind(one_hand, tmp_path, monkeypatch):
    import fhtp.export.exporter as exporter

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(exporter, "write_manifest", interrupt)
    with pytest.raises(KeyboardInterrupt):
        export_model(one_hand.model, tmp_path / "b", check_parity=False)
    assert list(tmp_path.iterdir()) == []


def copy_bundle(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_verify_accepts_an_intact_bundle_and_its_checkpoint(two_hands, tmp_path):
    ckpt = save_checkpoint(tmp_path / "model.safetensors", two_hands.model, two_hands.labels, load_taxonomy())
    result = CliRunner().invoke(export_cli, ["--verify", str(two_hands.folder), "--checkpoint", str(ckpt)])
    assert result.exit_code == 0, result.output
    assert "parity against model.safetensors" in result.output and "in bounds" in result.output


@pytest.mark.parametrize("graph", ["encoder.onnx", "local.onnx", "global.onnx"])
def test_verify_refuses_a_bundle_with_one_byte_changed(one_hand, tmp_path, graph):
    bundle = copy_bundle(one_hand.folder, tmp_path / "b")
    data = bytearray((bundle / graph).read_bytes())
    data[len(data) // 2] ^= 0x01
    (bundle / graph).write_bytes(bytes(data))
    result = CliRunner().invoke(export_cli, ["--verify", str(bundle)])
    assert result.exit_code != 0
    assert graph in result.output and "hash" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_verify_refuses_a_checkpoint_of_another_model(one_hand, tmp_path):
    other = random_model(export_config(), seed=1)
    ckpt = save_checkpoint(tmp_path / "other.safetensors", other, one_hand.labels, load_taxonomy())
    result = CliRunner().invoke(export_cli, ["--verify", str(one_hand.folder), "--checkpoint", str(ckpt)])
    assert result.exit_code != 0
    assert "other.safetensors" in result.output


# ------------------------------------------------------------------ the CLI
def run_cli(args):
    result = CliRunner().invoke(export_cli, [str(a) for a in args])
    return result.exit_code, result.output


def test_cli_exports_the_best_checkpoint_of_a_run_folder_and_says_so(one_hand, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(run / "best.safetensors", one_hand.model, one_hand.labels, load_taxonomy())
    code, out = run_cli([run, "--out", tmp_path / "bundle", "--no-parity"])
    assert code == 0, out
    assert f"{run} is a run folder: using its best.safetensors" in out
    assert (tmp_path / "bundle" / MANIFEST_NAME).is_file()


def test_cli_exports_a_checkpoint_and_prints_sizes_timings_and_next_steps(two_hands, tmp_path):
    ckpt = save_checkpoint(tmp_path / "model.safetensors", two_hands.model, two_hands.labels, load_taxonomy(),
                           extra={"default_intrinsics": {"fx": 500, "fy": 500, "cx": 320, "cy": 240,
                                                         "width": 640, "height": 480}})
    code, out = run_cli([ckpt, "--out", tmp_path / "bundle"])
    assert code == 0, out
    for name in ("encoder.onnx", "local.onnx", "global.onnx"):
        assert name in out and " MB" in out
    assert "fhtp-run" in out and "fhtp-bench" in out
    manifest = load_manifest(tmp_path / "bundle")
    assert manifest.default_intrinsics["width"] == 640
    assert list(manifest.labels.actions) == two_hands.labels.actions


def test_cli_exports_a_random_init_preset(tmp_path):
    code, out = run_cli(["--preset", "tiny", "--random-init", "--out", tmp_path / "b",
                         "--set", "clip_length=16", "--set", "text_encoder=onehot", "--set", "text_dim=31"])
    assert code == 0, out
    manifest = load_manifest(tmp_path / "b")
    assert manifest.config["preset"] == "tiny" and manifest.dims["K"] == 16
    assert manifest.labels.actions[0] == "action_00"


def assert_one_line_failure(code, out, *fragments):
    assert code != 0
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    for fragment in fragments:
        assert fragment in lines[0], out


def test_cli_refuses_a_missing_checkpoint(tmp_path):
    code, out = run_cli([tmp_path / "nope.safetensors", "--out", tmp_path / "b"])
    assert_one_line_failure(code, out, "nope.safetensors", "not found")
    assert not (tmp_path / "b").exists()


def test_cli_refuses_an_unreadable_checkpoint(tmp_path):
    bad = tmp_path / "garbage.safetensors"
    bad.write_bytes(b"\x00\x01 not a checkpoint")
    code, out = run_cli([bad, "--out", tmp_path / "b"])
    assert_one_line_failure(code, out, "garbage.safetensors")
    assert not (tmp_path / "b").exists()


def test_cli_refuses_a_pickle_without_unpickling_it(tmp_path):
    import pickle

    marker = tmp_path / "executed"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    bad = tmp_path / "model.pt"
    bad.write_bytes(pickle.dumps({"state_dict": Payload()}, protocol=2))
    code, out = run_cli([bad, "--out", tmp_path / "b"])
    assert_one_line_failure(code, out, "model.pt", "pickle")
    assert not marker.exists() and not (tmp_path / "b").exists()


def test_cli_refuses_weights_that_do_not_fit_their_config(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file

    model = random_model(export_config())
    ckpt = save_checkpoint(tmp_path / "model.safetensors", model, Labels.generic(model.cfg), load_taxonomy())
    with safe_open(str(ckpt), framework="pt") as f:
        metadata = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    tensors["action_classifier.weight"] = torch.zeros(3, model.cfg.d_model)
    save_file(tensors, str(ckpt), metadata=metadata)
    code, out = run_cli([ckpt, "--out", tmp_path / "b"])
    assert_one_line_failure(code, out, "model.safetensors", "action_classifier.weight")
    assert not (tmp_path / "b").exists()


def test_cli_refuses_an_existing_output_folder(one_hand):
    before = sorted(p.name for p in one_hand.folder.iterdir())
    code, out = run_cli(["--preset", "tiny", "--random-init", "--out", one_hand.folder])
    assert_one_line_failure(code, out, str(one_hand.folder), "--force")
    assert sorted(p.name for p in one_hand.folder.iterdir()) == before


def test_cli_refuses_a_calibration_folder_without_images(tmp_path):
    empty = tmp_path / "calib"
    empty.mkdir()
    (empty / "notes.txt").write_text("no images here")
    code, out = run_cli(["--preset", "tiny", "--random-init", "--out", tmp_path / "b", "--int8", "--calib", empty])
    assert_one_line_failure(code, out, str(empty), "no images")
    assert not (tmp_path / "b").exists()


def test_parity_out_of_bounds_fails_the_export_and_leaves_no_bundle(one_hand, tmp_path, monkeypatch):
    import fhtp.export.exporter as exporter
    from fhtp.export.parity import Tolerance

    monkeypatch.setattr(exporter, "Tolerance", lambda: Tolerance(rtol=0.0, atol=1e-12))  # nothing is that exact
    with pytest.raises(ExportError, match="parity out of bounds"):
        export_model(one_hand.model, tmp_path / "b")
    assert list(tmp_path.iterdir()) == []


def test_verify_refuses_a_manifest_edited_after_export(one_hand, tmp_path):
    bundle = copy_bundle(one_hand.folder, tmp_path / "b")
    data = json.loads((bundle / MANIFEST_NAME).read_text())
    data["labels"]["actions"][0] = "something else"
    (bundle / MANIFEST_NAME).write_text(json.dumps(data))
    result = CliRunner().invoke(export_cli, ["--verify", str(bundle)])
    assert result.exit_code != 0 and "differ" in result.output
