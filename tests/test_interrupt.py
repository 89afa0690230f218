"""Ctrl-C on a long command: one line, exit status 130, and no partial output folder or file left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from lensmotion.cli import main
from lensmotion.cli.sweep import example_config


def _interrupt_after(argv, seconds, cwd):
    """Run ``lensmotion ARGV`` in its own process group and press Ctrl-C (SIGINT to the group) after ``seconds``."""
    process = subprocess.Popen([sys.executable, "-m", "lensmotion", *map(str, argv)], cwd=cwd, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    time.sleep(seconds)
    assert process.poll() is None, "the command finished before it could be interrupted"
    os.killpg(process.pid, signal.SIGINT)
    out, err = process.communicate(timeout=120)
    return process.returncode, out, err


@pytest.mark.parametrize("workers", [0, 2])
def test_ctrl_c_during_a_sweep_leaves_nothing(tmp_path, workers):
    (tmp_path / "sweep.toml").write_text(example_config().replace('path = "ideal"', 'path = "hil"'))
    status, _, err = _interrupt_after(["sweep", "sweep.toml", "--out", "sweep-out", "--workers", workers], 4.0,
                                      tmp_path)
    assert status == 130
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1] == "lensmotion sweep: interrupted; nothing partial was written"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["sweep.toml"], "no output folder, no staging left"


def test_an_interrupted_run_keeps_the_previous_output_folder_as_it_was(tmp_path):
    (tmp_path / "sweep.toml").write_text(example_config().replace('path = "ideal"', 'path = "hil"'))
    previous = tmp_path / "sweep-out"
    previous.mkdir()
    (previous / "exposure_vs_speed.csv").write_text("the previous run\n")
    status, _, _ = _interrupt_after(["sweep", "sweep.toml", "--out", previous, "--workers", 0], 4.0, tmp_path)
    assert status == 130
    assert sorted(path.name for path in previous.iterdir()) == ["exposure_vs_speed.csv"]
    assert (previous / "exposure_vs_speed.csv").read_text() == "the previous run\n"


def test_a_failing_run_leaves_no_output_folder(tmp_path, capsys):
    config = tmp_path / "sweep.toml"
    config.write_text(example_config())
    status = main(["sweep", str(config), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert status == 2 and "tcp://127.0.0.1:9" in err
    assert not (tmp_path / "out").exists()


def test_ctrl_c_during_the_demo_leaves_no_partial_report(tmp_path):
    status, _, err = _interrupt_after(["demo", "--out", "demo-out", "--path", "ideal", "--quiet"], 6.0, tmp_path)
    assert status == 130 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == [], "neither demo-out nor its staging folder is left"
