"""fhtp checkpoints: safetensors + metadata, never a pickle."""
import json
import os
import pickle

import pytest
import torch

from support import small_config
from fhtp.models.checkpoint import (CheckpointError, Labels, load_checkpoint, random_init_checkpoint,
                                    read_checkpoint_metadata, resolve_checkpoint, save_checkpoint)
from fhtp.models.network import FHTP, random_text_table
from fhtp.models.taxonomy import load_taxonomy


def saved(tmp_path, cfg, name="model.safetensors", table_seed=4):
    torch.manual_seed(0)
    model = FHTP(cfg, text_table=random_text_table(cfg.num_hand_types, cfg.text_dim, table_seed), text_table_source="test")
    path = save_checkpoint(tmp_path / name, model, Labels.generic(cfg), load_taxonomy(), extra={"epoch": 3})
    return model, path


def test_a_checkpoint_round_trips_weights_config_labels_and_table(tmp_path):
    cfg = small_config(num_hands=2)
    model, path = saved(tmp_path, cfg)
    ckpt = load_checkpoint(path)
    assert ckpt.config == cfg and ckpt.extra == {"epoch": 3}
    assert ckpt.labels.actions[0] == "action_00" and len(ckpt.taxonomy) == 31
    assert ckpt.model.text_table_source == "test"
    torch.testing.assert_close(ckpt.model.hand_type_text_table, model.hand_type_text_table)
    frames = torch.randint(0, 256, (1, cfg.clip_length, cfg.input_height, cfg.input_width, 3), dtype=torch.uint8)
    valid = torch.ones(1, cfg.clip_length, dtype=torch.bool)
    intr = torch.tensor([[[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]])
    with torch.no_grad():
        a, b = model.eval()(frames, valid, intr), ckpt.model.eval()(frames, valid, intr)
    torch.testing.assert_close(a["action_logits"], b["action_logits"])
    assert json.loads(read_checkpoint_metadata(path)["config"])["num_hands"] == 2


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_pickle_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"state_dict": _RunsCode(marker)}, f)
    with pytest.raises(CheckpointError, match="never unpickles"):
        load_checkpoint(path)
    torch.save({"w": torch.zeros(1), "x": _RunsCode(marker)}, tmp_path / "evil_zip.pt")
    with pytest.raises(CheckpointError, match="never unpickles"):
        load_checkpoint(tmp_path / "evil_zip.pt")
    assert not marker.exists()


def test_weights_that_do_not_fit_the_config_are_named(tmp_path):
    from safetensors.torch import load_file, save_file

    cfg = small_config()
    _, path = saved(tmp_path, cfg)
    meta = read_checkpoint_metadata(path)
    state = load_file(str(path))
    state["action_classifier.weight"] = torch.zeros(3, cfg.d_model)
    del state["fusion.bias"]
    bad = tmp_path / "bad.safetensors"
    save_file(state, str(bad), metadata=meta)
    with pytest.raises(CheckpointError, match=r"action_classifier.weight \(3, 32\) vs \(6, 32\).*missing.*fusion.bias"):
        load_checkpoint(bad)


def test_a_checkpoint_with_the_backbones_unused_head_still_loads(tmp_path):
    # Written before the unused head (MobileNetV3's conv_head) was removed from the backbone.
    from safetensors.torch import load_file, save_file

    from fhtp.models.backbone import removed_modules

    cfg = small_config()
    model, path = saved(tmp_path, cfg)
    assert "conv_head" in removed_modules(model.encoder.backbone)
    state = load_file(str(path))
    state["encoder.backbone.conv_head.weight"] = torch.zeros(8, 4, 1, 1)
    old = tmp_path / "old.safetensors"
    save_file(state, str(old), metadata=read_checkpoint_metadata(path))
    loaded = load_checkpoint(old).model
    for key, value in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value)


@pytest.mark.parametrize("content, message", [(None, "not found"), (b"", "not a safetensors"),
                                              (b"hello world, not weights", "not a safetensors")])
def test_unreadable_checkpoints_give_one_line_errors(tmp_path, content, message):
    path = tmp_path / "ckpt.safetensors"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(CheckpointError, match=message) as err:
        load_checkpoint(path)
    assert "\n" not in str(err.value)


def test_a_foreign_safetensors_file_and_a_folder_are_refused(tmp_path):
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(tmp_path / "plain.safetensors"))
    with pytest.raises(CheckpointError, match="without fhtp checkpoint metadata"):
        load_checkpoint(tmp_path / "plain.safetensors")
    with pytest.raises(CheckpointError, match="is a folder"):
        load_checkpoint(tmp_path)


def test_a_run_folder_stands_for_its_best_checkpoint_and_the_log_says_so(tmp_path):
    file = tmp_path / "model.safetensors"
    assert resolve_checkpoint(file) == file
    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(CheckpointError, match="is a folder without best.safetensors"):
        resolve_checkpoint(run)
    (run / "best.safetensors").write_bytes(b"")
    said = []
    assert resolve_checkpoint(run, log=said.append) == run / "best.safetensors"
    assert said == [f"{run} is a run folder: using its best.safetensors"]


def test_a_random_init_checkpoint_is_seeded_and_loads_nothing(tmp_path):
    cfg = small_config().replace(backbone_pretrained=str(tmp_path / "absent.pth"))
    a, b = random_init_checkpoint(cfg, seed=3), random_init_checkpoint(cfg, seed=3)
    assert a.config.backbone_pretrained is None and not a.model.training
    assert all(torch.equal(x, y) for x, y in zip(a.model.state_dict().values(), b.model.state_dict().values()))
    assert a.labels == Labels.generic(a.config) and a.extra == {"random_init": True, "seed": 3}


def test_a_checkpoint_whose_header_length_starts_like_a_pickle_still_loads(tmp_path):
    cfg = small_config()
    torch.manual_seed(0)
    model = FHTP(cfg)
    path = tmp_path / "model.safetensors"
    for pad in range(0, 2048, 8):  # grow the metadata until the header length's first byte is 0x80
        save_checkpoint(path, model, Labels.generic(cfg), load_taxonomy(), extra={"note": "x" * pad})
        if path.read_bytes()[:1] == b"\x80":
            break
    else:
        pytest.fail("no metadata length gave a header length starting with 0x80")
    assert load_checkpoint(path).extra["note"] == "x" * pad
