# EgoZero. Every target creates .venv first when it is missing.
PY      := .venv/bin/python
EGO     := .venv/bin/egozero$(if $(V), -v,)
TASK    ?= bread
EPISODES ?=
WORKERS ?=
SCHEDULER ?= local
RECORDINGS ?=
ARGS    ?=
TRAIN_ARGS ?=
export MUJOCO_GL ?= egl

QUICK   ?=
# V=1: third-party logs too (egozero -v)
# QUICK=1: a first look (20 demonstrations, 600 training steps, 5 evaluation episodes); its policy is weaker
ifeq ($(QUICK),1)
EPISODES := 20
TRAIN_ARGS += --set train.steps=600
EVAL_EPISODES ?= 5
endif
EVAL_EPISODES ?=
EP_ARG  := $(if $(EPISODES),--episodes $(EPISODES),)
EV_ARG  := $(if $(EVAL_EPISODES),--episodes $(EVAL_EPISODES),)
WK_ARG  := $(if $(WORKERS),--workers $(WORKERS),)
REC_ARG := $(if $(RECORDINGS),--recordings $(RECORDINGS),)

comma := ,
.PHONY: setup lock test record dataset stage train eval table bench clean lerobot

.venv/.installed: pyproject.toml constraints.txt
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e .
	# Meta's Aria readers: --no-deps (their full dependencies pull in jupyter and rerun, +1.1 GB)
	$(PY) -m pip install -q --no-deps projectaria-tools==2.3.0
	touch $@

setup: .venv/.installed

# Re-pin every package: a fresh venv resolves pyproject.toml (torch is pinned there), then is frozen into
# constraints.txt. Review the diff like code: keys include no library versions, manifests record them.
lock:
	rm -rf .venv-lock && python3 -m venv .venv-lock
	.venv-lock/bin/python -m pip install -q --upgrade pip
	.venv-lock/bin/python -m pip install -q -e .
	.venv-lock/bin/python -m pip install -q --no-deps projectaria-tools==2.3.0
	{ echo "# Every installed package, pinned exactly (make lock writes this file; review its diff like code)."; \
	  echo "# torch: the CPU wheel (facts.md section 4); pip's ==2.13.0 matches its +cpu build."; \
	  .venv-lock/bin/python -m pip freeze --exclude-editable | sed 's/+cpu$$//'; } > constraints.txt.new
	mv constraints.txt.new constraints.txt
	rm -rf .venv-lock

# LeRobot, for the test that loads `egozero export --format lerobot` with LeRobot's own loader: pinned, --no-deps,
# in its own folder (it declares torch<2.11); not a dependency of the project
.lerobot/.installed: requirements-lerobot.txt .venv/.installed
	rm -rf .lerobot
	$(PY) -m pip install -q --no-deps --target .lerobot -r requirements-lerobot.txt
	touch $@

test: .venv/.installed .lerobot/.installed
	$(PY) -m pytest -q tests $(ARGS)

record: .venv/.installed
	$(EGO) record --task $(TASK) $(EP_ARG) $(WK_ARG) $(ARGS)

dataset: .venv/.installed
	$(EGO) dataset --task $(TASK) $(EP_ARG) $(WK_ARG) $(REC_ARG) --scheduler $(SCHEDULER) $(ARGS)

# Re-run one stage (and whatever it needs that is not cached), nothing downstream.
stage: .venv/.installed
	@test -n "$(STAGE)" || (echo "usage: make stage STAGE=<name> TASK=<task>"; exit 2)
	$(EGO) dataset --task $(TASK) $(EP_ARG) $(WK_ARG) $(REC_ARG) --scheduler $(SCHEDULER) --force $(STAGE) --only $(STAGE) $(ARGS)

# The store first (a no-op when it is up to date), then the policy (reused when already trained).
train: .venv/.installed
	$(EGO) dataset --task $(TASK) $(EP_ARG) $(WK_ARG) $(REC_ARG) --scheduler $(SCHEDULER) --quiet
	$(EGO) train --task $(TASK) $(TRAIN_ARGS)

# The whole chain: recordings, store, policy (each reused when up to date), then the evaluation episodes.
eval: .venv/.installed
	$(EGO) dataset --task $(TASK) $(EP_ARG) $(WK_ARG) $(REC_ARG) --scheduler $(SCHEDULER) --quiet
	$(EGO) train --task $(TASK) $(TRAIN_ARGS)
	$(EGO) eval --task $(TASK) $(EV_ARG) $(subst --set,--train-set,$(TRAIN_ARGS)) $(WK_ARG) --scheduler $(SCHEDULER) $(ARGS)
	@if [ "$(QUICK)" = "1" ]; then echo "QUICK=1: a first look (20 demonstrations, 600 training steps, 5 episodes); this policy is weaker than the full run's (make eval)"; fi

# The paper's Table 1 in simulation: the three stores per task (each reusing the stage cache), then every row.
# A store with failed entries (egozero dataset's exit status 1: they are listed above it) is used without them;
# any other error stops the table.
# All seven of the paper's tasks: about 40-55 minutes a task on 2 cores (TABLE_TASKS=bread,oven for fewer).
TABLE_TASKS ?= bread,oven,fruit,book,broom,erase,towel
table: .venv/.installed
	for t in $(subst $(comma), ,$(TABLE_TASKS)); do \
	  $(EGO) dataset --task $$t $(EP_ARG) $(WK_ARG) --scheduler $(SCHEDULER) --quiet; rc=$$?; [ $$rc -le 1 ] || exit $$rc; \
	  $(EGO) dataset --task $$t $(EP_ARG) $(WK_ARG) --scheduler $(SCHEDULER) --quiet --dag stages.dag:build_mono --store dataset_mono.zarr; rc=$$?; [ $$rc -le 1 ] || exit $$rc; \
	  $(EGO) dataset --task $$t $(EP_ARG) $(WK_ARG) --scheduler $(SCHEDULER) --quiet --dag stages.dag:build_privileged --store dataset_privileged.zarr; rc=$$?; [ $$rc -le 1 ] || exit $$rc; \
	done
	$(EGO) table --tasks $(TABLE_TASKS) $(EV_ARG) $(WK_ARG) --scheduler $(SCHEDULER) $(ARGS)

# The final store as a LeRobot v3.0 dataset (FORMAT=zarr: a copy of the native store)
FORMAT  ?= lerobot
OUT     ?= exports/$(TASK)_$(FORMAT)
lerobot: .venv/.installed
	$(EGO) export --task $(TASK) --format $(FORMAT) --out $(OUT) $(ARGS)

bench: .venv/.installed
	$(PY) -m benchmarks.run $(ARGS)

clean:
	rm -rf cache recordings runs evals tables bench_out exports views datasets/*/*.zarr datasets/*/runs datasets/*/report datasets/*/report-* .pytest_cache
