# dtrepro — one-command set-up. `make run` and `make test` bootstrap .venv on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= results
SCENARIOS := pool lake sea

.PHONY: help run test test-slow test-all check figures report bench lint clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | sed 's/:.*##/\t/' | column -t -s "$$(printf '\t')"

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $(STAMP)

run: $(STAMP)  ## set up .venv if needed, then run every stage of the pool scenario
	$(BIN)/dtrepro run pool --out $(OUT)

test: $(STAMP)  ## set up .venv if needed, then run the test suite (CI profile, <= 8 min on 2 cores)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup -m "not slow"

test-slow: $(STAMP)  ## only the tests marked slow (.ci/run runs them after `make test`)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup -m slow

test-all: $(STAMP)  ## every test, including the slow ones
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

check: $(STAMP)  ## full runs of pool, lake and sea, the threshold check of each, the golden hashes
	@status=0; for s in $(SCENARIOS); do \
	  $(BIN)/dtrepro run $$s --out $(OUT) || status=1; \
	done; \
	$(BIN)/python tests/test_goldens.py --compare $(OUT) $(SCENARIOS) || status=1; exit $$status

figures: check  ## regenerate every figure (they are written by the stages of `make check`)
	@ls $(OUT)/*/*/*.png $(OUT)/*/*/*/*.png 2>/dev/null | sed 's/^/  /'

report: $(STAMP)  ## config-seed runs + 20-seed sweep of pool, lake, sea, then OUT/report/index.html
	@status=0; for s in $(SCENARIOS); do \
	  $(BIN)/dtrepro run $$s --out $(OUT) > /dev/null || status=1; \
	done; \
	$(BIN)/dtrepro sweep sweeps/seeds.yaml --out $(OUT) || status=1; \
	$(BIN)/dtrepro report all --sweep $(OUT)/sweeps/seeds --out $(OUT) || status=1; \
	exit $$status

bench: $(STAMP)  ## performance figures recorded in docs/benchmarks.md
	$(BIN)/python bench/bench_topology.py
	$(BIN)/python bench/bench_pipeline.py
	$(BIN)/python bench/cli_wall.py 7

lint: $(STAMP)  ## ruff
	$(BIN)/ruff check dtrepro tests bench

clean:  ## remove results (keeps .venv)
	rm -rf $(OUT)/*/
