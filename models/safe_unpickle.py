"""The one restricted unpickler of fhtp, for the pickled checkpoints of the official HTT/FHTP code.

Those files are `torch.save` dicts whose `scheduler` entry is a pickled
`torch.optim.lr_scheduler.StepLR` carrying the whole Adam optimizer (its `state` a
`collections.defaultdict` keyed by parameters). `torch.load(weights_only=True)` cannot
read them, and a plain unpickle would run whatever callable the file names. This module
is a `pickle_module` for `torch.load` whose unpickler resolves globals from a fixed table
only and never imports a module:

  admitted    torch's tensor/parameter rebuild functions, the storage types, torch dtypes
              and torch.Size, and plain containers and values (dict, list, tuple, set,
              frozenset, collections.OrderedDict / defaultdict, int, float, bool, str,
              bytes, complex).
  placeholder any global under `torch.optim` (StepLR, Adam, ...) becomes an inert
              `OptimizerPlaceholder` that only stores the state the file gives it.
  refused     everything else, with `ForbiddenGlobalError` naming the global.

Use `load_pickled_checkpoint(path)`; every other part of fhtp reads safetensors or
`torch.load(weights_only=True)` and never unpickles.
"""
from __future__ import annotations

import _compat_pickle
import collections
import io
import pickle
import sys
import zipfile
from pathlib import Path
from typing import Any

import torch

from fhtp.runtime.errors import FhtpError


