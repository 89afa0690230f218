"""Tests of the seeded task runner: seeds from parameters only, the same results here, on a local pool and on Dask."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from lensmotion import sweep
from lensmotion.tasks import SchedulerUnreachableError, open_runner, run_tasks, task_seed_sequence


def test_seed_depends_on_parameters_only():
    first = task_seed_sequence(3, {"d": 1000, "n": 20})
    again = task_seed_sequence(3, {"n": 20, "d": 1000.0})
    other = task_seed_sequence(3, {"d": 1000, "n": 21})
    assert np.array_equal(first.generate_state(4), again.generate_state(4))
    assert not np.array_equal(first.generate_state(4), other.generate_state(4))
    assert not np.array_equal(first.generate_state(4), task_seed_sequence(4, {"d": 1000, "n": 20}).generate_state(4))
    with pytest.raises(ValueError, match="non-negative integer"):
        task_seed_sequence(-1, {})


def test_run_tasks_in_process_keeps_order_and_seeds():
    def echo(params, seed):
        return (params["i"], int(seed.generate_state(1)[0]))

    expected = [(i, int(task_seed_sequence(5, {"i": i}).generate_state(1)[0])) for i in range(5)]
    assert run_tasks(echo, [{"i": i} for i in range(5)], base_seed=5, progress=False) == expected


def _sweep_tasks():
    config = sweep.SweepConfig(grid={"exposure_s": [0.3, 0.5], "displacement_positions": [250, 1000],
                                     "n_segments": [8], "velocity_px_per_s": [0.0, 800.0]},
                               metrics=("v_max", "psf_length", "fitted_n", "psnr_deblurred"), seed=11)
    return config.tasks()


def test_a_local_pool_gives_what_this_process_gives():
    tasks = _sweep_tasks()
    here = run_tasks(sweep.sweep_task, tasks, base_seed=11, progress=False)
    with open_runner(workers=2) as runner:
        assert runner.describe() == "local pool, 2 worker processes"
        pooled = run_tasks(sweep.sweep_task, tasks, base_seed=11, runner=runner, progress=False)
    assert pooled == here
    with open_runner(workers=0) as runner:
        assert runner is None


def test_a_failing_task_fails_the_run_with_its_error():
    with open_runner(workers=1) as runner:
        with pytest.raises(KeyError):
            run_tasks(sweep.sweep_task, [{"exposure_s": 0.3}], runner=runner, progress=False)


def test_a_dask_scheduler_gives_what_this_process_gives():
    distributed = pytest.importorskip("distributed", reason="Dask is the optional 'dask' extra")
    tasks = _sweep_tasks()
    here = run_tasks(sweep.sweep_task, tasks, base_seed=11, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster:
        with open_runner(scheduler=cluster.scheduler_address) as runner:
            assert cluster.scheduler_address in runner.describe()
            assert run_tasks(sweep.sweep_task, tasks, base_seed=11, runner=runner, progress=False) == here


def test_an_unreachable_scheduler_fails_fast_and_names_the_address():
    pytest.importorskip("distributed", reason="Dask is the optional 'dask' extra")
    started = time.monotonic()
    with pytest.raises(SchedulerUnreachableError, match="no Dask scheduler answers at tcp://127.0.0.1:9 within 1 s"):
        with open_runner(scheduler="tcp://127.0.0.1:9", timeout_s=1.0):
            pass
    assert time.monotonic() - started < 20


def test_without_dask_the_scheduler_option_says_how_to_get_it():
    script = ("import sys; sys.modules['distributed'] = None\n"
              "from lensmotion.tasks import open_runner\n"
              "with open_runner(scheduler='tcp://127.0.0.1:9'):\n    pass\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode != 0 and "pip install 'lensmotion[dask]'" in result.stderr


@pytest.mark.parametrize("workers", [-1, 1.5, True])
def test_bad_worker_counts_are_refused(workers):
    with pytest.raises(ValueError, match="workers must be a whole number >= 0"):
        with open_runner(workers=workers):
            pass


def test_deferred_interrupts_hold_ctrl_c_until_the_step_is_done():
    import os
    import signal as signals

    from lensmotion.tasks import deferred_interrupts

    steps = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            os.kill(os.getpid(), signals.SIGINT)
            steps.append("stored")
            steps.append("recorded")
    assert steps == ["stored", "recorded"], "the interrupt waited for the whole step"
    assert signals.getsignal(signals.SIGINT) is signals.default_int_handler, "the handler is restored"
    with deferred_interrupts():
        steps.append("quiet")
    assert steps[-1] == "quiet"
