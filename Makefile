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
ROLL_SETS := test irregular
EVAL_SETS := train test irregular
NSHARDS ?= 2
SHARD_IDS := $(shell seq 0 $$(($(NSHARDS) - 1)))
MOVINGAI := $(sort $(wildcard tests/fixtures/*.map))
# the default disk model (models/README.md), as gnnnav rollout / evaluate take it without --checkpoint
SHIPPED := models/point-assign.pt
SHIPPED_NM := models/modulator.pt

.DEFAULT_GOAL := help
.DELETE_ON_ERROR:
.SECONDARY:

# A target depends on content stamps of the config sections its command reads, not on the config file:
# touching a config, or changing a key a command never reads, reruns nothing. `gnnnav config stamps`
# writes DATA/stamps/<config path, / as ->/<section>.sha256 (the section's resolved values, hashed) and
# rewrites a stamp only when its section changed; it runs as make starts (the end of this file), or by the
# rule below once the venv exists on a first run. The sections per command are those whose values can change
# what it writes (its artefact's provenance hash), not those it reads only to refuse a bad input: exec
# (where tasks run) and learn.threads never change an output; metrics, the merges and report read no section.
stampdir = $(DATA)/stamps/$(subst /,-,$(basename $(1)))
stamps = $(foreach s,$(2),$(call stampdir,$(1))/$(s).sha256)
MAPS_KEYS := robot maps imports
IMPORT_KEYS := robot imports
ROUTERS_KEYS := robot routers
RENDER_KEYS := render
# stages.config.SIMULATION, and nm: N_M's weights and shield when sim.modulator is learned
SIM_KEYS := robot car scenario sim orca capt gnn nm
ROLLOUT_KEYS := $(SIM_KEYS) rollout
LEARN_KEYS := $(SIM_KEYS) learn
EVAL_KEYS := $(SIM_KEYS) evaluate

help: ## Show the targets
	@grep -hE '^[a-zA-Z0-9_%/.$$()-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | awk -F'\t' '{printf "  %-28s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -c constraints.txt -e '.[dev,learn,dask,env,docs]'
	# RVO2 bindings, only to cross-check our ORCA in tests; --no-deps because its
	# metadata names packages it never imports.
	$(VENV)/bin/pip install -q --no-deps pyrvo==0.4.3
	touch $@

install: $(STAMP) ## Create .venv and install gnnnav with pinned dependencies

all: $(foreach s,$(SETS),$(DATA)/checks/$(s).json $(DATA)/render/$(s).png) \
     $(foreach s,$(ROLL_SETS),$(DATA)/metrics/$(s).json $(DATA)/render/$(s)-rollouts.png) \
     $(DATA)/report/report.md $(DATA)/car/expert.png ## Whole pipeline on CONFIG; prints where the results are
	@for s in $(EVAL_SETS); do echo "== $$s: GNN, expert and greedy baseline on the same instances ($(DATA)/eval/$$s/)"; cat $(DATA)/eval/$$s/table.txt; done
	@echo "== the default disk model ($(SHIPPED)) on the test maps, same instances as the test set above ($(DATA)/eval/shipped/)"
	@cat $(DATA)/eval/shipped/table.txt
	@echo "== end to end: the default disk model with the learned modulator $(SHIPPED_NM) instead of ORCA, same instances ($(DATA)/eval/e2e/)"
	@cat $(DATA)/eval/e2e/table.txt
	@echo "== end to end, N_M alone (--no-shield, the paper's end-to-end mode), same instances ($(DATA)/eval/e2e-alone/)"
	@cat $(DATA)/eval/e2e-alone/table.txt
	@echo "router checks:  $(DATA)/checks/*.json"
	@echo "expert metrics: $(foreach s,$(ROLL_SETS),$(DATA)/metrics/$(s).json)"
	@echo "GNN:            $(DATA)/model/ (checkpoint.pt, train_log.jsonl, loss.png)"
	@echo "evaluation:     $(foreach s,$(EVAL_SETS),$(DATA)/eval/$(s)/) $(DATA)/eval/shipped/ $(DATA)/eval/e2e/ $(DATA)/eval/e2e-alone/ (gnn.h5, expert.h5, greedy.h5, metrics.json, table.txt)"
	@echo "pictures:       $(foreach s,$(SETS),$(DATA)/render/$(s).png) $(foreach s,$(ROLL_SETS),$(DATA)/render/$(s)-rollouts.png $(DATA)/render/$(s)-rollouts.gif)"
	@echo "cars:           $(DATA)/car/expert.gif (the expert driving car-like robots, $(CAR_CONFIG)); gnnnav metrics $(DATA)/car/expert.h5"
	@echo "report:         $(DATA)/report/report.md"

paper: ## The paper-scale pipeline under data/paper (configs/paper.yaml)
	$(MAKE) all CONFIG=configs/paper.yaml DATA=$(DATA)/paper

paper-resume: ## Continue the committed paper-scale training (models/point-paper/last.pt) under data/paper, then the rest of `make paper`
	mkdir -p $(DATA)/paper/model
	test -f $(DATA)/paper/model/checkpoint.pt || { cp models/point-paper/last.pt $(DATA)/paper/model/checkpoint.pt && \
	  cp models/point-paper.pt $(DATA)/paper/model/best.pt && \
	  cp models/point-paper/train_log.jsonl $(DATA)/paper/model/train_log.jsonl; }
	$(MAKE) paper

$(DATA)/maps/movingai.h5: $(MOVINGAI) $(call stamps,$(CONFIG),$(IMPORT_KEYS)) | $(STAMP)
	$(GNNNAV) maps import $(MOVINGAI) --config $(CONFIG) --out $@

$(DATA)/maps/%.h5: $(call stamps,$(CONFIG),$(MAPS_KEYS)) | $(STAMP) ## Maps of the set % from maps.sets in CONFIG
	$(GNNNAV) maps generate --config $(CONFIG) --set $* --out $@

$(DATA)/routers/%.h5: $(DATA)/maps/%.h5 $(call stamps,$(CONFIG),$(ROUTERS_KEYS)) ## Router graphs (Algorithm 1) for maps set %
	$(GNNNAV) routers build --config $(CONFIG) --maps $< --out $@

$(DATA)/checks/%.json: $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 $(call stamps,$(CONFIG),$(ROUTERS_KEYS)) ## Independent coverage / edge / connectivity check
	$(GNNNAV) routers check --config $(CONFIG) --maps $< --routers $(word 2,$^) --out $@

$(DATA)/render/%.png: $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 $(call stamps,$(CONFIG),$(RENDER_KEYS)) ## Picture of maps and router graphs
	$(GNNNAV) render --config $(CONFIG) --maps $< --routers $(word 2,$^) --out $@

# Expert rollouts run as NSHARDS independent shards (make -j runs them in parallel), then merge.
define SHARD_RULE
$(DATA)/rollouts/%.part$(1).h5: $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 $(call stamps,$(CONFIG),$(ROLLOUT_KEYS))
	$(GNNNAV) expert rollout --config $(CONFIG) --maps $$< --routers $$(word 2,$$^) --shard $(1)/$(NSHARDS) --out $$@
endef
$(foreach i,$(SHARD_IDS),$(eval $(call SHARD_RULE,$(i))))

$(DATA)/rollouts/%.h5: $(foreach i,$(SHARD_IDS),$(DATA)/rollouts/%.part$(i).h5) ## Expert rollouts (Graph-CAPT + ORCA) on maps set %, merged from shards
	$(GNNNAV) rollouts merge $^ --out $@

$(DATA)/model/checkpoint.pt: $(DATA)/maps/train.h5 $(DATA)/routers/train.h5 $(call stamps,$(CONFIG),$(LEARN_KEYS)) ## Train the GNN (pre-training + DAgger); resumes
	$(GNNNAV) dagger --config $(CONFIG) --maps $< --routers $(word 2,$^) --out $(@D)

$(DATA)/rollouts/%-gnn.h5: $(DATA)/model/checkpoint.pt $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 $(call stamps,$(CONFIG),$(ROLLOUT_KEYS)) ## GNN rollouts on maps set %, same instances as the expert's
	$(GNNNAV) rollout --config $(CONFIG) --policy gnn --checkpoint $< --maps $(word 2,$^) --routers $(word 3,$^) --out $@

$(DATA)/eval/%/metrics.json: $(DATA)/model/checkpoint.pt $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 $(call stamps,$(CONFIG),$(EVAL_KEYS)) ## GNN vs expert vs greedy on maps set % (SR / RR / TO)
	$(GNNNAV) evaluate --config $(CONFIG) --checkpoint $< --maps $(word 2,$^) --routers $(word 3,$^) --out $(@D)

$(DATA)/eval/sweep/sweep.json: $(DATA)/model/checkpoint.pt $(DATA)/maps/test.h5 $(DATA)/routers/test.h5 $(call stamps,$(CONFIG),$(EVAL_KEYS)) ## Test set at every d_l of evaluate.comm_ranges (Fig. 6)
	$(GNNNAV) evaluate --config $(CONFIG) --checkpoint $< --maps $(word 2,$^) --routers $(word 3,$^) --sweep --out $(@D)

$(DATA)/eval/shipped/metrics.json: $(SHIPPED) $(DATA)/maps/test.h5 $(DATA)/routers/test.h5 $(call stamps,$(CONFIG),$(EVAL_KEYS)) ## The default disk model (SHIPPED) on the test maps
	$(GNNNAV) evaluate --config $(CONFIG) --checkpoint $< --maps $(word 2,$^) --routers $(word 3,$^) --out $(@D)

$(DATA)/eval/e2e/metrics.json: $(SHIPPED) $(SHIPPED_NM) $(DATA)/maps/test.h5 $(DATA)/routers/test.h5 $(call stamps,$(CONFIG),$(EVAL_KEYS)) ## End to end: the default disk model with the shipped N_M instead of ORCA
	$(GNNNAV) evaluate --config $(CONFIG) --checkpoint $< --modulator-checkpoint $(word 2,$^) --maps $(word 3,$^) --routers $(word 4,$^) \
	  --out $(@D)

$(DATA)/eval/e2e-alone/metrics.json: $(SHIPPED) $(SHIPPED_NM) $(DATA)/maps/test.h5 $(DATA)/routers/test.h5 $(call stamps,$(CONFIG),$(EVAL_KEYS)) ## The same, N_M alone (no shield: the paper's end-to-end mode)
	$(GNNNAV) evaluate --config $(CONFIG) --checkpoint $< --modulator-checkpoint $(word 2,$^) --no-shield --maps $(word 3,$^) \
	  --routers $(word 4,$^) --out $(@D)

$(DATA)/report/report.md: $(foreach s,$(EVAL_SETS),$(DATA)/eval/$(s)/metrics.json) $(DATA)/eval/sweep/sweep.json $(DATA)/eval/shipped/metrics.json \
                          $(DATA)/eval/e2e/metrics.json $(DATA)/eval/e2e-alone/metrics.json ## Markdown report: Tables II-V beside the paper's, d_l sweep, the shipped model, plots, GIFs
	$(GNNNAV) report --config $(CONFIG) --eval seen=$(DATA)/eval/train --eval unseen=$(DATA)/eval/test --eval irregular=$(DATA)/eval/irregular \
	  --eval shipped-unseen=$(DATA)/eval/shipped --eval end-to-end=$(DATA)/eval/e2e --eval end-to-end-alone=$(DATA)/eval/e2e-alone --eval partial-analytic=$(DATA)/eval/shipped \
	  --sweep $(DATA)/eval/sweep --out $(@D)

$(DATA)/metrics/%.json: $(DATA)/rollouts/%.h5 ## SR / RR / path length / collisions of rollouts %
	$(GNNNAV) metrics $< --out $@

$(DATA)/render/%-rollouts.png: $(DATA)/maps/%.h5 $(DATA)/routers/%.h5 $(DATA)/rollouts/%.h5 $(call stamps,$(CONFIG),$(RENDER_KEYS)) ## Trajectories (PNG) and one animated GIF
	$(GNNNAV) render --config $(CONFIG) --maps $< --routers $(word 2,$^) --rollouts $(word 3,$^) --out $@ --gif $(@:.png=.gif)

# A few episodes with car-like robots (kinematic bicycles, the car modulator) on the test maps, so a newcomer sees cars move.
CAR_CONFIG ?= configs/car.yaml

$(DATA)/car/routers.h5: $(DATA)/maps/test.h5 $(call stamps,$(CAR_CONFIG),$(ROUTERS_KEYS)) ## Router graphs of the test maps at a car's clearance
	$(GNNNAV) routers build --config $(CAR_CONFIG) --maps $< --out $@

$(DATA)/car/expert.h5: $(DATA)/maps/test.h5 $(DATA)/car/routers.h5 $(call stamps,$(CAR_CONFIG),$(ROLLOUT_KEYS)) ## Four expert episodes with five cars each
	$(GNNNAV) expert rollout --config $(CAR_CONFIG) --maps $< --routers $(word 2,$^) --robots 5 --episodes 4 --horizon 600 --out $@

$(DATA)/car/expert.png: $(DATA)/maps/test.h5 $(DATA)/car/routers.h5 $(DATA)/car/expert.h5 $(call stamps,$(CAR_CONFIG),$(RENDER_KEYS)) ## The car episodes drawn, and one animated
	$(GNNNAV) render --config $(CAR_CONFIG) --maps $< --routers $(word 2,$^) --rollouts $(word 3,$^) --out $@ --gif $(@:.png=.gif)

# Fig. 7 at the paper's scale: the GNN trained on cars (CAR_CONFIG's train maps, 5 cars), evaluated with cars on the
# test maps, the shipped disk model beside it on the same maps (routers at the disk's clearance). Resumes.
CAR_DATA ?= $(DATA)/car-paper
CAR_CHECKPOINT ?= $(CAR_DATA)/model/best.pt
DISK_CONFIG ?= configs/paper.yaml

car-paper: $(CAR_DATA)/report/report.md ## Fig. 7: train the car GNN (CAR_CONFIG; or evaluate CAR_CHECKPOINT), evaluate cars and disks on the test maps, report under CAR_DATA

$(CAR_DATA)/maps/%.h5: $(call stamps,$(CAR_CONFIG),$(MAPS_KEYS)) | $(STAMP)
	$(GNNNAV) maps generate --config $(CAR_CONFIG) --set $* --out $@

$(CAR_DATA)/routers/%.h5: $(CAR_DATA)/maps/%.h5 $(call stamps,$(CAR_CONFIG),$(ROUTERS_KEYS))
	$(GNNNAV) routers build --config $(CAR_CONFIG) --maps $< --out $@

$(CAR_DATA)/disk-routers/%.h5: $(CAR_DATA)/maps/%.h5 $(call stamps,$(DISK_CONFIG),$(ROUTERS_KEYS))
	$(GNNNAV) routers build --config $(DISK_CONFIG) --maps $< --out $@

$(CAR_DATA)/model/best.pt: $(CAR_DATA)/maps/train.h5 $(CAR_DATA)/routers/train.h5 $(call stamps,$(CAR_CONFIG),$(LEARN_KEYS))
	$(GNNNAV) dagger --config $(CAR_CONFIG) --maps $< --routers $(word 2,$^) --out $(@D)

$(CAR_DATA)/eval/cars/metrics.json: $(CAR_CHECKPOINT) $(CAR_DATA)/maps/test.h5 $(CAR_DATA)/routers/test.h5 $(call stamps,$(CAR_CONFIG),$(EVAL_KEYS))
	$(GNNNAV) evaluate --config $(CAR_CONFIG) --checkpoint $< --maps $(word 2,$^) --routers $(word 3,$^) --out $(@D)

$(CAR_DATA)/eval/disks/metrics.json: $(SHIPPED) $(CAR_DATA)/maps/test.h5 $(CAR_DATA)/disk-routers/test.h5 $(call stamps,$(DISK_CONFIG),$(EVAL_KEYS))
	$(GNNNAV) evaluate --config $(DISK_CONFIG) --checkpoint $< --maps $(word 2,$^) --routers $(word 3,$^) --horizon 600 --out $(@D)

$(CAR_DATA)/report/report.md: $(CAR_DATA)/eval/cars/metrics.json $(CAR_DATA)/eval/disks/metrics.json
	$(GNNNAV) report --config $(CAR_CONFIG) --eval cars=$(CAR_DATA)/eval/cars --eval disks=$(CAR_DATA)/eval/disks --title "Car-like robots (Fig. 7)" \
	  --out $(@D)

# The generalization benchmark: every set of GEN_CONFIG's maps.sets is a family none of whose instances the checkpoint saw.
GEN_CONFIG ?= configs/generalize.yaml
GEN_DATA ?= $(DATA)/generalize
GEN_CHECKPOINT ?= models/point-assign.pt

generalize: | $(STAMP) ## GEN_CHECKPOINT (default: models/point-assign.pt) vs the expert, same instances, on the families of GEN_CONFIG
	$(MAKE) $(GEN_DATA)/report/report.md FAMILIES="$$($(GNNNAV) maps sets --names --config $(GEN_CONFIG))"
	@cat $(GEN_DATA)/report/report.md | sed -n '/^## Generalization/,/^!\[/p'
	@echo "report: $(GEN_DATA)/report/report.md"

$(GEN_DATA)/maps/%.h5: $(call stamps,$(GEN_CONFIG),$(MAPS_KEYS)) | $(STAMP)
	$(GNNNAV) maps generate --config $(GEN_CONFIG) --set $* --out $@

$(GEN_DATA)/routers/%.h5: $(GEN_DATA)/maps/%.h5 $(call stamps,$(GEN_CONFIG),$(ROUTERS_KEYS))
	$(GNNNAV) routers build --config $(GEN_CONFIG) --maps $< --out $@

$(GEN_DATA)/eval/%/metrics.json: $(GEN_CHECKPOINT) $(GEN_DATA)/maps/%.h5 $(GEN_DATA)/routers/%.h5 $(call stamps,$(GEN_CONFIG),$(EVAL_KEYS))
	$(GNNNAV) evaluate --config $(GEN_CONFIG) --checkpoint $< --maps $(word 2,$^) --routers $(word 3,$^) --out $(@D)

$(GEN_DATA)/report/report.md: $(foreach f,$(FAMILIES),$(GEN_DATA)/eval/$(f)/metrics.json)
	$(GNNNAV) report --config $(GEN_CONFIG) --generalization --title "gnnnav generalization benchmark" \
	  $(foreach f,$(FAMILIES),--eval $(f)=$(GEN_DATA)/eval/$(f)) --out $(@D)

# Fine-tuning for the generalization benchmark: FT_FROM's weights, trained on the merged sets of FT_CONFIG.
FT_CONFIG ?= recipes/finetune.yaml
FT_DATA ?= $(DATA)/finetune
FT_FROM ?= models/point-paper.pt

finetune: $(FT_DATA)/model/checkpoint.pt ## Fine-tune FT_FROM on FT_CONFIG's mix of sizes and kinds (resumes); then `make generalize GEN_CHECKPOINT=$(FT_DATA)/model/checkpoint.pt`
	@echo "model: $(FT_DATA)/model/ (checkpoint.pt: the last round, best.pt: the best in-loop validation)"

$(FT_DATA)/maps/%.h5: $(call stamps,$(FT_CONFIG),$(MAPS_KEYS)) | $(STAMP)
	$(GNNNAV) maps generate --config $(FT_CONFIG) --set $* --out $@

$(FT_DATA)/mix.h5: $(call stamps,$(FT_CONFIG),maps) | $(STAMP)
	files="$$(for s in $$($(GNNNAV) maps sets --names --config $(FT_CONFIG)); do echo $(FT_DATA)/maps/$$s.h5; done)"; \
	  $(MAKE) $$files && $(GNNNAV) maps merge $$files --out $@

$(FT_DATA)/routers.h5: $(FT_DATA)/mix.h5 $(call stamps,$(FT_CONFIG),$(ROUTERS_KEYS))
	$(GNNNAV) routers build --config $(FT_CONFIG) --maps $< --out $@

$(FT_DATA)/model/checkpoint.pt: $(FT_DATA)/mix.h5 $(FT_DATA)/routers.h5 $(call stamps,$(FT_CONFIG),$(LEARN_KEYS)) | $(FT_FROM)
	test -f $@ || $(GNNNAV) dagger --config $(FT_CONFIG) --maps $< --routers $(word 2,$^) --from $(FT_FROM) --out $(@D)
	$(GNNNAV) dagger --config $(FT_CONFIG) --maps $< --routers $(word 2,$^) --out $(@D)

test: $(STAMP) ## Run the whole test suite, slow tests included (what CI runs)
	$(PY) -m pytest -q -m "slow or not slow"

test-fast: $(STAMP) ## Tests without the slow marker
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP) ## pyflakes on the code, examples, tests and benchmarks (unused names, undefined names)
	$(PY) -m pyflakes stages gnnnav_cli gnnnav examples tests benchmarks

bench: $(STAMP) ## Speed benchmarks (not tests): routers s/map; expert/ORCA vs RVO2; GNN training and inference; Dask 2 vs 1 worker; the model zoo; point-crowd.pt's round at 100-1000 robots
	$(PY) benchmarks/bench_routers.py
	$(PY) benchmarks/bench_expert.py
	$(PY) benchmarks/bench_learn.py
	$(PY) benchmarks/bench_exec.py
	$(PY) benchmarks/bench_models.py
	$(PY) benchmarks/bench_models.py --crowd models/point-crowd.pt

MOVINGAI_DIR ?= ../shared/maps/movingai
movingai: $(DATA)/movingai/report.md ## Benchmark on MovingAI maps (MOVINGAI_DIR): windows at 5, 15, 50 robots, whole maps and one-lane mazes and rooms at 5, 15; expert / default GNN / greedy

$(DATA)/movingai/report.md: benchmarks/bench_movingai.py $(SHIPPED) $(wildcard $(MOVINGAI_DIR)/*.map) | $(STAMP)
	$(PY) benchmarks/bench_movingai.py --maps-dir $(MOVINGAI_DIR) --checkpoint $(SHIPPED) --whole-maps 5,15 --lanes 10 --out $(@D)

SCALE_CHECKPOINT ?= $(SHIPPED)
scale: $(DATA)/scale/scale.json ## Scale scenarios (configs/scale.yaml): expert / SCALE_CHECKPOINT (default: the disk default) / greedy at 100, 300, 1000 robots; cost per step against N

$(DATA)/scale/scale.json: configs/scale.yaml $(SCALE_CHECKPOINT) | $(STAMP)
	$(PY) benchmarks/bench_scale.py --checkpoint $(SCALE_CHECKPOINT) --out $(@D)

docs: $(STAMP) ## Build the documentation (mkdocs.yml, docs/) into site/, failing on any warning or broken link
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site

clean: ## Remove pipeline artefacts under DATA (keeps .venv)
	rm -rf $(DATA)/maps $(DATA)/routers $(DATA)/checks $(DATA)/render $(DATA)/rollouts $(DATA)/metrics $(DATA)/model $(DATA)/eval $(DATA)/report

.PHONY: help install all paper paper-resume car-paper generalize finetune test test-fast lint bench scale movingai docs clean

# The stamps of every config this Makefile uses. As make starts (so also under `make -n`), once the venv
# exists: a stamp then moves before make compares any mtime. On a first run the venv does not exist yet:
# the pattern rule makes a config's stamps after $(STAMP) (a pattern rule with several targets is one
# recipe run that makes them all). Goals that run no pipeline command skip the Python start-up.
STAMPED := $(sort $(CONFIG) $(CAR_CONFIG) $(DISK_CONFIG) $(GEN_CONFIG) $(FT_CONFIG))
$(foreach c,$(STAMPED),$(eval STAMPS_OF_$(notdir $(call stampdir,$(c))) := $(c)))

$(foreach k,$(sort $(MAPS_KEYS) $(IMPORT_KEYS) $(ROUTERS_KEYS) $(RENDER_KEYS) $(ROLLOUT_KEYS) $(LEARN_KEYS) $(EVAL_KEYS)),$(DATA)/stamps/%/$(k).sha256): | $(STAMP)
	$(GNNNAV) config stamps --config $(STAMPS_OF_$*) --out $(@D)

ifneq ($(wildcard $(STAMP)),)
ifneq ($(filter-out help install test test-fast lint bench clean,$(or $(MAKECMDGOALS),$(.DEFAULT_GOAL))),)
STAMPED_OK := $(shell $(GNNNAV) config stamps $(foreach c,$(STAMPED),--config $(c) --out $(call stampdir,$(c))) >&2 && echo ok)
$(if $(STAMPED_OK),,$(error could not stamp the configs $(STAMPED) (the message above)))
endif
endif
