# `make test` builds a virtual environment from nothing and runs the test suite.
PYTHON ?= python3
VENV ?= .venv
# The torch/torchvision pair that installs on the project's machines (open_clip needs
# torchvision); override on other machines, e.g. `make test TORCH_PIN=torch`.
TORCH_PIN ?= torch==2.14.1 torchvision==0.29.1
PIP := $(VENV)/bin/python -m pip

.PHONY: test venv clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q $(TORCH_PIN)
	$(PIP) install -q -e '.[train,dev]'
	touch $@

venv: $(VENV)/.installed

test: venv
	$(VENV)/bin/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
