"""The training loop on an in-memory dataset that follows the clip-batch contract:
run-directory contents, checkpoints, and bit-exact resume."""
from __future__ import annotations

import json

import pytest
import torch
from clip_fixture import RandomClips, collate, one_torch_thread  # noqa: F401 (autouse fixture)
from safetensors.torch import load_file
from support import small_config

from fhtp.models.checkpoint import load_checkpoint
from fhtp.models.network import FHTP
from fhtp.models.taxonomy import load_taxonomy
from fhtp.train.loop import RunError, choose_best, fit, read_metrics
from fhtp.train.optim import TrainConfig

INTRINSICS = {"fx": 1395.7, "fy": 1395.7, "cx": 935.7, "cy": 540.7, "width": 1920, "height": 1080}


def run(run_dir, epochs, resume=False, log=None, **train):
    cfg = small_config(dropout=0.1)  # dropout: the torch generator matters for bit-exactness
    torch.manual_seed(0)
    model = FHTP(cfg)
    train_set, val_set = RandomClips(cfg, training=True), RandomClips(cfg, training=False)
    tc = TrainConfig(**{"epochs": epochs, "batch_size": 2, "lr": 1e-3, "lr_step_epochs": 2, "workers": 0, "seed": 3,
                        **train})
    return fit(model, train_set, val_set, tc, run_dir, labels=train_set.labels, taxonomy=load_taxonomy(),
               extra={"default_intrinsics": INTRINSICS}, resume=resume, collate_fn=collate, progress=False,
               log=log or (lambda line: None))


def test_a_run_directory_holds_config_metrics_and_loadable_checkpoints(tmp_path):
    result = run(tmp_path, epochs=2)
    assert {p.name for p in tmp_path.iterdir()} >= {"config.json", "metrics.jsonl", "best.safetensors",
                                                    "last.safetensors", "last.state.safetensors"}
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["model"]["d_model"] == 32 and config["train"]["epochs"] == 2
    lines = read_metrics(tmp_path)
    assert [line["epoch"] for line in lines] == [1, 2]
    assert {"action_video_acc", "hand_type_acc", "mepe_mm"} <= set(lines[0]["val"])
    last = load_checkpoint(tmp_path / "last.safetensors")
    assert last.extra["epoch"] == 2
    assert last.extra["default_intrinsics"] == INTRINSICS
    assert load_checkpoint(tmp_path / "best.safetensors").extra["epoch"] == result.best["epoch"]


def test_the_epoch_line_shows_the_learning_rate_the_warm_up_reached(tmp_path):
    # A per-step warm-up: the first step's lr alone would read as if the run never warmed up.
    printed: list[str] = []
    run(tmp_path, epochs=2, log=printed.append, schedule="cosine", warmup_epochs=1.0)
    first = read_metrics(tmp_path)[0]
    assert first["lr"] < first["lr_end"] == pytest.approx(1e-3)
    epoch_line = next(line for line in printed if line.startswith("epoch 1/2"))
    assert f"lr {first['lr']:.2g}->0.001 " in epoch_line


