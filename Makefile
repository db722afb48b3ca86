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

reproduce: $(VENV)/.installed-plot,progress
	$(PY) -m jaxuvms reproduce --out runs/reproduce

simulate: $(VENV)/.installed-plot,progress
	$(PY) -m jaxuvms simulate --out runs/simulate

sweep: $(VENV)/.installed-plot,progress,sweep
	$(PY) -m jaxuvms sweep --out runs/sweep --resume

tune: $(VENV)/.installed-plot,progress,tune
	$(PY) -m jaxuvms tune --out runs/tune --resume

# One pytest process per test folder, as many at once as the machine has cores (tests/run.py
# says why); fails if any folder fails. `make test ARGS="-m slow"` passes options to pytest.
test: $(VENV)/.installed-test
	$(PY) tests/run.py $(ARGS)

bench: $(VENV)/.installed-bench
	$(PY) benchmarks/step_throughput.py

clean:
	rm -rf $(VENV) runs
