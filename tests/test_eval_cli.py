"""fhtp-eval on bad checkpoints: one clear line, a non-zero exit, nothing from the file executed."""
from __future__ import annotations

import json
import os
import pickle

import pytest
import torch
from click.testing import CliRunner
from safetensors import safe_open
from safetensors.torch import save_file
from support import small_config

from fhtp.models.checkpoint import Labels, save_checkpoint
from fhtp.models.network import FHTP
from fhtp.models.taxonomy import load_taxonomy
from fhtp.train.cli import eval_main


def run_eval(checkpoint, root):
    result = CliRunner().invoke(eval_main, [str(checkpoint), "--data", "synth", "--root", str(root)])
    message = result.output.strip()  # stdout and stderr together
    return result, message


def assert_one_line_failure(result, message, *needles):
    assert result.exit_code != 0
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in message
    assert len(message.splitlines()) == 1, message
    for needle in needles:
        assert needle in message


class CreatesAFolder:
    """Unpickling this runs os.mkdir(marker): proof that the file's code was executed."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_a_missing_checkpoint_is_one_line(tmp_path):
    result, message = run_eval(tmp_path / "nothing.safetensors", tmp_path)
    assert_one_line_failure(result, message, "nothing.safetensors", "not found")


@pytest.mark.parametrize("writer", ["torch.save", "pickle-protocol-0", "pickle-protocol-2", "pickle-protocol-5"])
def test_a_pickle_with_code_in_it_is_refused_and_never_run(tmp_path, writer):
    marker = tmp_path / "the_pickle_ran"
    path = tmp_path / "model.safetensors"
    payload = {"state_dict": CreatesAFolder(marker)}
    if writer == "torch.save":
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=int(writer[-1])))
    result, message = run_eval(path, tmp_path)
    assert_one_line_failure(result, message, "model.safetensors")
    assert not marker.exists()


def test_a_checkpoint_whose_weights_do_not_fit_its_config_is_one_line(tmp_path):
    cfg = small_config()
    path = tmp_path / "model.safetensors"
    save_checkpoint(path, FHTP(cfg), Labels.generic(cfg), load_taxonomy())
    with safe_open(str(path), framework="pt") as f:
        metadata = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    # The same weights, described as a model with a wider transformer.
    metadata["config"] = json.dumps({**json.loads(metadata["config"]), "d_model": 64})
    save_file(tensors, str(path), metadata=metadata)
    result, message = run_eval(path, tmp_path)
    assert_one_line_failure(result, message, "model.safetensors", "do not fit")
