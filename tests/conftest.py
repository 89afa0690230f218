"""Shared pytest fixtures for the lensmotion test suite (generic helpers only)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# Property tests (hypothesis): no per-example deadline (the machines are shared and noisy), a bounded number of
# examples so the suite's time stays predictable, and no example database written into the checkout.
settings.register_profile(
    "lensmotion",
    deadline=None,
    max_examples=200,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "lensmotion"))


def pytest_sessionstart(session):
    """With ``LENSMOTION_REQUIRE_NATIVE=1`` (set by ``make test``) a missing firmware or lens model library is an error.

    The tests marked ``native`` skip when the library cannot be loaded, which suits a pure-Python checkout;
    the project's own test command must never pass by skipping them.
    """
    if os.environ.get("LENSMOTION_REQUIRE_NATIVE") == "1":
        from lensmotion import firmware

        try:
            firmware.load_library()
        except firmware.FirmwareUnavailableError as error:
            raise pytest.UsageError(f"LENSMOTION_REQUIRE_NATIVE=1 but the firmware library cannot be used: {error}")
        from lensmotion import native_lens

        if not native_lens.available():
            raise pytest.UsageError("LENSMOTION_REQUIRE_NATIVE=1 but the native lens model library cannot be used: "
                                    f"{native_lens.load_error()}")


def pytest_collection_modifyitems(config, items):
    """Skip the tests marked ``native`` when the firmware host library cannot be loaded, saying why."""
    from lensmotion import firmware

    try:
        firmware.load_library()
        return
    except firmware.FirmwareUnavailableError as error:
        skip = pytest.mark.skip(reason=f"firmware host library unavailable (built by `make install`): {error}")
    for item in items:
        if item.get_closest_marker("native") is not None:
            item.add_marker(skip)


@pytest.fixture
def rng():
    """A seeded numpy Generator, so random test data is reproducible."""
    return np.random.default_rng(20110408)


@pytest.fixture
def cli_still_pair(tmp_path):
    """A maker of ``ref.tif``/``cap.tif`` in ``tmp_path``: the still head scene captured with ``lensmotion capture``.

    ``make(program, shape, *capture_options)`` captures the reference through a hold of the program's exposure and
    the capture through ``program`` (seed 3), passing ``capture_options`` to the second call; it returns the two
    paths.
    """
    from lensmotion import designers
    from lensmotion.cli import main

    def make(program, shape, *capture_options):
        program_path, hold_path = tmp_path / "parabola.json", tmp_path / "hold.json"
        program.save(program_path)
        designers.hold(program.exposure_s).save(hold_path)
        common = ["--scene", "head", "--shape", f"{shape[0]},{shape[1]}", "--seed", "3"]
        reference, capture = tmp_path / "ref.tif", tmp_path / "cap.tif"
        assert main(["capture", *common, "--program", str(hold_path), "--out", str(reference)]) == 0
        assert main(["capture", *common, "--program", str(program_path), "--out", str(capture),
                     *capture_options]) == 0
        return reference, capture

    return make


@pytest.fixture(scope="session")
def hil_available():
    """Skip the tests that need the firmware-in-the-loop simulation when its library cannot run."""
    from lensmotion import firmware

    try:
        firmware.load_library()
    except firmware.FirmwareUnavailableError as error:
        pytest.skip(f"firmware host library unavailable: {error}")


@pytest.fixture(scope="session")
def quick(tmp_path_factory, hil_available):
    """``quick(name)``: the experiment's quick-mode result (seed 11), run once per test session and shared."""
    from lensmotion.reproduce import Context, run_experiment

    out = tmp_path_factory.mktemp("reproduce")
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = run_experiment(name, Context(out, quick=True, seed=11, progress=False))
            assert cache[name].error is None, cache[name].error
        return cache[name]

    return get


@pytest.fixture()
def interrupt_halfway():
    """``interrupt(command, done_count, total)``: start a batch in its own session, send Ctrl-C once
    ``done_count()`` (items done so far, read from its manifest) reaches 4, and return ``(returncode, stderr)``.

    Asserts that the batch was still running with some, not all, of its ``total`` items done when interrupted.
    """
    import json
    import signal
    import subprocess
    import time

    def interrupt(command, done_count, total):
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   start_new_session=True)
        deadline = time.monotonic() + 120
        done = 0
        while time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.1)
            try:
                done = done_count()
            except (OSError, ValueError, json.JSONDecodeError):
                continue
            if done >= 4:
                break
        assert process.poll() is None and 4 <= done < total, "the batch must still be running with some items done"
        os.killpg(process.pid, signal.SIGINT)
        _, err = process.communicate(timeout=120)
        return process.returncode, err

    return interrupt
