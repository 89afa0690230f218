"""Tests of the main job: the whole chain on a small built-in scene, its numbers and its files."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from lensmotion import firmware
from lensmotion.cli import main
from lensmotion.demo import DemoConfig, psnr_db, run_demo

SMALL = dict(shape=(360, 720), exposure_s=0.3, displacement_positions=250.0, n_segments=14,
             head_velocity_m_per_s=0.1, iterations=25)

try:
    firmware.load_library()
    NATIVE = True
except firmware.FirmwareUnavailableError:
    NATIVE = False


@pytest.fixture(scope="module")
def ideal_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-ideal")
    return out, run_demo(out, DemoConfig(path_source="ideal", **SMALL), progress=False)


def test_calibration_recovers_the_psf_of_the_path(ideal_run):
    _, summary = ideal_run
    assert summary["designed_psf_length_px"] == pytest.approx(0.178 * 250)
    assert abs(summary["fitted_psf_length_px"] - summary["true_psf_length_px"]) <= 2
    assert summary["fitted_shift_px"][0] == pytest.approx(summary["true_shift_px"][0], abs=0.5)
    assert summary["calibration_r_squared"] > 0.98


def test_deblurring_raises_psnr_on_the_static_region(ideal_run):
    _, summary = ideal_run
    assert summary["head_inside_invariance_range"]
    assert summary["psnr_deblurred_db"] > summary["psnr_capture_db"] + 3.0
    assert summary["psnr_static_deblurred_db"] > summary["psnr_static_capture_db"] + 3.0


def test_outputs_are_written_and_the_report_links_resolve(ideal_run):
    out, summary = ideal_run
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("true_psf_length_px", "fitted_psf_length_px", "fitted_shift_px", "psnr_capture_db",
                "psnr_deblurred_db"):
        assert on_disk[key] == summary[key]
    report = (out / "report.html").read_text()
    links = re.findall(r'(?:src|href)="([^"]+)"', report)
    assert len(links) >= 10
    for link in links:
        assert (out / link).is_file(), link
    capture_sidecar = json.loads((out / "moving-motion-invariant.tif.json").read_text())
    assert capture_sidecar["demo"]["displacement_positions"] == 250.0


def test_to_radiance_inverts_the_noiseless_sensor():
    from lensmotion import capture, designers, scenes

    scene = scenes.bar_scene((64, 256))
    result = capture.capture_program(scene, designers.hold(0.3), noise=False)
    radiance = result.to_radiance()
    gain = result.metadata["sensor"]["gain_e_per_dn"]
    step = gain / (result.metadata["sensor"]["quantum_efficiency"] * result.photons_per_unit)
    assert np.max(np.abs(radiance - result.irradiance)) <= step


def test_psnr_matches_scikit_image_and_refuses_an_empty_region(rng):
    from skimage.metrics import peak_signal_noise_ratio

    truth = rng.uniform(0, 1, (32, 32))
    estimate = truth + rng.normal(0, 0.05, truth.shape)
    mask = np.ones(truth.shape, dtype=bool)
    assert psnr_db(estimate, truth, mask) == pytest.approx(peak_signal_noise_ratio(truth, estimate, data_range=1.0))
    with pytest.raises(ValueError, match="empty"):
        psnr_db(estimate, truth, np.zeros_like(mask))


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="path_source"):
        DemoConfig(path_source="magic")
    with pytest.raises(ValueError, match="shape"):
        DemoConfig(shape=(10, 10))


@pytest.mark.native
@pytest.mark.skipif(not NATIVE, reason="the firmware host library is not built (run `make install`)")
def test_cli_demo_with_the_firmware_in_the_loop(tmp_path, capsys):
    status = main(["demo", "--out", str(tmp_path), "--shape", "360,720", "--displacement", "250", "--segments", "14",
                   "--head-velocity-m-per-s", "0.1", "--iterations", "20", "--quiet", "--json"])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["config"]["path_source"] == "hil"
    assert summary["lens_simulation"]["completed"] and summary["lens_simulation"]["faults"] == []
    assert abs(summary["fitted_psf_length_px"] - summary["true_psf_length_px"]) <= 3
    assert summary["psnr_deblurred_db"] > summary["psnr_capture_db"]
    assert Path(tmp_path, "lens-simulation.png").is_file()


def test_a_frame_too_small_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "demo"
    with pytest.raises(ValueError, match="leaves no static background"):
        run_demo(out, DemoConfig(path_source="ideal", shape=(200, 400)), progress=False)
    assert not out.exists()
    existing = tmp_path / "file.json"
    existing.write_text("{}")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        run_demo(existing, DemoConfig(path_source="ideal", **SMALL), progress=False)
    assert existing.read_text() == "{}"
