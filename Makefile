# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench fuzz kill9 venv clean docs

$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/monostereo demo --out demo-out

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q

# the long fuzzing profile: 10 000 examples per target (tests/test_fuzz.py; `make test` runs 25)
fuzz: $(STAMP)
	MONOSTEREO_FUZZ_EXAMPLES=10000 $(BIN)/python -m pytest tests/test_fuzz.py -n 2 -q \
		--hypothesis-show-statistics

# kill -9 at 20 random moments of simulate and of reconstruct, each followed by a rerun
kill9: $(STAMP)
	$(BIN)/python scripts/kill9.py --trials 20 --size 128

bench: $(STAMP)
	@# calibration_stages.py and calibration_curvature.py analyse the scenes calibration.py keeps
	@# (--keep DIR; --stages runs the first itself): they take folders, not a benchmark run
	@for b in benchmarks/*.py; do case $$b in benchmarks/calibration_*.py) continue;; esac; \
		echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) demo-out site .pytest_cache .hypothesis

docs: $(STAMP)
	$(BIN)/mkdocs build --strict --quiet
