# Set-up and run targets: `make demo` runs the main job, `make test` runs the whole test suite.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= demo-out

.PHONY: demo test install venv toolchains bench clean

$(VENV)/.created:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "scikit-build-core>=0.10"
	touch $@

venv: $(VENV)/.created

install: venv
	$(PY) -m pip install -q --no-build-isolation ".[test]"

demo: install
	$(VENV)/bin/lensmotion demo --out $(OUT)

toolchains:
	bash scripts/install-toolchains.sh

test: install toolchains
	bash scripts/firmware-check.sh
	$(VENV)/bin/ruff check src tests benchmarks scripts
	LENSMOTION_REQUIRE_NATIVE=1 $(PY) -m pytest -q

bench: install
	$(PY) benchmarks/bench_richardson_lucy.py

clean:
	rm -rf build $(VENV) $(OUT)
