"""Ctrl-C or SIGTERM on a long command: one line, exit status 130 or 143, and no partial output folder or file left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from lensmotion.cli import main
from lensmotion.cli.sweep import example_config


def _slow_sweep_config():
    """The example sweep through the firmware in the loop, repeated so that it runs well past the interrupt.

    The example alone took 4.5 s on 2 workers once the lens model's sub-step tick got faster, so a Ctrl-C at 4 s
    could land while it was writing its results.
    """
    config = example_config().replace('path = "ideal"', 'path = "hil"')
    assert "repeats = 1\n" in config
    return config.replace("repeats = 1\n", "repeats = 6\n")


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
    (tmp_path / "sweep.toml").write_text(_slow_sweep_config())
    status, _, err = _interrupt_after(["sweep", "sweep.toml", "--out", "sweep-out", "--workers", workers], 4.0,
                                      tmp_path)
    assert status == 130
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1] == "lensmotion sweep: interrupted; nothing partial was written"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["sweep.toml"], "no output folder, no staging left"


def test_an_interrupted_run_keeps_the_previous_output_folder_as_it_was(tmp_path):
    (tmp_path / "sweep.toml").write_text(_slow_sweep_config())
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


#: Runs ``lensmotion ARGV`` with the TIFF writer slowed down (1 MiB every 20 ms, "writing" on stderr once
#: under way), so that a signal reliably lands in the middle of writing an output file.
_SLOW_TIFF_CLI = """
import sys, time
import tifffile

real_imwrite = tifffile.imwrite

def slow_imwrite(path, data, **kwargs):
    with open(path, "wb") as handle:
        for chunk in range(300):
            handle.write(b"x" * (1 << 20))
            handle.flush()
            if chunk == 3:
                print("writing", file=sys.stderr, flush=True)
            time.sleep(0.02)
    real_imwrite(path, data, **kwargs)

tifffile.imwrite = slow_imwrite
from lensmotion.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize(("signum", "status", "word"), [(signal.SIGINT, 130, "interrupted"),
                                                        (signal.SIGTERM, 143, "terminated")])
def test_a_signal_while_writing_an_image_keeps_the_previous_pair(tmp_path, signum, status, word):
    """Ctrl-C (to the process group) or SIGTERM while `lensmotion capture` writes its TIFF: one line, exit 130 or
    143, no traceback, no temporary, and the previous image and sidecar exactly as they were."""
    from lensmotion import designers

    designers.hold(0.3).save(tmp_path / "hold.json")
    (tmp_path / "cap.tif").write_bytes(b"the previous image")
    (tmp_path / "cap.tif.json").write_text('{"run": "previous"}\n')
    before = {path.name: path.read_bytes() for path in tmp_path.iterdir()}
    process = subprocess.Popen([sys.executable, "-c", _SLOW_TIFF_CLI, "capture", "--scene", "head", "--shape", "32,64",
                                "--program", "hold.json", "--out", "cap.tif"], cwd=tmp_path, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        lines = []
        for line in process.stderr:
            lines.append(line)
            if line.strip() == "writing":
                break
        assert lines and lines[-1].strip() == "writing", "".join(lines)
        if signum == signal.SIGINT:
            os.killpg(process.pid, signal.SIGINT)
        else:
            process.send_signal(signal.SIGTERM)
        _, rest = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    err = "".join(lines) + rest
    assert process.returncode == status, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1] == f"lensmotion capture: {word}; nothing partial was written"
    assert {path.name: path.read_bytes() for path in tmp_path.iterdir()} == before, "no temporary, nothing replaced"
