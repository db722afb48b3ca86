# Two entry points (README): `make reproduce` runs the main job on the built-in defaults,
# `make test` runs the test suite. Both create .venv and install what they need.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: reproduce simulate sweep tune test bench clean

$(VENV)/.installed-%: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[$*]"
	touch $@

reproduce: $(VENV)/.installed-plot
	$(PY) -m jaxuvms reproduce --out runs/reproduce

simulate: $(VENV)/.installed-plot
	$(PY) -m jaxuvms simulate --out runs/simulate

sweep: $(VENV)/.installed-plot,sweep
	$(PY) -m jaxuvms sweep --out runs/sweep --resume

tune: $(VENV)/.installed-plot,tune
	$(PY) -m jaxuvms tune --out runs/tune --resume

# One pytest process per test folder (and one for the top-level files): a single process that
# compiles every suite's XLA programs crashed once inside the XLA:CPU compiler (segmentation
# fault after ~200 tests); each group passes in its own process. Fails if any group fails.
test: $(VENV)/.installed-test
	@rc=0; for group in $$(ls -d tests/*/ | grep -v __pycache__) "$(wildcard tests/test_*.py)"; do \
		echo "== pytest $$group"; $(PY) -m pytest $$group || rc=1; done; exit $$rc

bench: $(VENV)/.installed-bench
	$(PY) benchmarks/step_throughput.py

clean:
	rm -rf $(VENV) runs
