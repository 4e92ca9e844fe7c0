# `make test` builds a virtual environment from nothing and runs the test suite.
PYTHON ?= python3
VENV ?= .venv
# The torch/torchvision pair that installs on the project's machines (open_clip needs
# torchvision); override on other machines, e.g. `make test TORCH_PIN=torch`.
TORCH_PIN ?= torch==2.14.1 torchvision==0.29.1
PIP := $(VENV)/bin/python -m pip

.PHONY: test venv clean demo demo-model demo-model-resume demo-bundle h2o-model

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q $(TORCH_PIN)
	$(PIP) install -q -e '.[train,dev]'
	touch $@

venv: $(VENV)/.installed

# The linter first (pyproject.toml's [tool.ruff]): a finding fails the run before the tests start.
test: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest -q

# `make demo`: a fresh virtual environment with the runtime only (no torch, no extras), then
# fhtp-run on the demo model's sample clip: runs/demo/{results.jsonl,summary.json,demo.mp4}.
DEMO_VENV ?= .venv-demo
demo:
	rm -rf $(DEMO_VENV)
	$(PYTHON) -m venv $(DEMO_VENV)
	$(DEMO_VENV)/bin/python -m pip install -q .
	$(DEMO_VENV)/bin/fhtp-run --out runs/demo --video runs/demo/demo.mp4 --overwrite

# `make demo-model`: rebuild the demo model (its recipe and seed) and the sample clip, then the figures
# in docs/ (learning curves, a contact sheet of the demo clip with predictions drawn).
# The benchmark's 6 subjects (test 5-6, validation 4) plus 12 extra training subjects, then the
# tiny preset (fhtp.train.optim.TRAIN_PRESETS, in its NCHW layout) for 4 single-frame and 3 clip
# epochs with half the training clips' hands re-coloured to another skin tone. It trains on PROCS
# processes of one thread each (torchrun, BatchNorm synchronised over them, each taking 1/PROCS of
# the recipe's 4 clips and 64 single frames per step); PROCS=1 trains in one process of THREADS
# threads (on cores shared with other jobs THREADS=1 is faster there). The regenerated tree's files
# are new, so the old frame cache (25 GB) is deleted rather than left beside the new one. Its
# measured time on each machine: README, "Results on the generated benchmark" (on the slower AMD
# machine it needs more than one 90-minute stretch: `make demo-model-resume` finishes it).
PROCS ?= 2
THREADS ?= 2
DEMO_DATA ?= runs/demo-data
DEMO_RUN ?= runs/demo-model
ifeq ($(PROCS),1)
DEMO_TRAIN = $(VENV)/bin/fhtp-train --threads $(THREADS)
DEMO_BATCHES =
else
DEMO_TRAIN = OMP_NUM_THREADS=1 $(VENV)/bin/torchrun --standalone --nproc-per-node $(PROCS) $(VENV)/bin/fhtp-train \
	--threads 1 --sync-batchnorm
DEMO_BATCHES = --batch-size $(shell expr 4 / $(PROCS)) --frame-batch-size $(shell expr 64 / $(PROCS))
endif
DEMO_SYNTH = $(VENV)/bin/fhtp-synth --format fpha --out $(DEMO_DATA) --subjects 6 --test-subjects 2 \
	--extra-train-subjects 12 --sequences-per-action 5 --frame-size 480x270 --seed 0 --workers 2
DEMO_RECIPE = --preset tiny --data synth --root $(DEMO_DATA) --cache-dir $(DEMO_DATA)-cache --out $(DEMO_RUN) \
	--seed 0 --epochs 7 --frame-epochs 4 --skin-tone-augment 0.5 $(DEMO_BATCHES) --no-progress
demo-model: venv
	rm -rf $(DEMO_RUN) $(DEMO_DATA)-cache
	$(DEMO_SYNTH) --overwrite
	$(DEMO_TRAIN) $(DEMO_RECIPE)
	$(MAKE) demo-bundle

