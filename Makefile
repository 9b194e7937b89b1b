# gnnnav pipeline. Real file targets: `make -j2 all` parallelizes and resumes.
# Override CONFIG and DATA to run another scale: `make all CONFIG=configs/paper.yaml DATA=data/paper`.
CONFIG ?= configs/default.yaml
DATA ?= data
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
GNNNAV := $(VENV)/bin/gnnnav
STAMP := $(VENV)/.installed
SETS := train test irregular movingai
MOVINGAI := $(sort $(wildcard tests/fixtures/*.map))

.DEFAULT_GOAL := help
.DELETE_ON_ERROR:
.SECONDARY:

help: ## Show the targets
	@grep -hE '^[a-zA-Z0-9_%/.$$()-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | awk -F'\t' '{printf "  %-28s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -c constraints.txt -e '.[dev,learn]'
	touch $@

install: $(STAMP) ## Create .venv and install gnnnav with pinned dependencies

all: $(foreach s,$(SETS),$(DATA)/checks/$(s).json $(DATA)/render/$(s).png) ## Whole pipeline on CONFIG; prints where the results are
	@echo "router checks: $(DATA)/checks/*.json"
	@echo "pictures:      $(foreach s,$(SETS),$(DATA)/render/$(s).png)"

paper: ## The paper-scale pipeline under data/paper (configs/paper.yaml)
	$(MAKE) all CONFIG=configs/paper.yaml DATA=$(DATA)/paper

$(DATA)/maps/movingai.h5: $(MOVINGAI) $(CONFIG) | $(STAMP)
	$(GNNNAV) maps import $(MOVINGAI) --config $(CONFIG) --out $@

$(DATA)/maps/%.h5: $(CONFIG) | $(STAMP) ## Maps of the set % from maps.sets in CONFIG
	$(GNNNAV) maps generate --config $(CONFIG) --set $* --out $@

$(DATA)/routers/%.h5: $(DATA)/maps/%.h5 ## Router graphs (Algorithm 1) for maps set %
	$(GNNNAV) routers build --config $(CONFIG) --maps $< --out $@

$(DATA)/checks/%.json: $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 ## Independent coverage / edge / connectivity check
	$(GNNNAV) routers check --config $(CONFIG) --maps $< --routers $(word 2,$^) --out $@

$(DATA)/render/%.png: $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 ## Picture of maps and router graphs
	$(GNNNAV) render --config $(CONFIG) --maps $< --routers $(word 2,$^) --out $@

test: $(STAMP) ## Run the whole test suite, slow tests included (what CI runs)
	$(PY) -m pytest -q -m "slow or not slow"

test-fast: $(STAMP) ## Tests without the slow marker
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP) ## Speed benchmarks (not tests): seconds per map for routers build
	$(PY) benchmarks/bench_routers.py

clean: ## Remove pipeline artefacts under DATA (keeps .venv)
	rm -rf $(DATA)/maps $(DATA)/routers $(DATA)/checks $(DATA)/render

.PHONY: help install all paper test test-fast bench clean
