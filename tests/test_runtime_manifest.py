"""The typed manifest: one source for each fact, every field validated when a bundle is
loaded (before the first frame), one line naming the field, exit 1. Runs on copies of the
shipped demo bundle (exported by an earlier fhtp), so nothing is exported here."""
from __future__ import annotations

import hashlib
import json

import onnxruntime as ort
import pytest
from click.testing import CliRunner

from fhtp.runtime import cli
from fhtp.runtime.bundle import (GLOBAL, GRAPHS, LOCAL, METADATA_KEY, BundleError, Manifest, load_manifest,
                                 read_metadata_props)
from fhtp.runtime.engine import Engine, EngineOptions
from fhtp.runtime.graph_runners import OrtGraph
from fhtp.runtime.sessions import SessionSettings
from runtime_support import DEMO_BUNDLE, demo_bundle_copy, write_clip


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return write_clip(tmp_path_factory.mktemp("clips") / "clip.avi", frames=20, width=160, height=90)


def fhtp_run(*args):
    return CliRunner().invoke(cli.main, [str(a) for a in args])


def assert_refused(result, needle, code=1):
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fhtp-run: error:") and needle in lines[0], result.stderr
    assert "Traceback" not in result.output


# ------------------------------------------------------------------ one source per fact
def test_an_old_bundle_loads_and_its_manifest_is_written_back_unchanged():
    manifest = load_manifest(DEMO_BUNDLE)
    on_disk = json.loads((DEMO_BUNDLE / "manifest.json").read_text())
    written = manifest.to_dict()
    assert {key: written[key] for key in on_disk} == on_disk  # newer fields may be added, none changed
    assert (manifest.stream.segment_length, manifest.stream.clip_length, manifest.stream.spacing) == (8, 32, 2)
    assert manifest.input.size == (256, 144) and manifest.hands.hand_names == ("right",)


def test_dims_are_derived_from_the_sections_they_come_from():
    m = load_manifest(DEMO_BUNDLE)
    assert m.dims == {"C": m.feature_width, "D": m.token_width, "J": 21 * m.hands.num_hands,
                      "Hn": len(m.hands.typed_hands), "T": len(m.labels.hand_types), "O": len(m.labels.objects),
                      "A": len(m.labels.actions), "k": m.stream.segment_length, "K": m.stream.clip_length,
                      "H": m.input.height, "W": m.input.width}
    assert m.resolve_shape(LOCAL.outputs[0], B=1) == (1, 8, 21, 2)


def test_a_manifest_without_dims_still_loads_its_facts_from_the_sections():
    data = json.loads((DEMO_BUNDLE / "manifest.json").read_text())
    del data["dims"]
    m = Manifest.from_dict(data)
    assert m.dims["k"] == 8 and m.dims["C"] == data["config"]["d_model"]


def test_the_sections_are_frozen():
    m = load_manifest(DEMO_BUNDLE)
    with pytest.raises(AttributeError):
        m.stream.segment_length = 4


# ------------------------------------------------------------------ every field checked, naming it
def _set(path, value):
    def edit(m):
        *parents, key = path.split(".")
        node = m
        for p in parents:
            node = node[p]
        if value is _DELETE:
            del node[key]
        else:
            node[key] = value
    return edit


_DELETE = object()


def _shorten_actions(m):
    m["labels"]["actions"].pop()


def _rename_label(m):
    m["labels"]["objects"][0] = "edited name"


@pytest.mark.parametrize("edit, needle", [
    (_set("stream.spacing", 0), "stream.spacing must be a whole number >= 1, got 0"),
    (_set("stream.spacing", "two"), "stream.spacing must be a whole number >= 1, got 'two'"),
    (_set("stream.clip_length", 20), "stream.clip_length must be a multiple of stream.segment_length (8)"),
    (_set("labels.actions", _DELETE), "labels.actions is missing"),
    (_set("config", None), "config must be a JSON object, got null"),
    (_set("hands.num_hands", 2), "hands.hand_names must name each of the 2 hand(s)"),
    (_set("input.color_order", "YUV"), "input.color_order must be 'RGB' or 'BGR'"),
    (_shorten_actions, "dims.A is 18 but labels.actions gives 17"),
    (_set("dims.k", 16), "dims.k is 16 but stream.segment_length gives 8"),
    (_set("config.segment_length", 16), "config.segment_length is 16 but stream.segment_length gives 8"),
    (_rename_label, "labels.objects differs from the manifest inside encoder.onnx"),
    (_set("default_intrinsics.fx", -5.0), "default_intrinsics: focal lengths must be positive"),
    (_set("precisions", ["fp16"]), "precisions must list some of"),
])
def test_a_bad_manifest_field_is_refused_before_the_first_frame_naming_it(tmp_path, clip, edit, needle):
    bundle = demo_bundle_copy(tmp_path / "bundle", edit=edit)
    result = fhtp_run(clip, "--model", bundle, "--out", tmp_path / "out")
    assert_refused(result, needle, code=1)
    assert not (tmp_path / "out" / "results.jsonl").exists()