def test_resume_continues_bit_exactly(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(straight, epochs=3)
    run(split, epochs=1)
    run(split, epochs=3, resume=True)  # the lr steps at epoch 2: the schedule must be restored too
    a, b = load_file(straight / "last.safetensors"), load_file(split / "last.safetensors")
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    drop = ("epoch_s", "elapsed_s", "fp32_matmul_gflops")  # times and the machine's speed
    la = [{k: v for k, v in line.items() if k not in drop} for line in read_metrics(straight)]
    lb = [{k: v for k, v in line.items() if k not in drop} for line in read_metrics(split)]
    assert la == lb


class Stopped(BaseException):
    """A run stopped from outside (a kill), not an error the loop would handle."""


def test_a_run_stopped_while_saving_an_epoch_resumes_from_the_epoch_before(tmp_path, monkeypatch):
    import fhtp.train.loop as loop

    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    run(straight, epochs=3)
    run(stopped, epochs=1)
    write_state = loop.save_train_state

    def stop_while_writing(path, state):  # killed after the weights, before the state is complete
        raise Stopped

    monkeypatch.setattr(loop, "save_train_state", stop_while_writing)
    with pytest.raises(Stopped):
        run(stopped, epochs=3, resume=True)
    monkeypatch.setattr(loop, "save_train_state", write_state)
    assert load_checkpoint(stopped / "last.safetensors").extra["epoch"] == 1
    (stopped / "best.safetensors.staged").write_bytes(b"left by a stopped run")  # also when epoch 2 is no best
    run(stopped, epochs=3, resume=True)
    a, b = load_file(straight / "last.safetensors"), load_file(stopped / "last.safetensors")
    assert all(torch.equal(a[key], b[key]) for key in a)
    assert load_checkpoint(stopped / "best.safetensors").extra["epoch"] == read_metrics(stopped)[-1]["best_epoch"]
    assert not list(stopped.glob("*.staged"))


def test_starting_over_an_existing_run_is_refused(tmp_path):
    run(tmp_path, epochs=1)
    with pytest.raises(RunError, match="--resume"):
        run(tmp_path, epochs=1)


class EpochRecordingClips(RandomClips):
    """RandomClips that append the epoch each item is drawn in to a file (loader workers are
    other processes)."""

    def __init__(self, cfg, log_path, **kw):
        super().__init__(cfg, **kw)
        self.log_path, self.epoch = str(log_path), 0

    def set_epoch(self, epoch):
        self.epoch = epoch

    def __getitem__(self, i):
        with open(self.log_path, "a") as f:
            f.write(f"{self.epoch}\n")
        return super().__getitem__(i)


def test_loader_workers_draw_each_epochs_own_windows_and_augmentation(tmp_path):
    cfg = small_config()
    torch.manual_seed(0)
    log = tmp_path / "epochs.txt"
    train_set = EpochRecordingClips(cfg, log, training=True)
    tc = TrainConfig(epochs=2, batch_size=2, lr=1e-3, workers=1, seed=3)
    fit(FHTP(cfg), train_set, None, tc, tmp_path / "run", labels=train_set.labels, taxonomy=load_taxonomy(),
        extra={}, collate_fn=collate, progress=False, log=lambda line: None)
    assert set(log.read_text().split()) == {"0", "1"}


def test_mix_in_frames_puts_a_frame_batch_after_every_n_clip_batches_and_starts_over():
    from fhtp.train.loop import mix_in_frames

    pairs = list(mix_in_frames(["c1", "c2", "c3", "c4", "c5"], ["f1", "f2"], every=2))
    assert pairs == [("c1", None), ("c2", None), ("f1", 1), ("c3", None), ("c4", None), ("f2", 1), ("c5", None)]
    pairs = list(mix_in_frames(["c1", "c2", "c3"], ["f1"], every=1))
    assert pairs == [("c1", None), ("f1", 1), ("c2", None), ("f1", 1), ("c3", None), ("f1", 1)]


def _epoch(epoch, stage, action, mepe):
    return {"epoch": epoch, "stage": stage, "elapsed_s": 10.0 * epoch,
            "val": {"action_video_acc": action, "mepe_mm": mepe}}


def test_the_best_epoch_of_the_single_frame_stage_is_the_lowest_mepe_and_any_clip_epoch_beats_it():
    # The single-frame stage leaves the action head untrained: its action accuracy is chance
    # (3.3 % against 2.2 % here) and must not pick epoch 2 over epoch 4's better pose.
    best, improved = choose_best({}, _epoch(2, "frames", 0.033, 51.8), has_val=True)
    assert improved and best["epoch"] == 2
    best, improved = choose_best(best, _epoch(4, "frames", 0.022, 48.8), has_val=True)
    assert improved and best["epoch"] == 4
    best, improved = choose_best(best, _epoch(6, "clips", 0.30, 60.0), has_val=True)
    assert improved and best["epoch"] == 6  # a trained action head, however poor, ranks above
    best, improved = choose_best(best, _epoch(7, "clips", 0.30, 55.0), has_val=True)
    assert improved and best["epoch"] == 7  # equal action: the lower MEPE
    best, improved = choose_best(best, _epoch(8, "clips", 0.20, 40.0), has_val=True)
    assert not improved and best["epoch"] == 7
