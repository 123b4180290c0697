# GemNav toolkit. The two set-up commands of the README:
#   make manifests   frame stores + every manifest recipe (synthetic corpus unless SCAND/TOKENWALKER set)
#   make test        ruff + the test suite
#
# Real recordings:  make manifests SCAND=/data/scand TOKENWALKER=/data/tokenwalker
# (folders of bags / recordings; each may be given alone, the other corpus stays synthetic).
# Every target runs the tools from $(VENV)/bin, so no activated venv is needed.
# A GPU:  make install CUDA=1  (torch==2.13.0 from the PyTorch CUDA index, CUDA_TAG=cu128), or
# TORCH_INDEX=<pip index URL> for any other torch build.

SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CUDA ?=
CUDA_TAG ?= cu128
TORCH_INDEX ?= $(if $(CUDA),https://download.pytorch.org/whl/$(CUDA_TAG))

SCAND ?=
TOKENWALKER ?=
DATA ?= data
SYNTH := $(DATA)/synth
# Synthetic and real corpora live in different frame stores so one never shadows the other.
SCAND_FRAMES := $(if $(SCAND),$(DATA)/frames,$(SYNTH)/frames)
TW_FRAMES := $(if $(TOKENWALKER),$(DATA)/frames,$(SYNTH)/frames)
MANIFESTS ?= manifests
WORKERS ?= 2
# The embedded default: 16 SCAND-like bags (12 Spot, 4 Jackal) so that a 10% validation split
# holds two bags (cross-trajectory negatives need another bag of the same split), and five
# TokenWalker-like sessions, as many as the real corpus has.
SYNTH_SPOT_BAGS ?= 12
SYNTH_JACKAL_BAGS ?= 4
SYNTH_TW_BAGS ?= 5
SYNTH_SECONDS ?= 45

SCAND_RECIPES := $(wildcard recipes/manifests/scand_*.toml)
TW_RECIPES := $(wildcard recipes/manifests/tokenwalker_*.toml)
SCAND_OUT := $(patsubst recipes/manifests/%.toml,$(MANIFESTS)/%.parquet,$(SCAND_RECIPES))
TW_OUT := $(patsubst recipes/manifests/%.toml,$(MANIFESTS)/%.parquet,$(TW_RECIPES))

.PHONY: all install manifests frames test lint typecheck bench chain tables clean closed-loop
all: manifests

# One virtual environment for everything; torch is the CPU wheel (an unpinned torch pulls CUDA)
# unless TORCH_INDEX (or CUDA=1) names where a GPU build comes from.
$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX) --extra-index-url https://pypi.org/simple)
	$(PY) -m pip install -q -e '.[model,dev]'
	touch $@
