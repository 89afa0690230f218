# Set-up and run targets: `make demo` runs the main job, `make test` runs the whole test suite.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= demo-out

.PHONY: demo test install venv toolchains camera-python bench wheel clean fuzz fuzz-check

$(VENV)/.created:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "scikit-build-core>=0.11"
	touch $@

venv: $(VENV)/.created

install: venv
	$(PY) -m pip install -q --no-build-isolation ".[test,dev]"

demo: install
	$(VENV)/bin/lensmotion demo --out $(OUT)

toolchains:
	bash scripts/install-toolchains.sh
	bash scripts/install-camera.sh

# PyGObject for the Aravis camera backend builds against the Debian packages install-camera.sh installs; where
# they are missing it does not build, and the Aravis tests skip saying so.
camera-python: install
	$(PY) -m pip install -q "pygobject<3.51" || echo "make: PyGObject did not build; the Aravis camera tests will skip" >&2

test: toolchains install camera-python
	bash scripts/firmware-check.sh
	$(MAKE) fuzz-check
	$(VENV)/bin/ruff check src tests benchmarks scripts
	LENSMOTION_REQUIRE_NATIVE=1 $(PY) -m pytest -q

# The firmware's libFuzzer harnesses (firmware/fuzz/, docs/reliability.md) under ASan+UBSan: `fuzz-check` (run by
# `test`) a bounded campaign of FUZZ_CHECK_SECONDS per harness, `fuzz` a long one of FUZZ_SECONDS per harness that
# keeps its corpus in build/fuzz/. Without clang and libFuzzer the campaign is skipped, saying why, where they cannot be
# installed (scripts/fuzz.sh).
FUZZ_CHECK_SECONDS ?= 25
FUZZ_SECONDS ?= 600

fuzz-check:
	LENSMOTION_FUZZ_CHECK_SECONDS=$(FUZZ_CHECK_SECONDS) bash scripts/fuzz.sh check

fuzz:
	LENSMOTION_FUZZ_SECONDS=$(FUZZ_SECONDS) bash scripts/fuzz.sh run

# A platform wheel (manylinux, via auditwheel) in dist/, installed into a fresh venv and run from there.
wheel: venv
	rm -rf dist build/wheel-raw
	$(PY) -m pip install -q "auditwheel>=6" patchelf
	$(PY) -m pip wheel -q --no-build-isolation --no-deps -w build/wheel-raw .
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/auditwheel repair -w dist build/wheel-raw/*.whl
	bash scripts/check-wheel.sh dist/*.whl

bench: install
	$(PY) benchmarks/suite.py

clean:
	rm -rf build dist $(VENV) $(OUT)
