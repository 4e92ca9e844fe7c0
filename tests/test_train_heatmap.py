"""The training-only joint-heatmap head: it learns, it resumes bit-exactly from the training
state, and it never reaches a checkpoint or an exported graph."""
from __future__ import annotations

import onnx
import torch
from clip_fixture import RandomClips, collate, one_torch_thread  # noqa: F401 (autouse fixture)
from safetensors.torch import load_file
from support import small_config

from fhtp.export import export_bundle
from fhtp.models.checkpoint import load_checkpoint
from fhtp.models.network import FHTP
from fhtp.models.taxonomy import load_taxonomy
from fhtp.runtime.bundle import GRAPHS
from fhtp.train.heatmap import JointHeatmapHead
from fhtp.train.loop import TrainStep, fit, read_metrics
from fhtp.train.optim import TrainConfig
from fhtp.train.train_state import load_train_state


def run(run_dir, epochs, resume=False, **train):
    cfg = small_config(dropout=0.1)
    torch.manual_seed(0)
    model = FHTP(cfg)
    train_set, val_set = RandomClips(cfg, training=True), RandomClips(cfg, training=False)
    tc = TrainConfig(**{"epochs": epochs, "batch_size": 2, "lr": 1e-3, "workers": 0, "seed": 3, "heatmap_weight": 0.5,
                        **train})
    fit(model, train_set, val_set, tc, run_dir, labels=train_set.labels, taxonomy=load_taxonomy(), resume=resume,
        collate_fn=collate, progress=False, log=lambda line: None)
    return model


def test_the_heatmap_loss_is_positive_and_falls_with_training():
    cfg = small_config()
    torch.manual_seed(0)
    model = FHTP(cfg)
    clips = RandomClips(cfg, training=True)
    batch = collate([clips[i] for i in range(2)])
    step = TrainStep(model, TrainConfig(lr=3e-3, heatmap_weight=1.0), torch.device("cpu"))
    first = [step(batch)["heatmap"] for _ in range(12)]
    assert first[0] > 0.1
    assert first[-1] < 0.7 * first[0]


def test_joints_outside_the_frame_or_of_padded_frames_carry_no_heatmap_loss():
    cfg = small_config()
    torch.manual_seed(0)
    model = FHTP(cfg).train()
    head = JointHeatmapHead(model).attach(model)
    batch = collate([RandomClips(cfg, training=True)[0]])
    model(batch["frames"], batch["valid"], batch["intrinsics"])
    outside = {**batch, "joints2d": torch.full_like(batch["joints2d"], -50.0)}
    assert head.loss(outside).item() == 0.0
    model(batch["frames"], batch["valid"], batch["intrinsics"])
    padded = {**batch, "valid": torch.zeros_like(batch["valid"])}
    assert head.loss(padded).item() == 0.0


def test_a_run_with_the_head_resumes_bit_exactly(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(straight, epochs=2)
    run(split, epochs=1)
    run(split, epochs=2, resume=True)
    a, b = load_file(straight / "last.safetensors"), load_file(split / "last.safetensors")
    for key in a:
        assert torch.equal(a[key], b[key]), key
    state = load_train_state(split / "last.state.safetensors")
    assert any(k.startswith("aux.heatmap.net.") for k in state.aux)
    assert "heatmap" in read_metrics(split)[-1]["train"]


def test_the_head_is_in_no_checkpoint_and_no_exported_graph(tmp_path):
    model = run(tmp_path / "head", epochs=1)
    assert not any(m._forward_hooks for m in model.modules())  # fit took its capture hook off again
    run(tmp_path / "plain", epochs=1, heatmap_weight=0.0)
    plain = FHTP(model.cfg).state_dict().keys()
    for name in ("best.safetensors", "last.safetensors"):
        assert load_file(tmp_path / "head" / name).keys() == plain, name
    # The same structure as a run without the head: every graph holds the same initializer shapes.
    for run_name in ("head", "plain"):
        ckpt = load_checkpoint(tmp_path / run_name / "best.safetensors")
        export_bundle(ckpt.model, ckpt.labels, load_taxonomy(), tmp_path / f"{run_name}-bundle", log=lambda line: None)
    for graph in GRAPHS:
        shapes = [sorted(tuple(i.dims) for i in onnx.load(str(tmp_path / f"{run_name}-bundle" / graph.file)).graph.initializer)
                  for run_name in ("head", "plain")]
        assert shapes[0] == shapes[1], graph.name
