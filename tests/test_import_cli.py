"""fhtp-import, the command: a run directory that load_checkpoint and fhtp-export take, and one
line, a non-zero exit and nothing written for every bad input."""
import json
import os

import pytest
import torch
from click.testing import CliRunner

from test_import_support import (ACTIONS, OBJECTS, SMALL, official_inputs, official_state, save_official_checkpoint)
from fhtp.models.checkpoint import load_checkpoint
from fhtp.models.official.cli import main

SMALL_SET = [arg for item in SMALL for arg in ("--set", item)]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    ckpt = root / "checkpoint_45.pth"
    save_official_checkpoint(ckpt, official_state("htt", hands=1, seed=21))
    labels = root / "labels.json"
    labels.write_text(json.dumps({"actions": ACTIONS, "objects": OBJECTS}), encoding="utf-8")
    return root, ckpt, labels


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_fhtp_import_writes_a_run_directory_that_load_checkpoint_reads(files, tmp_path):
    root, ckpt, labels = files
    out = tmp_path / "run"
    result = run(ckpt, "--dataset", "fpha", "--labels", labels, "--out", out, *SMALL_SET)
    assert result.exit_code == 0, result.output
    assert "mapped 191 tensors" in result.output and "StepLR" in result.output
    assert f"next: fhtp-export {out / 'best.safetensors'}" in result.output
    assert sorted(p.name for p in out.iterdir()) == ["best.safetensors", "config.json", "import_report.json",
                                                   "taxonomy.json"]
    report = json.loads((out / "import_report.json").read_text())
    assert report["kind"] == "htt" and len(report["mapped"]) == 191
    ckpt_ = load_checkpoint(out / "best.safetensors")
    assert ckpt_.labels.actions == ACTIONS and ckpt_.labels.objects == OBJECTS
    assert ckpt_.extra["official_layout"] == "htt" and ckpt_.extra["epoch"] == 45
    frames, valid, intrinsics = official_inputs()
    with torch.no_grad():
        logits = ckpt_.model.eval()(frames, valid, intrinsics.float())["action_logits"]
    assert torch.isfinite(logits).all() and logits.shape == (1, len(ACTIONS))


def test_the_imported_run_directory_exports_with_fhtp_export(files, tmp_path):
    from fhtp.export.cli import main as export_main

    root, ckpt, labels = files
    out = tmp_path / "run"
    assert run(ckpt, "--dataset", "fpha", "--labels", labels, "--out", out, *SMALL_SET).exit_code == 0
    bundle = tmp_path / "bundle"
    result = CliRunner().invoke(export_main, [str(out / "best.safetensors"), "--out", str(bundle)])
    assert result.exit_code == 0, result.output
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["labels"]["actions"] == ACTIONS


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_checkpoint_with_code_in_it_is_refused_without_running_it(files, tmp_path):
    _, _, labels = files
    marker = tmp_path / "it-ran"
    evil = tmp_path / "checkpoint.pth"
    torch.save({"epoch": 45, "network": "HTT", "state_dict": {"action_token": torch.zeros(1, 1, 512)},
                "scheduler": _RunsCode(marker)}, str(evil))
    result = run(evil, "--dataset", "fpha", "--labels", labels, "--out", tmp_path / "run")
    assert result.exit_code != 0
    assert "refused to unpickle the global" in result.output and "system" in result.output
    assert not marker.exists() and not (tmp_path / "run").exists()


def _bad_inputs(root, ckpt, labels, tmp):
    (tmp / "full").mkdir()
    (tmp / "full" / "keep.txt").write_text("mine")
    short = tmp / "short.json"
    short.write_text(json.dumps({"actions": ACTIONS[:5], "objects": OBJECTS}))
    names = tmp / "actions.txt"
    names.write_text("\n".join(ACTIONS))
    weights = tmp / "weights.safetensors"
    weights.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"__metadata__\":{}}")
    return {
        "missing checkpoint": ([tmp / "absent.pth", "--dataset", "fpha", "--labels", labels], "checkpoint not found"),
        "safetensors given": ([weights, "--dataset", "fpha", "--labels", labels], "looks like a safetensors file"),
        "missing labels": ([ckpt, "--dataset", "fpha", "--labels", tmp / "absent.json"], "absent.json: file not found"),
        "too few actions": ([ckpt, "--dataset", "fpha", "--labels", short], "5 action names for a checkpoint with 6"),
        "no objects": ([ckpt, "--dataset", "fpha", "--labels", names], "pass the objects with --object-labels"),
        "wrong dataset": ([ckpt, "--dataset", "h2o", "--labels", labels], "use --dataset fpha"),
        "fixed setting": ([ckpt, "--dataset", "fpha", "--labels", labels, "--set", "ff_dim=64"], "--set ff_dim: fixed"),
        "unknown dataset": ([ckpt, "--dataset", "epic", "--labels", labels], "Invalid value for '--dataset'"),
        "no checkpoint": (["--dataset", "fpha", "--labels", labels], "Missing argument 'CHECKPOINT'"),
    }


@pytest.mark.parametrize("case", ["missing checkpoint", "safetensors given", "missing labels", "too few actions",
                                  "no objects", "wrong dataset", "fixed setting", "unknown dataset", "no checkpoint"])
def test_bad_inputs_fail_on_one_line_and_write_nothing(files, tmp_path, case):
    root, ckpt, labels = files
    args, message = _bad_inputs(root, ckpt, labels, tmp_path)[case]
    out = tmp_path / "run"
    result = run(*args, "--out", out)
    assert result.exit_code != 0
    assert result.output.startswith("fhtp-import: error: ") and result.output.count("\n") == 1
    assert message in result.output
    assert not out.exists()


def test_an_existing_run_directory_is_kept_unless_forced(files, tmp_path):
    _, ckpt, labels = files
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    refused = run(ckpt, "--dataset", "fpha", "--labels", labels, "--out", out, *SMALL_SET)
    assert refused.exit_code != 0 and "exists and is not empty; pass --force" in refused.output
    assert (out / "keep.txt").read_text() == "mine"
    forced = run(ckpt, "--dataset", "fpha", "--labels", labels, "--out", out, "--force", *SMALL_SET)
    assert forced.exit_code == 0 and (out / "best.safetensors").is_file() and not (out / "keep.txt").exists()
