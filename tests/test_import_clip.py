"""Importing official FHTP checkpoints: the text table rebuilt from their clip_model.* weights,
the fusion fold, the htt_fpha variant, H2O's right-hand-only hand type and --official-eval.

A random CLIP ViT-B/32 (151M values, two thirds of its tensors float16) is built once for
this module; only three imports rebuild a table from it."""
import pytest
import torch
import torch.nn.functional as F

from test_import_support import (ACTIONS, OBJECTS, OFFICIAL_HAND_TYPES, SMALL, max_differences,
                                 official_state, openai_clip_vit_b32_state, openai_clip_encode_text,
                                 save_official_checkpoint, with_module_prefix, with_varied_hand_types)
from fhtp.models.official import OfficialImportError, convert_official_state, import_official
from fhtp.models.official.clip import check_clip_state

TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def clip_state():
    return openai_clip_vit_b32_state(seed=0)


@pytest.fixture(scope="module")
def clip_text_features(clip_state):
    """OpenAI's encode_text of the official label names, re-stated (unnormalised, float32)."""
    import open_clip

    tokens = open_clip.get_tokenizer("ViT-B-32-quickgelu")(OFFICIAL_HAND_TYPES)
    with torch.no_grad():
        return openai_clip_encode_text(clip_state, tokens)


@pytest.fixture(scope="module")
def fhtp_fpha(clip_state, tmp_path_factory):
    """An FHTP (models/htt.py) FPHA checkpoint file, with its optimizer and pickled StepLR."""
    state = with_varied_hand_types(official_state("fhtp", hands=1, seed=11, clip=clip_state))
    path = tmp_path_factory.mktemp("official") / "fhtp_fpha.pth"
    save_official_checkpoint(path, state)
    return state, path


@pytest.fixture(scope="module")
def fhtp_fpha_imported(fhtp_fpha):
    return import_official(fhtp_fpha[1], "fpha", ACTIONS, OBJECTS, overrides=SMALL)


def assert_all_within(diffs: dict):
    assert diffs["distinct_hand_types"] >= 2, "the clip should exercise more than one table row"
    numeric = {k: v for k, v in diffs.items() if k != "distinct_hand_types"}
    assert max(numeric.values()) < TOLERANCE, numeric


def test_the_text_table_is_openai_clip_encode_text_of_the_official_names(fhtp_fpha_imported, clip_text_features):
    table = fhtp_fpha_imported.model.hand_type_text_table
    assert table.shape == (24, 512)
    torch.testing.assert_close(table, F.normalize(clip_text_features, dim=1), rtol=0, atol=1e-5)
    assert fhtp_fpha_imported.labels.hand_types == OFFICIAL_HAND_TYPES
    clip = fhtp_fpha_imported.report.clip
    assert clip.num_tensors == 302 and 0.6 < clip.num_float16 / clip.num_tensors < 0.7


def test_fhtp_with_the_prior_computes_the_official_training_forward(fhtp_fpha, fhtp_fpha_imported,
                                                                     clip_text_features):
    cfg = fhtp_fpha_imported.model.cfg
    assert (cfg.hand_type_feature, cfg.hand_type_input, cfg.num_typed_hands) == ("text", "image", 1)
    folded = [m for m in fhtp_fpha_imported.report.mapped if m.target == "fusion.weight"]
    assert folded and folded[0].how.startswith("folded exactly")
    assert_all_within(max_differences(fhtp_fpha_imported.model, fhtp_fpha[0], "fhtp", train=True,
                                      text_features=clip_text_features))


def test_official_eval_computes_the_official_evaluation_forward(fhtp_fpha, clip_text_features):
    result = convert_official_state(fhtp_fpha[0], "fpha", ACTIONS, OBJECTS, overrides=SMALL, official_eval=True)
    cfg = result.model.cfg
    assert cfg.hand_type_feature == "aux" and not hasattr(result.model, "hand_type_text_table")
    assert any("--official-eval: hand_type_feature=aux" in n for n in result.report.notes)
    assert_all_within(max_differences(result.model, fhtp_fpha[0], "fhtp", train=False,
                                      text_features=clip_text_features))