install: $(STAMP)
ifneq ($(CUDA),)
	@$(PY) -c "import sys, torch; sys.exit(0 if torch.version.cuda else 1)" || { \
	    $(PY) -m pip uninstall -q -y torch && \
	    $(PY) -m pip install -q torch==2.13.0 --index-url $(TORCH_INDEX) --extra-index-url https://pypi.org/simple; }
endif
	@$(PY) -c "import torch; print('torch', torch.__version__, '| CUDA build:', torch.version.cuda, '| GPU visible:', torch.cuda.is_available())"

# --- frame stores ----------------------------------------------------------------------------
$(SYNTH)/bags/scand/.done: | $(STAMP)
	$(BIN)/gemnav-data synth --out $(SYNTH)/bags/scand --profile scand-spot --bags $(SYNTH_SPOT_BAGS) --duration-s $(SYNTH_SECONDS) --seed 1 --overwrite
	$(BIN)/gemnav-data synth --out $(SYNTH)/bags/scand --profile scand-jackal --bags $(SYNTH_JACKAL_BAGS) --duration-s $(SYNTH_SECONDS) --seed 2 --overwrite
	touch $@
$(SYNTH)/bags/tokenwalker/.done: | $(STAMP)
	$(BIN)/gemnav-data synth --out $(SYNTH)/bags/tokenwalker --profile tokenwalker --bags $(SYNTH_TW_BAGS) --duration-s 120 --seed 3 --overwrite
	touch $@

ifeq ($(SCAND),)
$(SCAND_FRAMES)/scand/index.parquet: $(SYNTH)/bags/scand/.done
	$(BIN)/gemnav-data extract $(SYNTH)/bags/scand --corpus scand --out $(SCAND_FRAMES) --workers $(WORKERS)
else
$(SCAND_FRAMES)/scand/index.parquet: | $(STAMP)
	$(BIN)/gemnav-data extract $(SCAND) --corpus scand --out $(SCAND_FRAMES) --workers $(WORKERS) || test $$? -eq 1
endif
ifeq ($(TOKENWALKER),)
$(TW_FRAMES)/tokenwalker/index.parquet: $(SYNTH)/bags/tokenwalker/.done
	$(BIN)/gemnav-data extract $(SYNTH)/bags/tokenwalker --corpus tokenwalker --out $(TW_FRAMES) --workers $(WORKERS)
else
$(TW_FRAMES)/tokenwalker/index.parquet: | $(STAMP)
	$(BIN)/gemnav-data extract $(TOKENWALKER) --corpus tokenwalker --out $(TW_FRAMES) --workers $(WORKERS) || test $$? -eq 1
endif
frames: $(SCAND_FRAMES)/scand/index.parquet $(TW_FRAMES)/tokenwalker/index.parquet

# --- manifests: one per recipe; rebuilt when the recipe or the frame store changes ------------
# Every SCAND manifest names one stratified val list of routes (each robot in val and in train), written
# once beside the frame store and then pinned (never rewritten; delete it to draw again, or
# pass SCAND_VAL=your_list.txt).
SCAND_VAL ?= $(SCAND_FRAMES)/scand_val_groups.txt
$(SCAND_VAL): | $(SCAND_FRAMES)/scand/index.parquet
	$(BIN)/gemnav-data split --frames $(SCAND_FRAMES)/scand --split-by route --val-frac 0.1 --out $@
$(MANIFESTS)/scand_%.parquet: recipes/manifests/scand_%.toml $(SCAND_FRAMES)/scand/index.parquet | $(SCAND_VAL)
	@mkdir -p $(MANIFESTS)
	$(BIN)/gemnav-data build --recipe $< --frames $(SCAND_FRAMES)/scand --val-groups $(SCAND_VAL) --out $@ --overwrite --quiet
# TokenWalker is val-only except in the _train recipe, whose split comes from the same kind of
# pinned list.
TW_VAL ?= $(TW_FRAMES)/tokenwalker_val_groups.txt
$(TW_VAL): | $(TW_FRAMES)/tokenwalker/index.parquet
	$(BIN)/gemnav-data split --frames $(TW_FRAMES)/tokenwalker --val-frac 0.1 --out $@
$(MANIFESTS)/tokenwalker_%.parquet: recipes/manifests/tokenwalker_%.toml $(TW_FRAMES)/tokenwalker/index.parquet | $(TW_VAL)
	@mkdir -p $(MANIFESTS)
	$(BIN)/gemnav-data build --recipe $< --frames $(TW_FRAMES)/tokenwalker --val-groups $(TW_VAL) --out $@ --overwrite --quiet
manifests: $(SCAND_OUT) $(TW_OUT)
	@echo "manifests in $(MANIFESTS)/ (frame stores: $(SCAND_FRAMES)/scand, $(TW_FRAMES)/tokenwalker)"
	@$(BIN)/gemnav-data inspect $(MANIFESTS)/scand_d_h0_m111.parquet

# --- checks ----------------------------------------------------------------------------------
lint: | $(STAMP)
	$(BIN)/ruff check .
typecheck: | $(STAMP)
	$(BIN)/mypy
test: lint typecheck | $(STAMP)
	$(BIN)/pytest -q

# --- training chain on the embedded default (tiny model, synthetic corpus) -------------------
MODEL ?= $(DATA)/tiny-gemma4
H ?= 0
STEPS ?= 4
RUNS ?= runs
chain: manifests
	test -d $(MODEL) || $(BIN)/gemnav-model make-tiny $(MODEL)
	TRAIN="$${TRAIN:-$(BIN)/gemnav-train}" bash scripts/chain.sh $(MODEL) $(H) $(STEPS) $(SCAND_FRAMES) $(MANIFESTS) $(RUNS)

# --- every README command marked runnable, in a scratch copy, on the embedded default ------
.PHONY: readme-check
readme-check: manifests
	GEMNAV_README=1 $(BIN)/pytest -q -s tests/test_readme.py

# --- latency benchmark on the tiny model (BENCH_ARGS="--model DIR --adapter RUN" for a real one)
BENCH_ARGS ?= --tiny --runs 10 --warmup 2
bench: | $(STAMP)
	$(BIN)/gemnav-bench latency $(BENCH_ARGS)

# --- the paper's tables: the chain at each history depth, then gemnav-eval matrix -------------
# On the embedded default: the tiny model, STEPS steps per phase, TABLE_LIMIT rows per cell.
TABLE_H ?= 0 2 4
TABLE_LIMIT ?= 6
TABLES ?= $(RUNS)/tables
tables: manifests
	test -d $(MODEL) || $(BIN)/gemnav-model make-tiny $(MODEL)
	for h in $(TABLE_H); do TRAIN=$(abspath $(BIN))/gemnav-train bash scripts/chain.sh $(MODEL) $$h $(STEPS) $(SCAND_FRAMES) $(MANIFESTS) $(RUNS) || exit 1; done
	$(BIN)/gemnav-eval matrix --runs $(foreach h,$(TABLE_H),$(RUNS)/chain_h$(h)_stretch/C2) \
		--manifest-dir $(MANIFESTS) --frames $(SCAND_FRAMES) --frames-ood $(TW_FRAMES) \
		--windows $(shell echo $(TABLE_H) | tr ' ' ,) $(if $(TABLE_LIMIT),--limit $(TABLE_LIMIT)) \
		--out $(TABLES) --overwrite

# --- closed-loop evaluation: offline ADE beside closed-loop outcomes (gemnav-sim) -------------
# Trains (or takes: CL_H0=RUN CL_H2=RUN) an h=0 and an h=2 tiny adapter on the embedded default,
# evaluates both offline (gemnav-eval, continuous decode, the first CL_EVAL_LIMIT rows of the
# eval subset), drives both through one seeded episode file (h=2 also with an unmatched h=0
# window) beside the oracle / straight / random baselines, and writes one table.
CL_DIR ?= $(RUNS)/closed-loop
CL_SEED ?= 0
CL_EPISODES ?= 6
CL_STEPS ?= 200
CL_LR ?= 3e-3
CL_TIME_LIMIT ?= 20
CL_EVAL_LIMIT ?= 45
CL_H0 ?= $(CL_DIR)/h0
CL_H2 ?= $(CL_DIR)/h2
CL_SIM = $(BIN)/gemnav-sim run --episodes $(CL_DIR)/episodes.parquet --seed $(CL_SEED) --time-limit-s $(CL_TIME_LIMIT) --overwrite
CL_EVAL = $(BIN)/gemnav-eval --frames $(SCAND_FRAMES)/scand --decode continuous --limit $(CL_EVAL_LIMIT) --overwrite --quiet

$(CL_DIR)/h%/gemnav.json: | manifests
	test -d $(MODEL) || $(BIN)/gemnav-model make-tiny $(MODEL)
	$(BIN)/gemnav-train --model $(MODEL) --manifest scand_d_h$*_m111.parquet --manifest-dir $(MANIFESTS) --frames $(SCAND_FRAMES) --history $* --steps $(CL_STEPS) --lr $(CL_LR) --warmup-steps 20 --save-every 0 --log-every 50 --num-workers 0 --out $(CL_DIR)/h$* --overwrite
$(CL_DIR)/episodes.parquet: | $(STAMP)
	$(BIN)/gemnav-sim episodes --seed $(CL_SEED) --n $(CL_EPISODES) --out $@ --overwrite
closed-loop: $(CL_H0)/gemnav.json $(CL_H2)/gemnav.json $(CL_DIR)/episodes.parquet
	$(CL_EVAL) --adapter $(CL_H0) --manifest $(MANIFESTS)/scand_d_h0_m111.parquet --out $(CL_DIR)/eval_h0
	$(CL_EVAL) --adapter $(CL_H2) --manifest $(MANIFESTS)/scand_d_h2_m111.parquet --out $(CL_DIR)/eval_h2
	$(CL_EVAL) --adapter $(CL_H2) --manifest $(MANIFESTS)/scand_d_h2_m111.parquet --history 0 --out $(CL_DIR)/eval_h2_w0
	for p in oracle straight random; do $(CL_SIM) --policy $$p --out $(CL_DIR)/sim_$$p --plot || exit 1; done
	$(CL_SIM) --policy adapter --adapter $(CL_H0) --label h0 --out $(CL_DIR)/sim_h0 --plot
	$(CL_SIM) --policy adapter --adapter $(CL_H2) --label h2 --out $(CL_DIR)/sim_h2 --plot
	$(CL_SIM) --policy adapter --adapter $(CL_H2) --history 0 --label "h2, window 0" --out $(CL_DIR)/sim_h2_w0 --plot
	$(BIN)/gemnav-sim compare --out $(CL_DIR)/closed_loop.md oracle=$(CL_DIR)/sim_oracle straight=$(CL_DIR)/sim_straight random=$(CL_DIR)/sim_random h0=$(CL_DIR)/sim_h0,$(CL_DIR)/eval_h0 h2=$(CL_DIR)/sim_h2,$(CL_DIR)/eval_h2 "h2 window 0=$(CL_DIR)/sim_h2_w0,$(CL_DIR)/eval_h2_w0"

clean:
	rm -rf $(SYNTH) $(MANIFESTS)/*.parquet
