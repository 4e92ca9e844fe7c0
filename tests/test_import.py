"""Importing official HTT checkpoints: the imported model computes the official forward, the
layout variants are told apart, and anything that does not map exactly is refused, listed."""
import collections

import pytest
import torch

from test_import_support import (ACTIONS, OBJECTS, SMALL, max_differences, official_state, save_official_checkpoint,
                                 with_module_prefix)
from fhtp.models.official import OfficialImportError, convert_official_state, detect_layout, import_official

TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def htt_state():
    return official_state("htt", hands=1, seed=0)


@pytest.fixture(scope="module")
def htt_file(htt_state, tmp_path_factory):
    path = tmp_path_factory.mktemp("official") / "checkpoint_45.pth"
    save_official_checkpoint(path, htt_state)
    return path


def convert(state, dataset="fpha", **kw):
    return convert_official_state(state, dataset, ACTIONS, OBJECTS, overrides=SMALL, **kw)


def assert_all_within(diffs: dict, tolerance: float = TOLERANCE):
    numeric = {k: v for k, v in diffs.items() if k != "distinct_hand_types"}
    assert max(numeric.values()) < tolerance, numeric


def test_an_htt_fpha_checkpoint_computes_the_official_forward(htt_state, htt_file):
    result = import_official(htt_file, "fpha", ACTIONS, OBJECTS, overrides=SMALL)
    assert result.report.kind == "htt" and result.report.epoch == 45
    assert "StepLR" in result.report.optimizer_state
    assert result.model.cfg.hand_type_feature == "none" and result.model.cfg.num_hands == 1
    assert_all_within(max_differences(result.model, htt_state, "htt"))


def test_an_htt_h2o_checkpoint_saved_under_dataparallel_computes_the_official_forward(tmp_path):
    state = official_state("htt", hands=2, objects=5, actions=6, seed=3)
    path = tmp_path / "h2o.pth"
    save_official_checkpoint(path, with_module_prefix(state))
    result = import_official(path, "h2o", ACTIONS, OBJECTS, overrides=SMALL)
    assert result.report.module_prefix_stripped and result.model.cfg.num_joints == 42
    assert_all_within(max_differences(result.model, state, "htt"))


def test_the_module_prefix_is_stripped_to_the_same_weights(htt_state):
    plain = convert(htt_state).model.state_dict()
    prefixed = convert(with_module_prefix(htt_state)).model.state_dict()
    assert plain.keys() == prefixed.keys()
    for key in plain:
        torch.testing.assert_close(plain[key], prefixed[key], rtol=0, atol=0)


def test_torchvision_resnet18_keys_map_onto_the_encoder(htt_state):
    import torchvision

    torch.manual_seed(5)
    resnet = torchvision.models.resnet18(weights=None).eval()
    for m in resnet.modules():
        if isinstance(m, torch.nn.BatchNorm2d):  # non-trivial statistics, so a wrong map would show
            m.running_mean.normal_(0, 0.1)
            m.running_var.uniform_(0.5, 1.5)
    state = collections.OrderedDict((k, v) for k, v in htt_state.items() if not k.startswith("meshregnet."))
    state.update(("meshregnet.base_net." + k, v) for k, v in resnet.state_dict().items())
    model = convert(state).model.eval()
    images = torch.rand(3, 3, 48, 64) - 0.5
    trunk = torch.nn.Sequential(*list(resnet.children())[:-1])  # everything but fc: the pooled feature
    with torch.no_grad():
        torch.testing.assert_close(model.encoder(images), trunk(images).flatten(1), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kind, hands, layers", [("htt", 1, (2, 2)), ("htt", 2, (1, 3)), ("fhtp", 1, (2, 2)),
                                                 ("fhtp", 2, (2, 2)), ("fhtp-fpha", 1, (2, 1))])
def test_the_layout_variants_are_told_apart_by_keys_and_shapes(kind, hands, layers):
    layout = detect_layout(official_state(kind, hands=hands, objects=7, actions=9, hand_types=24, ff=48,
                                          layers=layers), "ckpt")
    assert (layout.kind, layout.num_joints, layout.num_objects, layout.num_actions) == (kind, 21 * hands, 7, 9)
    assert (layout.d_model, layout.ff_dim, layout.local_layers, layout.global_layers) == (512, 48, *layers)
    assert layout.num_hand_types == (None if kind == "htt" else 24)


def _mutated(state, drop=(), **changes):
    out = collections.OrderedDict((k, v) for k, v in state.items() if k not in drop)
    out.update(changes)
    return out


