"""The one restricted unpickler: tensors and plain containers in, torch.optim as inert
placeholders, every other global refused before anything of it runs."""
import collections
import os
import pickle
import re
from pathlib import Path

import pytest
import torch

from fhtp.models.safe_unpickle import (ForbiddenGlobalError, OptimizerPlaceholder, PickledCheckpointError,
                                       load_pickled_checkpoint, loads)

REPO = Path(__file__).resolve().parents[1]


def official_style_checkpoint(path, legacy=False):
    """What the official training script saves: weights, the optimizer's state_dict and a
    pickled StepLR that carries the whole Adam (its state a defaultdict keyed by parameters)."""
    weights = collections.OrderedDict(w=torch.randn(3, 2), h=torch.randn(4).half(),
                                      n=torch.tensor(7, dtype=torch.long))
    params = [torch.nn.Parameter(weights["w"].clone())]
    optimizer = torch.optim.Adam(params, lr=3e-5)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, 15, gamma=0.5)
    params[0].sum().backward()
    optimizer.step()
    scheduler.step()
    torch.save({"epoch": 45, "network": "HTT", "state_dict": weights, "optimizer": optimizer.state_dict(),
                "scheduler": scheduler}, str(path), _use_new_zipfile_serialization=not legacy)
    return weights


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_an_official_checkpoint_loads_with_its_tensors_and_an_inert_scheduler(tmp_path, legacy):
    weights = official_style_checkpoint(tmp_path / "ckpt.pth", legacy)
    loaded = load_pickled_checkpoint(tmp_path / "ckpt.pth")
    assert loaded["epoch"] == 45 and loaded["network"] == "HTT"
    assert isinstance(loaded["state_dict"], collections.OrderedDict)
    for name, tensor in weights.items():
        assert loaded["state_dict"][name].dtype == tensor.dtype
        torch.testing.assert_close(loaded["state_dict"][name], tensor)
    assert loaded["optimizer"]["param_groups"][0]["lr"] == pytest.approx(3e-5)
    scheduler = loaded["scheduler"]
    assert isinstance(scheduler, OptimizerPlaceholder) and scheduler.pickled_global == "torch.optim.lr_scheduler.StepLR"
    assert scheduler.state["step_size"] == 15
    adam = scheduler.state["optimizer"]
    assert adam.pickled_global == "torch.optim.adam.Adam" and not isinstance(adam, torch.optim.Optimizer)
    state = adam.state["state"]
    assert isinstance(state, collections.defaultdict)
    (moments,) = state.values()
    assert set(moments) >= {"exp_avg", "exp_avg_sq"}


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_a_checkpoint_written_from_a_gpu_loads_onto_the_cpu(tmp_path, monkeypatch, legacy):
    # The official code saves from CUDA: every storage is tagged "cuda:0" (no GPU needed to fake that).
    import torch.serialization

    path = tmp_path / "gpu.pth"
    with monkeypatch.context() as patch:
        patch.setattr(torch.serialization, "location_tag", lambda storage: "cuda:0")
        torch.save({"state_dict": {"w": torch.arange(3.0)}}, str(path), _use_new_zipfile_serialization=not legacy)
    loaded = load_pickled_checkpoint(path)["state_dict"]["w"]
    assert loaded.device.type == "cpu" and loaded.tolist() == [0.0, 1.0, 2.0]


def test_weights_only_loading_cannot_read_that_layout_even_with_its_classes_allowed(tmp_path):
    # Why fhtp has its own unpickler at all (issue 8): torch stops on SETITEMS into the defaultdict.
    official_style_checkpoint(tmp_path / "ckpt.pth")
    adam = __import__("torch.optim.adam", fromlist=["Adam"]).Adam
    with torch.serialization.safe_globals([torch.optim.lr_scheduler.StepLR, adam, collections.defaultdict, dict]):
        with pytest.raises(pickle.UnpicklingError, match="defaultdict"):
            torch.load(str(tmp_path / "ckpt.pth"), weights_only=True)


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("writer", ["torch-zip", "torch-legacy", "plain-pickle"])
def test_a_checkpoint_with_code_in_it_is_refused_without_running_it(tmp_path, writer):
    marker = tmp_path / "it-ran"
    path = tmp_path / "evil.pth"
    payload = {"state_dict": {"w": torch.zeros(2)}, "scheduler": _RunsCode(marker)}
    if writer == "plain-pickle":  # (a plain pickle of a tensor would be refused already: torch.storage._load_from_bytes)
        path.write_bytes(pickle.dumps({"epoch": 1, "scheduler": _RunsCode(marker)}, protocol=2))
    else:
        torch.save(payload, str(path), _use_new_zipfile_serialization=writer == "torch-zip")
    with pytest.raises(PickledCheckpointError) as err:
        load_pickled_checkpoint(path)
    message = str(err.value)
    assert re.search(r"refused to unpickle the global (posix|os)\.system", message) and str(path) in message
    assert "\n" not in message
    assert not marker.exists()