@pytest.fixture(scope="module")
def fhtp_fpha_variant(clip_state):
    return with_varied_hand_types(official_state("fhtp-fpha", hands=1, seed=12, clip=clip_state))


def test_the_htt_fpha_variant_computes_its_official_forward(fhtp_fpha_variant, clip_text_features):
    result = convert_official_state(fhtp_fpha_variant, "fpha", ACTIONS, OBJECTS, overrides=SMALL)
    assert result.report.kind == "fhtp-fpha"
    assert_all_within(max_differences(result.model, fhtp_fpha_variant, "fhtp-fpha", text_features=clip_text_features))


def test_official_eval_keeps_the_prior_of_the_htt_fpha_variant_whose_evaluation_uses_it(fhtp_fpha_variant):
    result = convert_official_state(fhtp_fpha_variant, "fpha", ACTIONS, OBJECTS, overrides=SMALL, official_eval=True)
    assert result.model.cfg.hand_type_feature == "text"
    assert any("changes nothing for the htt_fpha layout" in n for n in result.report.notes)


def test_h2o_types_the_right_hand_only_and_computes_the_official_forward(clip_state, clip_text_features):
    state = with_varied_hand_types(official_state("fhtp", hands=2, seed=13, clip=clip_state))
    result = convert_official_state(with_module_prefix(state), "h2o", ACTIONS, OBJECTS, overrides=SMALL)
    cfg = result.model.cfg
    assert cfg.num_hands == 2 and cfg.hand_type_right_only and cfg.num_typed_hands == 1
    assert any("types the right hand only" in n for n in result.report.notes)
    assert_all_within(max_differences(result.model, state, "fhtp", text_features=clip_text_features))


def test_scripted_clip_extras_are_ignored_and_reported(clip_state):
    extras = {"input_resolution": torch.tensor(224), "context_length": torch.tensor(77),
              "vocab_size": torch.tensor(49408)}
    _, weights = check_clip_state({**clip_state, **extras}, "ckpt")
    assert set(weights.extras) == set(extras) and weights.num_tensors == 302


@pytest.mark.parametrize("change, message", [
    ({"transformer.resblocks.12.ln_1.weight": torch.zeros(512)}, r"unmapped clip_model\.transformer\.resblocks\.12"),
    ({"text_projection": torch.zeros(512, 768)}, r"mismatched clip_model\.text_projection \(512, 768\) vs"),
])
def test_a_clip_that_is_not_vit_b32_is_refused_and_named(clip_state, change, message):
    with pytest.raises(OfficialImportError, match=message):
        check_clip_state({**clip_state, **change}, "ckpt")


def test_an_fhtp_checkpoint_without_its_clip_weights_is_refused(clip_state):
    state = official_state("fhtp", hands=1, seed=14)
    with pytest.raises(OfficialImportError, match="without its clip_model.* weights.*--official-eval"):
        convert_official_state(state, "fpha", ACTIONS, OBJECTS)


def test_an_imported_fhtp_run_directory_exports_with_its_text_table_baked_in(fhtp_fpha, tmp_path):
    import json

    import onnx
    from click.testing import CliRunner
    from onnx import numpy_helper

    from fhtp.export.cli import main as export_main
    from fhtp.models.official import write_run_dir

    result = convert_official_state(fhtp_fpha[0], "fpha", ACTIONS, OBJECTS, overrides=SMALL)
    checkpoint = write_run_dir(result, tmp_path / "run")
    exported = CliRunner().invoke(export_main, [str(checkpoint), "--out", str(tmp_path / "bundle")])
    assert exported.exit_code == 0, exported.output
    manifest = json.loads((tmp_path / "bundle" / "manifest.json").read_text())
    assert manifest["labels"]["hand_types"] == OFFICIAL_HAND_TYPES
    local = onnx.load(str(tmp_path / "bundle" / "local.onnx"))
    tables = [numpy_helper.to_array(t) for t in local.graph.initializer if tuple(t.dims) == (24, 512)]
    assert any(torch.allclose(torch.from_numpy(t.copy()).float(), result.model.hand_type_text_table, atol=1e-7)
               for t in tables)
