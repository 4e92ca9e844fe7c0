"""The bundle fhtp-bench measures: a bundle folder (--model), verified, or a random-init
bundle of a preset (--preset, needs torch) exported into a temporary folder."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Callable

from fhtp.runtime.bundle import BundleError, load_manifest

from .options import BenchError, BenchOptions


def have_torch() -> bool:
    """Whether torch and the model code import (the --preset export and the PyTorch sections need them)."""
    try:
        import torch  # noqa: F401

        import fhtp.models.network  # noqa: F401
    except ImportError:
        return False
    return True


class BenchBundle:
    """The bundle under test, exported into a temporary folder for --preset."""

    def __init__(self, options: BenchOptions, log: Callable[[str], None]):
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.model = None  # the torch model, when this run made it
        self.export_s: float | None = None
        if options.model is not None:
            self.folder = Path(options.model)
            try:
                self.manifest = load_manifest(self.folder, verify=True)
            except BundleError as e:
                raise BenchError(str(e)) from None
            self.description = f"bundle {self.folder} ({self.manifest.config.get('preset')}, " \
                               f"{self.manifest.config.get('backbone')})"
            return
        if not have_torch():
            raise BenchError(f"--preset {options.preset}: exporting a random-init bundle needs torch "
                             "(pip install 'fhtp[train]'), or pass --model BUNDLE")
        from fhtp.export import ExportError, export_bundle
        from fhtp.models.checkpoint import random_init_checkpoint
        from fhtp.models.config import ConfigError, preset_config

        try:
            cfg = preset_config(options.preset)
        except ConfigError as e:
            raise BenchError(f"--preset: {e}") from None
        self._tmp = tempfile.TemporaryDirectory(prefix="fhtp-bench-bundle-")
        self.folder = Path(self._tmp.name) / f"{options.preset}-random"
        ckpt = random_init_checkpoint(cfg)
        self.model = ckpt.model
        log(f"exporting a random-init {options.preset} bundle{' (FP32 + INT8)' if options.int8 else ''} "
            f"into {self.folder} ...")
        t0 = time.perf_counter()
        try:
            export_bundle(ckpt.model, ckpt.labels, ckpt.taxonomy, self.folder,
                          int8=options.int8, check_parity=False, log=lambda line: None)
        except ExportError as e:
            raise BenchError(f"--preset {options.preset}: export failed: {e}") from None
        self.export_s = time.perf_counter() - t0
        log(f"exported in {self.export_s:.0f} s")
        self.manifest = load_manifest(self.folder, verify=True)
        self.description = f"random-init {options.preset} ({cfg.backbone})"

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
