"""`lensmotion shoot` with the simulated camera and the pty emulator: both trigger directions, the frame and its
sidecar read back, and calibrate / deblur --calibration auto on what it wrote."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from lensmotion import designers, image_io, units

from lensmotion.emulator import EmulatorProcess

pytestmark = pytest.mark.native  # skipped, with the reason, where the firmware library is missing (conftest)

DISPLACEMENT_POSITIONS = 250
SIDECAR_KEYS = {"kind", "trigger_direction", "program", "optics", "exposure_s", "camera", "run", "telemetry_csv",
                "lens_path"}


def read_telemetry_csv(path):
    """The telemetry CSV as a structured array (its ``#`` summary lines skipped)."""
    rows = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    return np.genfromtxt(io.StringIO("\n".join(rows)), delimiter=",", names=True)


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    """A stationary and a parabolic frame triggered by the controller, and a parabolic one by the camera."""
    from lensmotion.cli import main

    folder = tmp_path_factory.mktemp("shots")
    designers.hold(0.3).save(folder / "hold.json")
    designers.parabolic(0.3, DISPLACEMENT_POSITIONS, 20).save(folder / "parabola.json")
    socket = folder / "wire.sock"
    plan = {"hold": ("hold.json", "controller"), "parabola": ("parabola.json", "controller"),
            "parabola-camera": ("parabola.json", "camera")}
    statuses = {}
    with EmulatorProcess("--seed", 4, "--wire-socket", socket) as emulator:
        for seed, (name, (program, direction)) in enumerate(plan.items()):
            statuses[name] = main(["shoot", str(folder / program), "--port", emulator.path, "--camera", "sim:bar",
                                   "--sim-shape", "128x256", "--seed", str(seed), "--trigger", direction, "--wire",
                                   f"emulator:{socket}", "--out", str(folder / f"{name}.tif"), "--json"])
        emulator.stop()
    return folder, statuses


@pytest.mark.parametrize("name", ["hold", "parabola", "parabola-camera"])
def test_each_shot_writes_the_frame_its_sidecar_and_the_telemetry(shots, name):
    folder, statuses = shots
    assert statuses[name] == 0
    frame, metadata = image_io.read_image(folder / f"{name}.tif")
    assert frame.shape == (128, 256) and frame.dtype == np.uint16 and 0 < frame.max() < 4096  # a 12-bit CCD
    assert SIDECAR_KEYS <= set(metadata)
    assert metadata["trigger_direction"] == ("camera" if name.endswith("camera") else "controller")
    assert metadata["camera"]["settings"]["exposure_s"] == 0.3
    assert metadata["camera"]["settings"]["pixel_format"] == "Mono16"
    assert metadata["camera"]["camera"]["backend"] == "simulated"
    assert metadata["run"]["ok"] and metadata["run"]["completed"]
    assert metadata["lens_path"]["n_samples"] == 300 and metadata["lens_path"]["source"] == "telemetry"
    telemetry = read_telemetry_csv(folder / metadata["telemetry_csv"])
    exposure = telemetry[telemetry["trigger"] == 1]
    assert exposure.size == 300 and np.all(np.diff(exposure["firmware_tick"]) == 1)
    assert metadata["lens_path"]["first_firmware_tick"] == int(exposure["firmware_tick"][0])
    # The path the frame was exposed through is the one measured: it spans the program's motion.
    span = metadata["lens_path"]["position_max"][0] - metadata["lens_path"]["position_min"][0]
    if name == "hold":
        assert span <= 6  # the position sensor's noise
    else:
        assert abs(span - DISPLACEMENT_POSITIONS) <= 10
        np.testing.assert_allclose(exposure["ref_x"].max() - exposure["ref_x"].min(), DISPLACEMENT_POSITIONS, atol=2)


def test_calibrate_and_deblur_auto_use_the_shots_like_simulated_captures(shots, capsys):
    from lensmotion.cli import main

    folder, statuses = shots
    db = folder / "calibrations.sqlite"
    estimates = []
    for capture in ("parabola", "parabola-camera"):
        assert main(["calibrate", "--reference", str(folder / "hold.tif"), "--capture", str(folder / f"{capture}.tif"),
                     "--db", str(db), "--json"]) == 0
        result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        estimates.append(result["n_px"])
    # N = 0.178 positions^-1 px x 250 positions = 44.5 (the paper's 44), in both trigger directions.
    expected = units.Optics().px_per_position * DISPLACEMENT_POSITIONS
    assert all(abs(n - expected) <= 3 for n in estimates), estimates
    assert main(["deblur", str(folder / "parabola.tif"), "--calibration", "auto", "--db", str(db), "--out",
                 str(folder / "deblurred.tif")]) == 0
    assert "using calibration" in capsys.readouterr().err
    restored, metadata = image_io.read_image(folder / "deblurred.tif")
    assert restored.shape == (128, 256)


def test_shoot_refuses_what_it_cannot_do(tmp_path, capsys):
    from lensmotion.cli import main

    designers.hold(0.3).save(tmp_path / "hold.json")
    with EmulatorProcess("--seed", 4) as emulator:
        port = ["--port", emulator.path]
        small = ["--sim-shape", "64x64"]
        cases = [
            (["--camera", "sim:bar", *small, "--pixel-format", "Mono10"], "has no Mono10"),
            (["--camera", "sim:nosuchscene"], "unknown scene"),
            (["--camera", "webcam"], "unknown camera"),
            (["--camera", "sim:bar", *small, "--wire", "serial:/dev/null"], "--wire must be emulator:PATH"),
            (["--camera", "sim:bar", *small, "--wire", f"emulator:{tmp_path / 'none.sock'}"], "no wire socket"),
            (["--camera", "aravis", *small], "options of the simulated camera"),
        ]
        for options, message in cases:
            argv = ["shoot", str(tmp_path / "hold.json"), *port, *options, "--out", str(tmp_path / "frame.tif")]
            assert main(argv) == 2, options
            assert message in capsys.readouterr().err, options
            assert not (tmp_path / "frame.tif").exists()
        emulator.stop()