def test_label_lists_are_checked_against_the_graph_output_shapes(tmp_path):
    # A manifest consistent in itself (labels, config and dims agree) whose action list does
    # not fit global.onnx: the engine names the field when it loads the graph.
    data = json.loads((DEMO_BUNDLE / "manifest.json").read_text())
    data["labels"]["actions"].append("one more")
    data["config"]["num_actions"] = data["dims"]["A"] = 19
    manifest = Manifest.from_dict(data, source=str(DEMO_BUNDLE / "manifest.json"))
    with pytest.raises(BundleError, match=r"labels\.actions gives A=19, but global\.onnx has 18"):
        OrtGraph(GLOBAL, DEMO_BUNDLE / "global.onnx", manifest, SessionSettings(intra_op_threads=1), "fp32", {"B": 1})


# ------------------------------------------------------------------ files stay inside the bundle
def test_a_files_entry_outside_the_bundle_is_refused_before_it_is_read(tmp_path, clip):
    outside = tmp_path / "outside.txt"
    outside.write_text("not part of any bundle\n")
    digest = hashlib.sha256(outside.read_bytes()).hexdigest()
    bundle = demo_bundle_copy(tmp_path / "b" / "bundle", edit=lambda m: m["files"].update({"../../outside.txt": digest}))
    assert_refused(fhtp_run(clip, "--model", bundle, "--out", tmp_path / "out"),
                   "files entry '../../outside.txt' does not name a file inside the bundle folder")


def test_a_files_entry_that_links_outside_the_bundle_is_refused(tmp_path, clip):
    outside = tmp_path / "outside.txt"
    outside.write_text("secret\n")
    digest = hashlib.sha256(outside.read_bytes()).hexdigest()
    bundle = demo_bundle_copy(tmp_path / "bundle", edit=lambda m: m["files"].update({"notes.txt": digest}))
    (bundle / "notes.txt").symlink_to(outside)
    assert_refused(fhtp_run(clip, "--model", bundle, "--out", tmp_path / "out"),
                   "files entry 'notes.txt' resolves outside the bundle folder")


# ------------------------------------------------------------------ only the chosen precision's files
def test_a_missing_int8_graph_does_not_stop_an_fp32_run(tmp_path, clip):
    bundle = demo_bundle_copy(tmp_path / "bundle", drop=("local_int8.onnx",))
    result = fhtp_run(clip, "--model", bundle, "--out", tmp_path / "out", "--threads", "1")
    assert result.exit_code == 0, result.output
    assert_refused(fhtp_run(clip, "--model", bundle, "--out", tmp_path / "int8", "--precision", "int8"),
                   "local_int8.onnx: graph missing from the bundle")


def test_every_file_that_exists_is_hashed_even_of_another_precision(tmp_path):
    bundle = demo_bundle_copy(tmp_path / "bundle")
    data = bytearray((bundle / "global_int8.onnx").read_bytes())
    data[len(data) // 2] ^= 1
    (bundle / "global_int8.onnx").write_bytes(bytes(data))
    with pytest.raises(BundleError, match="global_int8.onnx: hash does not match"):
        load_manifest(bundle, precision="fp32")


def test_the_engine_loads_only_the_graphs_of_its_precision(tmp_path):
    bundle = demo_bundle_copy(tmp_path / "bundle", drop=("encoder_int8.onnx", "local_int8.onnx", "global_int8.onnx"))
    engine = Engine.load(bundle, EngineOptions(intra_op_threads=1))
    assert engine.k == 8 and engine.labels.actions[0] == "open_juice_bottle"


# ------------------------------------------------------------------ the embedded copy
def test_the_metadata_reader_agrees_with_onnx_runtime():
    for spec in GRAPHS:
        path = DEMO_BUNDLE / spec.file
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        assert read_metadata_props(path) == dict(session.get_modelmeta().custom_metadata_map)
        assert METADATA_KEY in read_metadata_props(path)


def test_a_graph_without_an_embedded_manifest_is_refused(tmp_path):
    import onnx

    bundle = demo_bundle_copy(tmp_path / "bundle")
    proto = onnx.load_model(str(bundle / "global.onnx"))
    del proto.metadata_props[:]
    onnx.save_model(proto, str(bundle / "global.onnx"))
    data = json.loads((bundle / "manifest.json").read_text())
    data["files"]["global.onnx"] = hashlib.sha256((bundle / "global.onnx").read_bytes()).hexdigest()
    (bundle / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(BundleError, match="global.onnx: carries no fhtp_manifest metadata"):
        load_manifest(bundle, precision="fp32")


def test_an_edited_manifest_is_refused_even_without_hash_checks(tmp_path):
    bundle = demo_bundle_copy(tmp_path / "bundle", edit=_set("hands.joint_names", ["j"] * 21))
    with pytest.raises(BundleError, match="hands.joint_names differs from the manifest inside encoder.onnx"):
        Engine.load(bundle, EngineOptions(verify=False))
