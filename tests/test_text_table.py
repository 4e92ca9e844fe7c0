"""The hand-type text-embedding table: normalised, deterministic, loaded from local files only."""
import numpy as np
import pytest
import torch

from fhtp.models.config import preset_config
from fhtp.models.taxonomy import load_taxonomy
from fhtp.models.text_table import (TextEncoderError, build_text_table, clip_text_keys, clip_text_table)


@pytest.fixture(scope="module")
def random_clip(tmp_path_factory):
    """A randomly initialised ViT-B-32 and its text tower saved as a local weights file."""
    import open_clip
    from safetensors.torch import save_file

    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-32", pretrained=None)
    path = tmp_path_factory.mktemp("clip") / "vit-b-32-text.safetensors"
    state = model.state_dict()
    save_file({k: state[k].contiguous() for k in clip_text_keys(model)}, str(path))
    return model, path


def test_clip_table_from_a_local_weights_file_equals_the_in_memory_model(random_clip):
    import open_clip

    model, path = random_clip
    taxonomy = load_taxonomy()
    cfg = preset_config("paper-fpha", text_pretrained=str(path), text_prompt="a hand: {name}")
    from_file = build_text_table(cfg, taxonomy)
    in_memory = clip_text_table(model, open_clip.get_tokenizer("ViT-B-32"), list(from_file.prompts), "memory")
    assert from_file.embeddings.shape == (31, 512)
    np.testing.assert_allclose(from_file.embeddings, in_memory.embeddings, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(from_file.embeddings, axis=1), 1.0, atol=1e-6)
    assert from_file.prompts[0] == "a hand: Invisible"
    assert "vit-b-32-text.safetensors" in from_file.source


def test_minilm_table_is_normalised_deterministic_and_distinct():
    cfg = preset_config("tiny")
    a = build_text_table(cfg, load_taxonomy())
    b = build_text_table(cfg, load_taxonomy())
    assert a.embeddings.shape == (31, 384)
    np.testing.assert_array_equal(a.embeddings, b.embeddings)
    np.testing.assert_allclose(np.linalg.norm(a.embeddings, axis=1), 1.0, atol=1e-6)
    similarity = a.embeddings @ a.embeddings.T
    assert (similarity[~np.eye(31, dtype=bool)] < 0.999).all()  # every name gets its own row


def test_onehot_table_is_the_identity():
    table = build_text_table(preset_config("tiny", text_encoder="onehot", text_dim=31), load_taxonomy())
    np.testing.assert_array_equal(table.embeddings, np.eye(31, dtype=np.float32))


def test_missing_clip_weights_give_one_line_errors(tmp_path):
    taxonomy = load_taxonomy()
    with pytest.raises(TextEncoderError, match="not found") as missing_file:
        build_text_table(preset_config("paper-fpha", text_pretrained=str(tmp_path / "absent.bin")), taxonomy)
    with pytest.raises(TextEncoderError, match="not in the local cache") as missing_cache:
        build_text_table(preset_config("paper-fpha"), taxonomy, cache_dir=str(tmp_path))
    for err in (missing_file, missing_cache):
        assert "\n" not in str(err.value) and "text_pretrained" in str(err.value)


def test_weights_of_another_model_are_refused(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "other.safetensors"
    save_file({"conv.weight": torch.zeros(3, 3)}, str(path))
    with pytest.raises(TextEncoderError, match="missing"):
        build_text_table(preset_config("paper-fpha", text_pretrained=str(path)), load_taxonomy())
