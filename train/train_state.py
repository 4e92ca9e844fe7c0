"""The resumable training state: optimizer, schedule, AMP scaler, epoch, best score and
every random-number generator, in one safetensors file (tensors) with its JSON metadata.

Never a pickle: the tensors are read by safetensors, everything else is JSON. The file is
written atomically, so a run interrupted while saving keeps its previous state.

RNG states are kept per rank (the ranks of a DistributedDataParallel run draw different
dropout masks), as JSON-able dicts:
    {"python": random.getstate(), "numpy": np.random.get_state() parts,
     "torch": torch.get_rng_state() bytes, "cuda": one byte list per visible GPU}
"""
from __future__ import annotations

import json
import random
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from fhtp.runtime.errors import FhtpError

STATE_FORMAT = "fhtp-train-state"
STATE_VERSION = 1


class TrainStateError(FhtpError, ValueError):
    """The training-state file is missing, unreadable or does not fit the run."""


# ---------------------------------------------------------------------- RNG
def capture_rng_state() -> dict:
    """This process's generators as a JSON-able dict."""
    np_state = np.random.get_state()
    state = {
        "python": _to_json(random.getstate()),
        "numpy": {"keys": np_state[1].tolist(), "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                  "cached_gaussian": float(np_state[4])},
        "torch": torch.get_rng_state().tolist(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = [s.tolist() for s in torch.cuda.get_rng_state_all()]
    return state


def restore_rng_state(state: dict) -> None:
    """Inverse of capture_rng_state."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    n = state["numpy"]
    np.random.set_state(("MT19937", np.asarray(n["keys"], dtype=np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"]))
    torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([torch.tensor(s, dtype=torch.uint8) for s in state["cuda"]])


def _to_json(obj):
    if isinstance(obj, tuple):
        return [_to_json(x) for x in obj]
    return obj


# ---------------------------------------------------------------------- the state
@dataclass
class TrainState:
    """Everything beyond the model weights that a bit-exact resume needs."""

    epoch: int  # epochs completed
    optimizer: dict  # torch optimizer state_dict
    scheduler: dict  # torch LR scheduler state_dict
    scaler: dict  # torch.amp.GradScaler state_dict ({} when AMP is off)
    rng: list[dict]  # one capture_rng_state() per rank, index = rank
    best: dict = field(default_factory=dict)  # best validation score and its epoch
    elapsed_s: float = 0.0  # training wall time so far, for time-to-best figures
    ema: dict = field(default_factory=dict)  # ModelEMA.state_dict() tensors ({} without EMA)
    aux: dict = field(default_factory=dict)  # training-only heads' weights, keys "aux.*" ({} without)


def save_train_state(path: str | Path, state: TrainState) -> Path:
    from safetensors.torch import save_file

    path = Path(path)
    tensors: dict[str, torch.Tensor] = {}
    opt_json = {"param_groups": state.optimizer["param_groups"], "state": {}}
    for pid, entries in state.optimizer["state"].items():
        plain = {}
        for name, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"optimizer.{pid}.{name}"] = value.detach().cpu().contiguous()
            else:
                plain[name] = value
        opt_json["state"][str(pid)] = plain
    for name, value in {**state.ema, **state.aux}.items():
        tensors[name] = value.detach().cpu().contiguous()
    rng_json = []
    for rank, rng in enumerate(state.rng):
        tensors[f"rng.{rank}.torch"] = torch.tensor(rng["torch"], dtype=torch.uint8)
        tensors[f"rng.{rank}.numpy_keys"] = torch.tensor(rng["numpy"]["keys"], dtype=torch.int64)
        for i, cuda_state in enumerate(rng.get("cuda", [])):
            tensors[f"rng.{rank}.cuda.{i}"] = torch.tensor(cuda_state, dtype=torch.uint8)
        rng_json.append({"python": rng["python"], "numpy": {k: v for k, v in rng["numpy"].items() if k != "keys"},
                         "cuda_devices": len(rng.get("cuda", []))})
    metadata = {
        "format": STATE_FORMAT,
        "format_version": str(STATE_VERSION),
        "epoch": str(state.epoch),
        "optimizer": json.dumps(opt_json),
        "scheduler": json.dumps(state.scheduler),
        "scaler": json.dumps(state.scaler),
        "rng": json.dumps(rng_json),
        "best": json.dumps(state.best),
        "elapsed_s": repr(float(state.elapsed_s)),
    }
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=metadata)
    tmp.replace(path)
    return path


def load_train_state(path: str | Path) -> TrainState:
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise TrainStateError(f"{path}: training state not found (a run saves it beside last.safetensors)")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # safetensors has its own error types for malformed files
        raise TrainStateError(f"{path}: not a safetensors training state ({type(e).__name__})") from None
    if metadata.get("format") != STATE_FORMAT or metadata.get("format_version") != str(STATE_VERSION):
        raise TrainStateError(f"{path}: not an fhtp training state of version {STATE_VERSION}")
    try:
        opt_json = json.loads(metadata["optimizer"])
        optimizer = {"param_groups": opt_json["param_groups"], "state": {}}
        for pid, plain in opt_json["state"].items():
            entries = dict(plain)
            prefix = f"optimizer.{pid}."
            entries.update({k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)})
            optimizer["state"][int(pid)] = entries
        for group in optimizer["param_groups"]:
            if isinstance(group.get("betas"), list):
                group["betas"] = tuple(group["betas"])
        rng = []
        for rank, meta in enumerate(json.loads(metadata["rng"])):
            entry = {"python": meta["python"],
                     "numpy": {"keys": tensors[f"rng.{rank}.numpy_keys"].tolist(), **meta["numpy"]},
                     "torch": tensors[f"rng.{rank}.torch"].tolist()}
            if meta.get("cuda_devices"):
                entry["cuda"] = [tensors[f"rng.{rank}.cuda.{i}"].tolist() for i in range(meta["cuda_devices"])]
            rng.append(entry)
        return TrainState(epoch=int(metadata["epoch"]), optimizer=optimizer,
                          scheduler=json.loads(metadata["scheduler"]), scaler=json.loads(metadata["scaler"]),
                          rng=rng, best=json.loads(metadata["best"]), elapsed_s=float(metadata["elapsed_s"]),
                          ema={k: v for k, v in tensors.items() if k.startswith("ema")},
                          aux={k: v for k, v in tensors.items() if k.startswith("aux.")})
    except (KeyError, ValueError, TypeError) as e:
        raise TrainStateError(f"{path}: malformed training state ({type(e).__name__}: {e})") from None
