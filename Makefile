# tcjax — every target creates the virtual environment itself when it is missing.
PYTHON ?= python3
comma  := ,
VENV   ?= .venv
PY     := $(VENV)/bin/python
RUN_STAMP := $(VENV)/.installed-run
STAMP  := $(VENV)/.installed-dev
TORCH_VENV ?= .venv-torch

.PHONY: install test test-heavy lint bench synth dataset train train-multiprocess sweep eval demo \
	cameras benchmark view

# The pipeline's places. DATA is a TotalCapture root: a real download
# (`make dataset DATA=/path/to/TotalCapture`, remembered in DATA_MEMO, so that the `make train`
# and `make eval` after it use it without repeating DATA), else the synthetic capture.
SYNTH_DIR  ?= data/synth
# The demo's capture: 5 subjects × 12 takes × 60 frames (1 s; the generator's default is 20 s),
# 8 cameras at 240×136 (the width of the dataset's working mattes), sized so that `make demo`
# fits in 10 minutes on 2 cores.
SYNTH_ARGS ?= --subjects 5 --frames 60 --width 240 --height 136 --seed 0
DATA_MEMO  := data/.last-capture
DATA       ?= $(or $(shell cat $(DATA_MEMO) 2>/dev/null),$(SYNTH_DIR))
# One tfds directory per capture: building one never overwrites another.
TFDS_DIR   ?= data/tfds/$(notdir $(abspath $(DATA)))
# The builder configs `make dataset` builds (comma-separated): pvh (every camera), pvh_cams1357,
# pvh_cams2468 (camera subsets), pvh_paper (§3.1's 1 cm voxels from full-resolution mattes, what
# experiments/paper.py reads), mattes.
DATASET_CONFIGS ?= $(if $(filter paper,$(EXPERIMENT)),pvh_paper$(comma)crops_paper,pvh)
CONFIG     ?= experiments/demo.py
EXPERIMENT := $(basename $(notdir $(firstword $(subst :, ,$(CONFIG)))))
WORKDIR    ?= work/$(EXPERIMENT)
RESULTS    ?= results/$(EXPERIMENT)
ARGS       ?=
# Runs trained at once, each in its own process on its share of the cores (tcjax.training.concurrent_runs;
# CPU only): 1 trains them one after another. The demo's small models train sooner two at a time
# on 2 cores; it takes one per core, up to 4.
JOBS       ?= 1
DEMO_JOBS  ?= $(shell n=$$(nproc); echo $$(( n < 4 ? n : 4 )))

install: $(STAMP)

# JAX's persistent compilation cache for the pipeline's steps: a rerun after a change (a new
# config, another dataset) skips the compilations it has seen.
JAX_CACHE ?= $(CURDIR)/.cache/jax
synth dataset train train-multiprocess sweep eval demo demo-h36m cameras view: \
	export JAX_COMPILATION_CACHE_DIR = $(JAX_CACHE)