def _calls(module: str, name: str) -> bytes:
    """A protocol-2 pickle that calls module.name() with no arguments."""
    return b"\x80\x02c" + module.encode() + b"\n" + name.encode() + b"\n)R."


@pytest.mark.parametrize("module, name", [
    ("builtins", "eval"), ("builtins", "exec"), ("builtins", "getattr"), ("builtins", "__import__"),
    ("__builtin__", "open"), ("subprocess", "Popen"), ("os", "system"), ("copyreg", "_reconstructor"),
    ("functools", "partial"), ("torch", "load"), ("torch.nn.modules.linear", "Linear"),
    ("numpy.core.multiarray", "_reconstruct"), ("torch.optim_evil", "Thing"),
    ("torch.storage", "_load_from_bytes"),  # a nested, unrestricted torch.load
])
def test_every_global_outside_the_admitted_table_is_refused(module, name):
    with pytest.raises(ForbiddenGlobalError) as err:
        loads(_calls(module, name))
    assert err.value.global_name.endswith(f".{name}")


def test_torch_optim_globals_become_inert_placeholders_whatever_they_are_called_with():
    obj = loads(b"\x80\x02ctorch.optim.lr_scheduler\nStepLR\nX\x05\x00\x00\x00hello\x85R.")
    assert isinstance(obj, OptimizerPlaceholder) and obj.args == ("hello",)
    assert not isinstance(obj, torch.optim.lr_scheduler.LRScheduler)


def test_plain_containers_and_values_are_admitted():
    value = {"a": [1, 2.5, "x", None, True], "b": (1, 2), "c": {3}, "d": frozenset({4}), "e": b"\x00\xff",
             "f": collections.OrderedDict(z=1), "g": collections.defaultdict(list, {"k": [1]}), "h": torch.Size([2, 3])}
    for protocol in (2, 4):
        assert loads(pickle.dumps(value, protocol=protocol)) == value


@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_a_torchscript_archive_is_refused_rather_than_handed_to_torch_jit_load(tmp_path):
    path = tmp_path / "scripted.pt"
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(path))
    with pytest.raises(PickledCheckpointError, match="TorchScript archive"):
        load_pickled_checkpoint(path)


@pytest.mark.parametrize("content, message", [
    (None, "checkpoint not found"), ("dir", "is a folder"), (b"just some text", "not a torch.save checkpoint"),
    (b"\x10\x00\x00\x00\x00\x00\x00\x00{\"__metadata__\":{}}", "looks like a safetensors file"),
    (b"PK\x03\x04 broken", "damaged zip file"), (b"\x80\x02}q\x00(X", "unreadable torch checkpoint"),
])
def test_unreadable_files_give_one_line_errors(tmp_path, content, message):
    path = tmp_path / "ckpt.pth"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(PickledCheckpointError, match=message) as err:
        load_pickled_checkpoint(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_no_other_module_of_the_project_unpickles():
    # The project rule: safetensors, torch.load(weights_only=True), or this one unpickler.
    pattern = re.compile(r"pickle\.loads?\(|Unpickler\b|weights_only\s*=\s*False|torch\.jit\.load|import dill|cloudpickle")
    offenders = []
    for folder in ("models", "train", "export", "runtime", "benchmarks"):
        for path in (REPO / folder).rglob("*.py"):
            if path.relative_to(REPO).as_posix() == "models/safe_unpickle.py":
                continue
            for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
                if pattern.search(line) and not line.lstrip().startswith("#"):
                    offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert offenders == []
