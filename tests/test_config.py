"""FHTPConfig: presets, overrides, validation, JSON round trip."""
import json

import pytest

from fhtp.models.config import ConfigError, FHTPConfig, available_presets, preset_config


def test_presets_exist_and_describe_the_paper_and_tiny_models():
    assert {"paper-fpha", "paper-h2o", "tiny"} <= set(available_presets())
    fpha, h2o, tiny = preset_config("paper-fpha"), preset_config("paper-h2o"), preset_config("tiny")
    assert (fpha.input_width, fpha.input_height, fpha.backbone, fpha.d_model) == (480, 270, "resnet18", 512)
    assert (fpha.num_heads, fpha.ff_dim, fpha.local_layers, fpha.global_layers) == (8, 2048, 2, 2)
    assert (fpha.segment_length, fpha.clip_length, fpha.spacing) == (16, 128, 2)
    assert fpha.input_mean == (0.5, 0.5, 0.5) and fpha.input_std == (1.0, 1.0, 1.0)
    assert fpha.num_joints == 21 and h2o.num_joints == 42
    assert (tiny.d_model, tiny.segment_length, tiny.clip_length) == (128, 8, 32)


def test_config_round_trips_through_json():
    cfg = preset_config("paper-h2o", hand_type_feature="probs", global_cues=("pose", "object"))
    again = FHTPConfig.from_json(cfg.to_json())
    assert again == cfg
    assert json.loads(cfg.to_json())["global_cues"] == ["pose", "object"]


def test_overrides_parse_types_and_lists():
    cfg = preset_config("tiny").with_overrides(["d_model=64", "dropout=0.2", "global_cues=hand_feature,object",
                                                "freeze_backbone_bn=true", "backbone_pretrained=none"])
    assert cfg.d_model == 64 and cfg.dropout == 0.2 and cfg.global_cues == ("hand_feature", "object")
    assert cfg.freeze_backbone_bn is True and cfg.backbone_pretrained is None


def test_a_config_that_names_the_hand_feature_cue_image_still_loads():
    old = {**preset_config("tiny").to_dict(), "global_cues": ["image", "object"]}  # the name before it was renamed
    assert FHTPConfig.from_dict(old).global_cues == ("hand_feature", "object")
    assert FHTPConfig.from_json(json.dumps(old)).to_dict()["global_cues"] == ["hand_feature", "object"]


@pytest.mark.parametrize("override, field", [
    ("d_model=abc", "d_model"),
    ("clip_length=30", "clip_length"),
    ("hand_type_feature=words", "hand_type_feature"),
    ("global_cues=image,sound", "global_cues"),
    ("num_hands=3", "num_hands"),
])
def test_bad_override_names_the_field(override, field):
    with pytest.raises(ConfigError, match=field):
        preset_config("tiny").with_overrides([override])


def test_unknown_field_and_unknown_preset_are_refused():
    with pytest.raises(ConfigError, match="unknown config field"):
        FHTPConfig.from_dict({"nonsense": 1})
    with pytest.raises(ConfigError, match="unknown preset"):
        preset_config("huge")
    with pytest.raises(ConfigError, match="key=value"):
        preset_config("tiny").with_overrides(["d_model"])