@pytest.mark.parametrize("change, message", [
    (dict(extra={"meshregnet.base_net.layer9.weight": torch.zeros(3)}), r"unmapped meshregnet\.base_net\.layer9\.weight"),
    (dict(extra={"optimizer_shadow": torch.zeros(3)}), r"unmapped optimizer_shadow"),
    (dict(extra={"olabel_to_action_input.weight": torch.zeros(512, 4)}),
     r"mismatched olabel_to_action_input\.weight \(512, 4\) vs object_to_token\.weight \(512, 5\)"),
    (dict(drop=("transformer_action.encoder.norm.bias",)), r"missing global_transformer\.norm\.bias"),
    (dict(extra={"transformer_action.encoder.layers.0.linear1.weight": torch.zeros(64, 512)}),
     r"mismatched transformer_action\.encoder\.layers\.0\.linear1\.weight \(64, 512\) vs"),
    (dict(extra={"transformer_pe.pe": torch.rand(1, 5000, 512)}), r"transformer_pe\.pe: not the sinusoidal table"),
    (dict(extra={"action_token": torch.zeros(1, 1, 256)}), r"action_token is 256 wide but the ResNet-18 feature is 512"),
    (dict(extra={"hlabel_concat_to_action_input.weight": torch.zeros(512, 1024)}),
     r"no hand_type_classification: neither the HTT nor an FHTP layout"),
    (dict(extra={"concat_to_action_input.weight": torch.zeros(512, 2048)}), r"takes 2048 inputs; the HTT layout"),
    (dict(extra={"meshregnet.base_net.layer1.0.conv3.weight": torch.zeros(1)}), r"not the ResNet-18"),
    (dict(extra={"image_to_hand_pose.mlp.4.weight": torch.zeros(60, 512)}), r"has 60 rows"),
])
def test_what_does_not_map_exactly_is_refused_and_named(htt_state, change, message):
    state = _mutated(htt_state, change.get("drop", ()), **change.get("extra", {}))
    with pytest.raises(OfficialImportError, match=message) as err:
        convert(state)
    assert "\n" not in str(err.value)


def test_all_problems_are_listed_at_once(htt_state):
    state = _mutated(htt_state, ("action_classification.classifier.bias",), stray=torch.zeros(1),
                     **{"object_to_token_typo.weight": torch.zeros(1)})
    with pytest.raises(OfficialImportError, match=r"3 problems, nothing written") as err:
        convert(state)
    for part in ("unmapped stray", "unmapped object_to_token_typo.weight", "missing action_classifier.bias"):
        assert part in str(err.value)


def test_a_state_dict_of_something_else_is_refused():
    with pytest.raises(OfficialImportError, match="not a state_dict of the official HTT/FHTP code"):
        convert({"fc.weight": torch.zeros(2, 2)})


@pytest.mark.parametrize("dataset, want", [("h2o", "use --dataset fpha"), ("epic", "must be fpha or h2o")])
def test_the_dataset_must_agree_with_the_number_of_hands(htt_state, dataset, want):
    with pytest.raises(OfficialImportError, match=want):
        convert(htt_state, dataset)


def test_label_names_must_fit_the_checkpoint(htt_state):
    with pytest.raises(OfficialImportError, match="5 action names for a checkpoint with 6 actions"):
        convert_official_state(htt_state, "fpha", ACTIONS[:5], OBJECTS, labels_source="--labels a.json")


@pytest.mark.parametrize("override, message", [("d_model=256", "--set d_model: fixed by the official weights"),
                                               ("clip_length=10", "clip_length.*multiple of segment_length")])
def test_only_settings_the_weights_do_not_fix_can_be_set(htt_state, override, message):
    with pytest.raises(OfficialImportError, match=message):
        convert_official_state(htt_state, "fpha", ACTIONS, OBJECTS, overrides=["segment_length=4", override])


def test_an_imported_model_keeps_htt_preprocessing_and_decoding(htt_state):
    cfg = convert_official_state(htt_state, "fpha", ACTIONS, OBJECTS).model.cfg
    assert (cfg.input_width, cfg.input_height, cfg.color_order) == (480, 270, "RGB")
    assert tuple(cfg.input_mean) == (0.5, 0.5, 0.5) and tuple(cfg.input_std) == (1.0, 1.0, 1.0)
    assert (cfg.pose_scale_px, cfg.depth_scale, cfg.depth_offset_m) == (100.0, 1e-4, 0.4)
    assert (cfg.segment_length, cfg.clip_length, cfg.spacing, cfg.dropout) == (16, 128, 2, 0.0)