# Two layers: the runtime (what the pipeline and `make demo` need, no TensorFlow) and, on top, the
# dev extra (test harness, scipy oracle, TensorFlow for tfds.load). Both reinstall when the
# dependency list or the pinned versions change. --no-compile leaves the bytecode to the first
# import, which compiles only the modules it loads: the runtime installs in 20 s instead of 44
# (2-core VM, a fresh venv), and the first import costs 1.5 s more.
$(RUN_STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile -c constraints.txt -e .
	touch $@

$(STAMP): $(RUN_STAMP)
	$(PY) -m pip install -q --no-compile -c constraints.txt -e '.[dev]'
	touch $@

# Two workers, each test file on one (they share module fixtures); the 25 slowest tests listed at
# the end. `make test` leaves out the tests marked heavy and beam_full (pyproject.toml).
PYTEST := $(PY) -m pytest -n 2 --dist loadfile --durations=25
test: $(STAMP)
	$(PYTEST)

# The tests marked heavy, each 10 s or more on 2 cores: training on several JAX processes or
# jobs (kill -9 and resume included), whole dataset builds (the tfds harness, Beam, worker pools,
# without TensorFlow), and the pipeline on Human3.6M and on 3- and 4-camera rigs. CI runs them
# after `make test`. The larger Beam builds (beam_full) stay out of both.
test-heavy: $(STAMP)
	$(PYTEST) -m "heavy and not beam_full"

lint: $(STAMP)
	$(VENV)/bin/ruff check tcjax tests benchmarks experiments data_pipelines

# The PyTorch peer of the ConvNet benchmark (benchmarks/torch_peer.py) runs in its own
# environment; torch is not a dependency of tcjax.
$(TORCH_VENV)/.installed-stamp:
	test -x $(TORCH_VENV)/bin/python || $(PYTHON) -m venv $(TORCH_VENV)
	$(TORCH_VENV)/bin/pip install -q torch==2.13.0 numpy absl-py
	touch $@

bench: $(STAMP) $(TORCH_VENV)/.installed-stamp
	$(PY) -m benchmarks.pvh_bench
	$(PY) -m benchmarks.convnet_bench
	$(PY) -m benchmarks.dataset_bench
	$(PY) -m benchmarks.dataset_scaling
	$(PY) -m benchmarks.dataset_1080p

# --- the pipeline: capture → tfds dataset → training → evaluation ------------------------------
# Each step leaves a stamp, so a rerun redoes only what its inputs changed: the dataset's names
# its configs and the builder's VERSION, training's is a digest of the predictions it wrote.
# A builder's VERSION ("1.3.0"), read from its module: $(call builder_version,<module file>).
builder_version = $(or $(shell sed -n 's/^ *VERSION = tfds\.core\.Version("\([0-9.]*\)")$$/\1/p' \
	$(1)),$(error $(1): no line VERSION = tfds.core.Version("X.Y.Z") to read the version from))
# Replaces the stamp $@ by the digest of the predictions in the workdir $(1) only when that
# differs, so that what depends on $@ is redone only when training changed them (make looks at
# a target's time again after its recipe has run).
stamp_predictions = sha256sum $(1)/predictions/*.npz > $@.new && \
	if cmp -s $@.new $@; then rm $@.new; else mv $@.new $@; fi
TC_BUILDER    := data_pipelines/total_capture/total_capture_dataset_builder.py
TC_VERSION    := $(call builder_version,$(TC_BUILDER))
SYNTH_STAMP   := $(SYNTH_DIR)/.complete
DATASET_STAMP := $(TFDS_DIR)/.complete-$(subst $(comma),-,$(DATASET_CONFIGS))-$(TC_VERSION)
TRAIN_STAMP   := $(WORKDIR)/.predictions.sha256
EVAL_STAMP    := $(RESULTS)/metrics.json

ifeq ($(DATA),$(SYNTH_DIR))
DATA_DEP := $(SYNTH_STAMP)
endif

synth: $(SYNTH_STAMP)
$(SYNTH_STAMP): $(RUN_STAMP) $(wildcard tcjax/synth/*.py) $(wildcard tcjax/formats/totalcapture/*.py)
	$(PY) -m tcjax.synth --out $(SYNTH_DIR) $(SYNTH_ARGS)
	touch $@

# The dataset is rebuilt when its capture changes (the synthetic one: its stamp) or the builder's
# VERSION does, not when a source file does: a change to what the examples hold bumps VERSION
# (and RELEASE_NOTES), and tfds keeps each version in a directory of its own; an edit that leaves
# the examples as they were needs no rebuild, which takes minutes (the demo) to hours (a real
# capture). A rebuild is swapped in only once finished (data_pipelines/total_capture/publish.py),
# so one that fails or is killed leaves the old dataset. To rebuild at the same version, delete
# the stamp (data/tfds/<capture>/.complete-*). Training refuses a workdir trained on examples
# that a rebuild changed (its fingerprint, below).
dataset: $(DATASET_STAMP)
WORKERS ?= $(shell nproc)
$(DATASET_STAMP): $(RUN_STAMP) $(DATA_DEP)
	$(PY) -m data_pipelines.total_capture --manual_dir $(DATA) --data_dir $(TFDS_DIR) \
		--config $(DATASET_CONFIGS) --workers $(WORKERS) --overwrite
	$(if $(DATA_DEP),,echo $(abspath $(DATA)) > $(DATA_MEMO))
	touch $@

# Training always runs tcjax.main, which knows what is left to do: it refuses a workdir made from
# another dataset or config (its fingerprint.json, tcjax.training.workdir: delete the workdir or
# choose another WORKDIR), resumes an unfinished run, and of a finished one reads the results
# back and writes the same predictions again. A change to the training code alone retrains
# nothing: delete the workdir to train afresh.
.PHONY: FORCE
train: $(TRAIN_STAMP)
$(TRAIN_STAMP): $(DATASET_STAMP) FORCE
	$(PY) -m tcjax.main --config=$(CONFIG) --workdir=$(WORKDIR) \
		--config.data.data_dir=$(TFDS_DIR) --jobs=$(JOBS) $(ARGS)
	$(call stamp_predictions,$(WORKDIR))

# The same training on NPROC local JAX processes, one CPU device each, coordinator on localhost
# (tcjax.launch; docs/scale.md, "Training on many JAX processes"): the same parameters and
# metrics as one process with NPROC devices. No stamp: rerunning resumes, as `make train` does.
NPROC ?= 2
train-multiprocess: $(DATASET_STAMP)
	$(PY) -m tcjax.launch --nproc=$(NPROC) -- --config=$(CONFIG) --workdir=$(WORKDIR) \
		--config.data.data_dir=$(TFDS_DIR) $(ARGS)

sweep: $(DATASET_STAMP)
	$(PY) -m tcjax.sweep --config=$(CONFIG) --workdir=$(WORKDIR)_sweep -- \
		--config.data.data_dir=$(TFDS_DIR) $(ARGS)

# The evaluation is printed once, by `eval`, whether it was just computed or is up to date.
# Then it is stamped (results/<experiment>/run.json: commit, machine, date, wall times;
# tcjax.evaluation.results_doc), for `make results-doc`. RUN_STARTED_AT (seconds since the epoch,
# set by `make demo` and `make benchmark` at their start) adds the total wall time of RUN_TARGET.
RUN_STARTED_AT ?=
RUN_TARGET     ?=
RUN_WALL_ARGS   = $(if $(RUN_STARTED_AT),--wall_s=$$(( $$(date +%s) - $(RUN_STARTED_AT) )) \
	--wall_of="make $(RUN_TARGET) from its start to this stamp$(comma) whatever it had to \
	install or build included")
eval: $(EVAL_STAMP)
	@cat $(RESULTS)/evaluation.md
# Redone when training changed the predictions or the evaluation's own code changed
# (EVAL_CODE); the code it calls below that (the metrics in tcjax/geometry/) is not followed:
# delete $(RESULTS)/metrics.json to redo it.
EVAL_CODE := tcjax/evaluate.py $(wildcard tcjax/evaluation/*.py)
$(EVAL_STAMP): $(TRAIN_STAMP) $(EVAL_CODE)
	started=$$(date +%s) && $(PY) -m tcjax.evaluate --workdir=$(WORKDIR) --out=$(RESULTS) \
		--capture=$(DATA) --config=$(CONFIG) --data_dir=$(TFDS_DIR) \
		$(if $(EVAL_SPLIT),--split=$(EVAL_SPLIT)) > /dev/null && \
	$(PY) -m tcjax.evaluation.results_doc stamp --workdir=$(WORKDIR) --results=$(RESULTS) \
		--evaluation_started=$$started $(RUN_WALL_ARGS)

# The 3-D viewer (tcjax.view, the optional extra .[view]): a Rerun recording of one test
# sequence of the capture (cameras, videos, mattes, PVH, Vicon skeleton, IMU bone frames) with
# the trained run's estimates and errors, in $(RESULTS)/view.rrd; `rerun $(RESULTS)/view.rrd`
# opens it. The sequence is the one tcjax.evaluate's pictures follow unless VIEW_SEQUENCE says
# (e.g. s1/walking2); VIEW_ARGS adds flags (--frames=0:120, --convention_error=…,
# --screenshot=view.png). Without CONFIG it records the demo's run, with the variables `make demo`
# trains it with (VIEW_DEMO_ARGS: keep them the demo's), so that after `make demo` nothing is
# rebuilt or retrained; with CONFIG, the run `make train` with the same variables trains.
VIEW_STAMP := $(VENV)/.installed-view
$(VIEW_STAMP): $(RUN_STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[view]'
	touch $@
VIEW_DEMO_ARGS = DATA=$(SYNTH_DIR) CONFIG=experiments/demo.py:tricpm \
	DATASET_CONFIGS=pvh$(comma)crops JOBS=$(DEMO_JOBS)
ifeq ($(origin CONFIG),file)
view:
	@$(MAKE) --no-print-directory view $(VIEW_DEMO_ARGS)
else
view: $(VIEW_STAMP) $(TRAIN_STAMP)
	$(PY) -m tcjax.view --capture=$(DATA) --workdir=$(WORKDIR) --out=$(RESULTS)/view.rrd \
		$(if $(VIEW_SEQUENCE),--sequence=$(VIEW_SEQUENCE)) $(VIEW_ARGS)
endif

# Always the synthetic capture and the demo config with Tri-CPM (experiments/demo.py:tricpm: the
# paper's three stages and Tri-CPM's CPM, LSTM and fusion), whatever DATA and CONFIG say; its
# capture's pvh and crops configs; the runs two at a time on a 2-core machine (JOBS).
demo:
	@started=$$(date +%s); $(MAKE) --no-print-directory eval DATA=$(SYNTH_DIR) \
		CONFIG=experiments/demo.py:tricpm DATASET_CONFIGS=pvh$(comma)crops JOBS=$(DEMO_JOBS) \
		RUN_STARTED_AT=$$started RUN_TARGET=demo

# Seen and unseen cameras (experiments/cameras.py) on the demo's capture: trained on cameras
# 1, 3, 5, 7; one table on those, one on cameras 2, 4, 6, 8 (results/cameras/*_cameras/).
CAMERAS_ARGS = DATA=$(SYNTH_DIR) CONFIG=experiments/cameras.py \
	DATASET_CONFIGS=pvh_cams1357,pvh_cams2468 WORKDIR=work/cameras
cameras:
	@$(MAKE) --no-print-directory eval $(CAMERAS_ARGS) RESULTS=results/cameras/seen_cameras
	@$(MAKE) --no-print-directory eval $(CAMERAS_ARGS) RESULTS=results/cameras/unseen_cameras \
		EVAL_SPLIT=pvh_cams2468/test

# The benchmark: a larger capture of its own and experiments/benchmark.py, unattended
# (≤ 90 minutes on 2 CPU cores); it writes results/benchmark/.
BENCHMARK_DIR       ?= data/synth_benchmark
BENCHMARK_SYNTH_ARGS ?= --subjects 5 --frames 150 --width 240 --height 136 --seed 0
benchmark:
	@started=$$(date +%s); $(MAKE) --no-print-directory eval SYNTH_DIR=$(BENCHMARK_DIR) \
		DATA=$(BENCHMARK_DIR) SYNTH_ARGS="$(BENCHMARK_SYNTH_ARGS)" CONFIG=experiments/benchmark.py \
		RUN_STARTED_AT=$$started RUN_TARGET=benchmark

# docs/results.md and the README's demo table, written from the stamped runs, never typed
# (tcjax.evaluation.results_doc): every results/**/ with metrics.json and the run.json that
# `make eval` writes is copied into docs/results/<experiment>.json (commit them: git keeps the
# earlier runs), and results/bench.json (`make bench`) once stamped; then both are rendered.
.PHONY: results-doc
BENCH_RESULTS := results/bench.json
results-doc: $(RUN_STAMP) $(if $(wildcard $(BENCH_RESULTS)),$(BENCH_RESULTS:.json=.run.json))
	$(PY) -m tcjax.evaluation.results_doc record --all
	$(PY) -m tcjax.evaluation.results_doc render
$(BENCH_RESULTS:.json=.run.json): $(BENCH_RESULTS)
	$(PY) -m tcjax.evaluation.results_doc stamp --bench=$<

# --- Human3.6M (docs/human36m.md) ---------------------------------------------------------------
# H36M_DATA is a Human3.6M release root (`make dataset-h36m H36M_DATA=/path/to/h36m`, with the
# community camera-parameters.json copied into it), else the synthetic release: 7 subjects × 30
# sequences × 50 frames, 4 cameras at 200×200 / 200×202.
H36M_SYNTH_DIR  ?= data/synth_h36m
H36M_SYNTH_ARGS ?= --frames 50 --width 200 --height 200 --seed 0
H36M_DATA       ?= $(H36M_SYNTH_DIR)
H36M_TFDS_DIR   ?= data/tfds/$(notdir $(abspath $(H36M_DATA)))
H36M_CONFIGS    ?= pvh
H36M_STAMP      := $(VENV)/.installed-h36m
H36M_SYNTH_STAMP   := $(H36M_SYNTH_DIR)/.complete
H36M_VERSION       := $(call builder_version,data_pipelines/human36m/human36m_dataset_builder.py)
H36M_DATASET_STAMP := $(H36M_TFDS_DIR)/.complete-h36m-$(subst $(comma),-,$(H36M_CONFIGS))
H36M_DATASET_STAMP := $(H36M_DATASET_STAMP)-$(H36M_VERSION)
ifeq ($(H36M_DATA),$(H36M_SYNTH_DIR))
H36M_DATA_DEP := $(H36M_SYNTH_STAMP)
endif

.PHONY: synth-h36m dataset-h36m
$(H36M_STAMP): $(RUN_STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[h36m]'
	touch $@

synth-h36m: $(H36M_SYNTH_STAMP)
$(H36M_SYNTH_STAMP): $(H36M_STAMP) tcjax/synth/human36m.py $(wildcard tcjax/formats/human36m/*.py)
	$(PY) -m tcjax.synth.human36m --out $(H36M_SYNTH_DIR) --workers $(WORKERS) $(H36M_SYNTH_ARGS)
	touch $@

# Rebuilt as `make dataset` is: when the release or the builder's VERSION changes.
dataset-h36m: $(H36M_DATASET_STAMP)
$(H36M_DATASET_STAMP): $(H36M_STAMP) $(H36M_DATA_DEP)
	$(PY) -m data_pipelines.human36m --manual_dir $(H36M_DATA) --data_dir $(H36M_TFDS_DIR) \
		--config $(H36M_CONFIGS) --overwrite
	touch $@

# Table 2 (experiments/h36m.py; vision only): the ConvNet and its LSTM on the pvh config, scored
# per action on S9 and S11 → $(H36M_RESULTS). `make demo-h36m`: the synthetic release with the
# config's demo sizes; `make demo-h36m H36M_DATA=<root> H36M_CONFIG=experiments/h36m.py` the
# real one at the paper's.
H36M_CONFIG   ?= experiments/h36m.py:demo
H36M_WORKDIR  ?= work/h36m_demo
H36M_RESULTS  ?= results/h36m_demo
H36M_TRAIN_STAMP := $(H36M_WORKDIR)/.predictions.sha256
.PHONY: demo-h36m
demo-h36m: $(H36M_RESULTS)/metrics.json
	@cat $(H36M_RESULTS)/evaluation.md
# Trained, stamped and evaluated as `make train` and `make eval` are.
$(H36M_TRAIN_STAMP): $(H36M_DATASET_STAMP) FORCE
	$(PY) -m tcjax.main --config=$(H36M_CONFIG) --workdir=$(H36M_WORKDIR) \
		--config.data.data_dir=$(H36M_TFDS_DIR) $(ARGS)
	$(call stamp_predictions,$(H36M_WORKDIR))
$(H36M_RESULTS)/metrics.json: $(H36M_TRAIN_STAMP) $(EVAL_CODE)
	started=$$(date +%s) && $(PY) -m tcjax.evaluate --workdir=$(H36M_WORKDIR) \
		--out=$(H36M_RESULTS) --config=$(H36M_CONFIG) --data_dir=$(H36M_TFDS_DIR) > /dev/null && \
	$(PY) -m tcjax.evaluation.results_doc stamp --workdir=$(H36M_WORKDIR) \
		--results=$(H36M_RESULTS) --evaluation_started=$$started $(RUN_WALL_ARGS)
