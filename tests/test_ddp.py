"""Two processes on the CPU (gloo) through torchrun and fhtp-train: the run trains (a
single-frame epoch, then clip epochs) and both ranks hold bit-identical weights after every epoch,
with synchronised BatchNorm (the default) and with --no-sync-batchnorm; --batch-size and --frame-batch-size are per
process."""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys

import pytest
from safetensors.torch import load_file
from synth_tree import SMALL_SETS, small_fpha_tree

from fhtp.train.distributed import weights_digest


@pytest.mark.parametrize("sync_batchnorm", [False, True], ids=["per-process-batchnorm", "sync-batchnorm"])
def test_two_gloo_processes_train_and_agree_on_the_weights(tmp_path_factory, tmp_path, sync_batchnorm):
    tree = small_fpha_tree(tmp_path_factory)
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "fhtp.train.cli", "--preset", "tiny", "--data", "synth", "--root", str(tree), "--out", str(out),
           "--epochs", "4", "--frame-epochs", "1", "--batch-size", "2", "--frame-batch-size", "16", "--workers", "0", "--lr", "1e-3", "--threads", "1", "--no-progress"]
    for s in SMALL_SETS:
        cmd += ["--set", s]
    cmd.append("--sync-batchnorm" if sync_batchnorm else "--no-sync-batchnorm")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    synced = re.search(r"BatchNorm over all 2 processes' batches: (\d+) layers", proc.stdout + proc.stderr)
    assert (synced is not None) == sync_batchnorm
    if sync_batchnorm:  # the backbone's and the heatmap head's
        assert int(synced.group(1)) > 10
    assert json.loads((out / "config.json").read_text())["train"]["sync_batchnorm"] is sync_batchnorm

    lines = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [line["epoch"] for line in lines] == [1, 2, 3, 4]
    assert [line["stage"] for line in lines] == ["frames", "clips", "clips", "clips"]
    for line in lines:
        assert line["world_size"] == 2
        assert len(line["weights_sha256"]) == 2 and len(set(line["weights_sha256"])) == 1
        assert len(line["fp32_matmul_gflops"]) == 2 and min(line["fp32_matmul_gflops"]) > 0  # each process's speed
    # The training clips shared by 2 ranks (padded to an even count), 2 clips per step.
    clips = int(re.search(r"\((\d+) clips per epoch\)", proc.stderr).group(1))
    assert lines[1]["steps"] == math.ceil(clips / 2) // 2
    # The single frames likewise, 16 per step per rank.
    from fhtp.models.config import preset_config
    from fhtp.train.experiment import DataSpec, prepare_data

    prepared = prepare_data(DataSpec(data="synth", root=str(tree)), preset_config("tiny").with_overrides(SMALL_SETS),
                            list(SMALL_SETS), with_val=False)
    assert lines[0]["steps"] == math.ceil(len(prepared.train_set.single_frames()) / 2) // 16
    assert json.loads((out / "config.json").read_text())["train"]["frame_batch_size"] == 16
    assert lines[-1]["train"]["total"] < lines[1]["train"]["total"]

    # The checkpoint rank 0 wrote is the weights both ranks agreed on.
    from fhtp.models.checkpoint import load_checkpoint

    model = load_checkpoint(out / "last.safetensors").model
    assert weights_digest(model) == lines[-1]["weights_sha256"][0]
    assert load_file(out / "last.safetensors").keys() == model.state_dict().keys()