def _latin1_bytes(text: str, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """Protocol 2 writes bytes as _codecs.encode(text, 'latin1'); no other codec is ever looked up."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refused _codecs.encode with encoding {encoding!r}: only latin1 bytes are admitted")
    return text.encode("latin1")


# Safe to call with any arguments a file may give: they build values, nothing else.
_PLAIN = {
    ("builtins", "dict"): dict, ("builtins", "list"): list, ("builtins", "tuple"): tuple,
    ("builtins", "set"): set, ("builtins", "frozenset"): frozenset, ("builtins", "int"): int,
    ("builtins", "float"): float, ("builtins", "bool"): bool, ("builtins", "str"): str,
    ("builtins", "bytes"): bytes, ("builtins", "bytearray"): bytearray, ("builtins", "complex"): complex,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("collections", "defaultdict"): collections.defaultdict,
    ("torch", "Size"): torch.Size,
    ("_codecs", "encode"): _latin1_bytes,
}
# torch's own rebuild functions (the ones torch.load(weights_only=True) admits too) and the
# tensor types _rebuild_from_type_v2 may cast to.
_TORCH_REBUILD = {
    ("torch._utils", name): getattr(torch._utils, name)
    for name in ("_rebuild_tensor", "_rebuild_tensor_v2", "_rebuild_tensor_v3", "_rebuild_parameter",
                 "_rebuild_parameter_with_state")
    if hasattr(torch._utils, name)
}
_TORCH_REBUILD[("torch._tensor", "_rebuild_from_type_v2")] = torch._tensor._rebuild_from_type_v2
_TORCH_REBUILD[("torch", "Tensor")] = torch.Tensor
_TORCH_REBUILD[("torch.nn.parameter", "Parameter")] = torch.nn.Parameter
_STORAGE_NAMES = ("FloatStorage", "DoubleStorage", "HalfStorage", "BFloat16Storage", "LongStorage", "IntStorage",
                  "ShortStorage", "CharStorage", "ByteStorage", "BoolStorage", "UntypedStorage")
_STORAGES = {("torch", n): getattr(torch, n) for n in _STORAGE_NAMES if hasattr(torch, n)}
_DTYPES = {("torch", n): v for n, v in vars(torch).items() if isinstance(v, torch.dtype)}

ADMITTED_GLOBALS: dict[tuple[str, str], Any] = {**_PLAIN, **_TORCH_REBUILD, **_STORAGES, **_DTYPES}
PLACEHOLDER_MODULE = "torch.optim"


class ForbiddenGlobalError(FhtpError, pickle.UnpicklingError):
    """The pickle names a global outside the admitted table; nothing of it was called."""

    def __init__(self, module: str, name: str):
        self.global_name = f"{module}.{name}"
        super().__init__(f"refused to unpickle the global {self.global_name}: fhtp's restricted unpickler admits only "
                         f"tensors, plain containers and (as inert placeholders) torch.optim objects")


class PickledCheckpointError(FhtpError, ValueError):
    """A pickled checkpoint is missing, unreadable, of an unsupported kind, or names a forbidden global."""


class OptimizerPlaceholder:
    """Stands in for a pickled torch.optim object (StepLR, Adam, ...). It runs nothing: it keeps the
    constructor arguments and the state the pickle hands it, for inspection only."""

    pickled_global = "torch.optim"

    def __init__(self, *args, **kwargs):
        self.args = args
        self.kwargs = kwargs
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __repr__(self) -> str:
        return f"<inert placeholder for {self.pickled_global}>"


_placeholders: dict[str, type] = {}


def placeholder_class(module: str, name: str) -> type:
    """One placeholder class per torch.optim global, named after it (cached)."""
    qualified = f"{module}.{name}"
    if qualified not in _placeholders:
        _placeholders[qualified] = type(f"Inert[{qualified}]", (OptimizerPlaceholder,), {"pickled_global": qualified})
    return _placeholders[qualified]


def resolve_global(module: str, name: str) -> Any:
    """What a GLOBAL/STACK_GLOBAL/INST opcode may refer to. Never imports anything."""
    if (module, name) in _compat_pickle.NAME_MAPPING:  # Python 2 names (protocol 2 writes __builtin__)
        module, name = _compat_pickle.NAME_MAPPING[(module, name)]
    module = _compat_pickle.IMPORT_MAPPING.get(module, module)
    found = ADMITTED_GLOBALS.get((module, name))
    if found is not None:
        return found
    if module == PLACEHOLDER_MODULE or module.startswith(PLACEHOLDER_MODULE + "."):
        return placeholder_class(module, name)
    raise ForbiddenGlobalError(module, name)


class Unpickler(pickle.Unpickler):
    """pickle.Unpickler whose find_class consults the admitted table only (see the module docstring)."""

    def find_class(self, module: str, name: str) -> Any:
        return resolve_global(module, name)


def load(file, **kwargs) -> Any:
    """pickle.load with the restricted Unpickler (torch.load calls it for the legacy format's headers)."""
    return Unpickler(file, **kwargs).load()


def loads(data: bytes, **kwargs) -> Any:
    return Unpickler(io.BytesIO(data), **kwargs).load()


def checkpoint_head(path: Path, error: type[Exception], folder_message: str) -> bytes:
    """The first 9 bytes of a checkpoint file (enough to tell safetensors, zip and legacy
    pickles apart), or `error` with one line naming the file: not found, a folder
    (`folder_message`), or unreadable."""
    if not path.exists():
        raise error(f"{path}: checkpoint not found")
    if path.is_dir():
        raise error(f"{path}: {folder_message}")
    try:
        with open(path, "rb") as f:
            return f.read(9)
    except OSError as e:
        raise error(f"{path}: cannot read ({e.strerror})") from None


def load_pickled_checkpoint(path: str | Path) -> Any:
    """Read a torch.save file (zip or legacy format) with the restricted unpickler, tensors on the CPU.

    Raises PickledCheckpointError with one line naming the file for a missing or unreadable
    file, a TorchScript archive (torch.load would hand it to torch.jit.load, which runs its
    code), a safetensors file, or a forbidden global.
    """
    path = Path(path)
    head = checkpoint_head(path, PickledCheckpointError, "is a folder, not a checkpoint file")
    if head[:2] == b"PK":
        try:
            with zipfile.ZipFile(path) as z:
                names = z.namelist()
        except (zipfile.BadZipFile, OSError) as e:
            raise PickledCheckpointError(f"{path}: a damaged zip file ({e})") from None
        if any(n.endswith("/constants.pkl") or "/code/" in n for n in names):
            raise PickledCheckpointError(f"{path}: a TorchScript archive, not a torch.save checkpoint; fhtp does not "
                                         f"load TorchScript (it would run the archive's code)")
        if not any(n.endswith("data.pkl") for n in names):
            raise PickledCheckpointError(f"{path}: a zip file without data.pkl, not a torch.save checkpoint")
    elif head[:1] != b"\x80":
        if head[8:9] == b"{":  # safetensors: an 8-byte header length, then the JSON header
            raise PickledCheckpointError(f"{path}: looks like a safetensors file; fhtp-import takes the pickled "
                                         f"checkpoints of the official HTT/FHTP code")
        raise PickledCheckpointError(f"{path}: not a torch.save checkpoint (neither zip nor pickle)")
    try:
        return torch.load(str(path), map_location="cpu", pickle_module=sys.modules[__name__], weights_only=False)
    except ForbiddenGlobalError as e:
        raise PickledCheckpointError(f"{path}: {e}") from None
    except RuntimeError as e:
        if "explicit pickle_module" in str(e):
            raise PickledCheckpointError(
                f"{path}: the environment sets TORCH_FORCE_WEIGHTS_ONLY_LOAD, with which torch refuses any "
                f"unpickler; unset it for fhtp-import (it reads official checkpoints with fhtp's restricted "
                f"unpickler, never a plain one)") from None
        raise PickledCheckpointError(f"{path}: unreadable torch checkpoint ({_first_line(e)})") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, KeyError, IndexError,
            OSError, zipfile.BadZipFile) as e:
        raise PickledCheckpointError(f"{path}: unreadable torch checkpoint ({type(e).__name__}: {_first_line(e)})") from None


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0][:200] if text else type(e).__name__
