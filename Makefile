# Two entry points do all the set-up on a fresh machine (Python 3.11 + pip, network to PyPI):
#   make demo   - install the pinned stack into .venv and simulate the default scenario with a report
#   make test   - install the pinned stack into .venv and run the test suite
PYTHON ?= python3
VENV   ?= .venv
SCENARIO ?= two_operators
OUT    ?= out/$(SCENARIO)
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c constraints.txt -e '.[test,dev]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/barrierless simulate --scenario $(SCENARIO) --out $(OUT)

test: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/python -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/bench_simulate.py
	$(VENV)/bin/python benchmarks/bench_perception.py
	$(VENV)/bin/python benchmarks/bench_estimator.py
	$(VENV)/bin/python benchmarks/bench_trials.py
	$(VENV)/bin/python benchmarks/bench_verify.py
	$(VENV)/bin/python benchmarks/bench_verify.py --five-cameras --surrogate-trials 72
	$(VENV)/bin/python benchmarks/bench_judge.py

clean:
	rm -rf $(VENV) out *.egg-info
