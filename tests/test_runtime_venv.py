"""The runtime is what an edge device installs: `pip install .` without extras (numpy,
onnxruntime, opencv, click from the package index) must be enough to run fhtp-run, with
no torch anywhere in the environment."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import venv
from pathlib import Path

from runtime_support import tiny_bundle, write_clip

PROJECT = Path(__file__).resolve().parents[1]
NOT_SHIPPED = shutil.ignore_patterns(".git", ".venv*", "__pycache__", "*.egg-info", "build", "runs", "scratch",
                                     ".pytest_cache", "tests")


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    return env


def test_runtime_installs_and_runs_in_a_venv_without_torch(tmp_path_factory, tmp_path):
    """Also proves the demo hook: a bundle and sample clip placed in runtime/demo/ are
    installed as package data and run by a bare `fhtp-run`."""
    bundle, _ = tiny_bundle(tmp_path_factory)
    project = tmp_path / "project"
    shutil.copytree(PROJECT, project, ignore=NOT_SHIPPED)  # a clean checkout's files, not this tree's build state
    demo = project / "runtime" / "demo"
    shutil.rmtree(demo / "bundle", ignore_errors=True)
    shutil.copytree(bundle, demo / "bundle")
    write_clip(demo / "sample.mp4", frames=12)
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True, clear=True)
    python, env = env_dir / "bin" / "python", _clean_env()
    install = subprocess.run([str(python), "-m", "pip", "install", "-q", str(project)], capture_output=True, text=True,
                             env=env, cwd=tmp_path)
    assert install.returncode == 0, install.stderr[-3000:]

    no_torch = subprocess.run([str(python), "-c", "import torch"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert no_torch.returncode != 0 and "No module named 'torch'" in no_torch.stderr

    out = tmp_path / "out"
    shutil.rmtree(project)  # the installed copy must stand on its own
    run = subprocess.run([str(env_dir / "bin" / "fhtp-run"), "--out", str(out), "--video", str(out / "v.mp4")],
                         capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "demo model" in run.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["frames"]["processed"] == 6
    lines = (out / "results.jsonl").read_text().splitlines()
    assert sum(json.loads(line)["type"] == "frame" for line in lines) == 6
    assert (out / "v.mp4").stat().st_size > 0


def test_runtime_imports_nothing_from_torch_or_the_training_side():
    """The quick check of the same rule, in this environment (where torch is installed)."""
    import sys

    code = ("import sys, fhtp.runtime, fhtp.runtime.cli; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'timm', 'open_clip', 'onnx') "
            "or m.startswith(('fhtp.models', 'fhtp.train', 'fhtp.export', 'fhtp.benchmarks'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
