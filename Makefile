# GemNav toolkit. The two set-up commands of the README:
#   make manifests   frame stores + every manifest recipe (synthetic corpus unless SCAND/TOKENWALKER set)
#   make test        ruff + the test suite
#
# Real recordings:  make manifests SCAND=/data/scand TOKENWALKER=/data/tokenwalker
# (folders of bags / recordings; each may be given alone, the other corpus stays synthetic).

SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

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

.PHONY: all install manifests frames test lint typecheck bench chain clean
all: manifests

# One virtual environment for everything; torch is the CPU wheel (an unpinned torch pulls CUDA).
$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[model,dev]'
	touch $@
install: $(STAMP)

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
	bash scripts/chain.sh $(MODEL) $(H) $(STEPS) $(SCAND_FRAMES) $(MANIFESTS) $(RUNS)

clean:
	rm -rf $(SYNTH) $(MANIFESTS)/*.parquet
