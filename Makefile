# `make test` builds a virtual environment from nothing and runs the test suite.
PYTHON ?= python3
VENV ?= .venv
# The torch/torchvision pair that installs on the project's machines (open_clip needs
# torchvision); override on other machines, e.g. `make test TORCH_PIN=torch`.
TORCH_PIN ?= torch==2.14.1 torchvision==0.29.1
PIP := $(VENV)/bin/python -m pip

.PHONY: test venv clean demo

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q $(TORCH_PIN)
	$(PIP) install -q -e '.[train,dev]'
	touch $@

venv: $(VENV)/.installed

test: venv
	$(VENV)/bin/python -m pytest -q

# `make demo`: a fresh virtual environment with the runtime only (no torch, no extras), then
# fhtp-run on the demo model's sample clip: runs/demo/{results.jsonl,summary.json,demo.mp4}.
DEMO_VENV ?= .venv-demo
demo:
	rm -rf $(DEMO_VENV)
	$(PYTHON) -m venv $(DEMO_VENV)
	$(DEMO_VENV)/bin/python -m pip install -q .
	$(DEMO_VENV)/bin/fhtp-run --out runs/demo --video runs/demo/demo.mp4

clean:
	rm -rf $(VENV) $(DEMO_VENV) build *.egg-info .pytest_cache