# `make demo-model-resume`: finish a `make demo-model` that was cut short (a session that ended,
# Ctrl-C), wherever it was: a generation cut short continues from its finished sequences (fhtp-synth
# --resume, the same bytes), then the training starts; a training cut short continues from the run's
# last finished epoch (bit-exactly with the same PROCS and THREADS; a run with all its epochs is not
# trained again); then the same export, clip and figures. The old run and frame cache were deleted
# before the generation started, so neither is mixed with the new tree.
demo-model-resume: venv
	if [ -d $(DEMO_DATA).partial ]; then $(DEMO_SYNTH) --resume; fi
	if [ -f $(DEMO_RUN)/last.safetensors ]; then $(DEMO_TRAIN) --resume --out $(DEMO_RUN) --no-progress; \
	else rm -rf $(DEMO_RUN) && $(DEMO_TRAIN) $(DEMO_RECIPE); fi
	$(MAKE) demo-bundle

# The steps after training: the bundle from the run's best checkpoint, the sample clip and its
# ground truth, the figures, and how the demo's results agree with that truth (missed hands, 2D
# error, action label: DEMO_CHECK). The clip's subject is of another seed, so no one the model has
# seen, in the darkest skin tone (the one the benchmark's subjects lacked before they were drawn
# to cover every tone; the clip is the same as before that change).
DEMO_TRUTH ?= runs/demo-truth.json
DEMO_CHECK ?= runs/demo-check.json
demo-bundle: venv
	$(VENV)/bin/fhtp-export $(DEMO_RUN)/best.safetensors --out runtime/demo/bundle --int8 --force
	$(VENV)/bin/python -m fhtp.train.data.synth.video runtime/demo/sample.mp4 \
		--actions open_juice_bottle,pour_juice_bottle,drink_soda_can --seed 1 --subject 1 --skin-tone 5 \
		--truth $(DEMO_TRUTH)
	$(VENV)/bin/python -m fhtp.train.curves $(DEMO_RUN) docs/learning_curves.png --title "tiny preset on the generated FPHA benchmark"
	$(VENV)/bin/fhtp-run --out runs/demo-sheet --video runs/demo-sheet/demo.mp4 --overwrite
	$(VENV)/bin/python -m fhtp.runtime.contact_sheet runs/demo-sheet/demo.mp4 docs/demo_contact_sheet.png --frames 12
	$(VENV)/bin/python -m fhtp.train.clip_check runs/demo-sheet/results.jsonl $(DEMO_TRUTH) --json $(DEMO_CHECK)

# `make h2o-model`: the two-hand model of the README's H2O results (not shipped as a bundle):
# the H2O layout's 4 subjects (train 1-2, validation 3, test 4) plus 6 extra training subjects,
# the tiny preset with the schedule it was trained with (2 single-frame + 6 clip epochs, an earlier
# version of the preset's), its test evaluation (runs/h2o-model/eval-test) and an export to
# runs/h2o-bundle. One thread in the preset's NCHW layout: channels-last at one thread is MobileNetV3's
# slowest float32 setting (133 vs 175 train frames/s, the README's train-throughput table). The old
# frame cache goes with the old tree, as in demo-model.
H2O_DATA ?= runs/h2o-data
H2O_RUN ?= runs/h2o-model
h2o-model: venv
	$(VENV)/bin/fhtp-synth --format h2o --out $(H2O_DATA) --extra-train-subjects 6 --frame-size 480x270 --seed 0 \
		--workers 2 --overwrite
	rm -rf $(H2O_RUN) $(H2O_DATA)-cache
	$(VENV)/bin/fhtp-train --preset tiny --data synth --root $(H2O_DATA) --cache-dir $(H2O_DATA)-cache \
		--out $(H2O_RUN) --seed 0 --epochs 8 --frame-epochs 2 --threads 1 --no-progress
	$(VENV)/bin/fhtp-eval $(H2O_RUN) --data synth --root $(H2O_DATA) --cache-dir $(H2O_DATA)-cache --split test \
		--threads 1 --out $(H2O_RUN)/eval-test
	$(VENV)/bin/fhtp-export $(H2O_RUN)/best.safetensors --out runs/h2o-bundle --int8 --force

clean:
	rm -rf $(VENV) $(DEMO_VENV) build *.egg-info .pytest_cache
