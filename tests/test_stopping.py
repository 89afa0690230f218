"""The discrepancy stopping rule: the sensor's noise model, where RL stops on noisy captures, and deblur's default."""

import argparse
import json

import numpy as np
import pytest

from lensmotion import designers, native_rl
from lensmotion.capture import capture, lens_path_from_program
from lensmotion.cli import CliError, deblur
from lensmotion.image_io import read_image, write_image
from lensmotion.restoration import NoiseModel, deconvolve, richardson_lucy, wiener
from lensmotion.scenes import head_scene

SHAPE = (128, 384)


@pytest.fixture(scope="module")
def noisy_capture():
    """A noisy capture of the still head scene through a parabola, its noise-free sharp truth and its PSF.

    d = 600, N_s = 14, 350 ms: none of the conditions DEFAULT_DISCREPANCY was chosen on.
    """
    scene = head_scene(SHAPE, velocity_px_per_s=(0.0, 0.0))
    noisy = capture(scene, lens_path_from_program(designers.parabolic(0.35, 600, 14)), rng=5)
    truth = capture(scene, lens_path_from_program(designers.hold(0.35)), noise=False).dn.astype(np.float64)
    return noisy, truth, noisy.kernels["background"].kernel


def psnr_db(estimate, truth, border=40):
    inner = (slice(border, -border), slice(border, -border))
    error = np.asarray(estimate, np.float64)[inner] - truth[inner]
    return 10 * np.log10(np.ptp(truth) ** 2 / np.mean(error ** 2))


def test_the_noise_model_matches_the_simulated_sensor():
    scene = head_scene(SHAPE, velocity_px_per_s=(0.0, 0.0))
    path = lens_path_from_program(designers.parabolic(0.3, 250, 12))
    noisy = capture(scene, path, rng=1)
    clean = capture(scene, path, noise=False)
    model = NoiseModel.from_sensor(noisy.metadata["sensor"])
    residual = noisy.dn.astype(np.float64) - clean.dn
    assert np.mean(residual ** 2 / model.variance(clean.dn)) == pytest.approx(1.0, abs=0.05)
    without_prnu = NoiseModel(model.gain_e_per_dn, model.read_noise_dn, model.offset_dn)
    assert np.mean(residual ** 2 / without_prnu.variance(clean.dn)) > 1.2


def test_saturated_pixels_are_left_out():
    model = NoiseModel(7.3, 2.0, 100.0, saturation_dn=4095.0)
    inverse = model.inverse_variance(np.array([100.0, 1000.0, 4095.0]))
    assert inverse[2] == 0 and inverse[0] == pytest.approx(1 / (4.0 + 1 / 12))


def test_accelerated_rl_stops_within_half_a_db_of_its_best(noisy_capture):
    noisy, truth, psf = noisy_capture
    image = noisy.dn.astype(np.float32)
    trajectory = [psnr_db(richardson_lucy(image, psf, k, accelerate=True), truth) for k in range(1, 41)]
    best_db = max(trajectory)
    assert trajectory[-1] < best_db - 1.0  # RL does go on to fit the noise: the stop matters
    stopped = deconvolve(image, psf, num_iter=200, accelerate=True, stop="discrepancy",
                         noise=NoiseModel.from_sensor(noisy.metadata["sensor"]))
    assert stopped.iterations < 200
    assert psnr_db(stopped.image, truth) >= best_db - 0.5
    assert stopped.parameters["discrepancy"] <= stopped.parameters["discrepancy_target"]


@pytest.mark.skipif(not native_rl.available(), reason="native library liblensrl not built")
def test_both_engines_measure_the_same_discrepancy():
    rng = np.random.default_rng(2)
    kernel = np.ones((5, 7))
    image = (rng.poisson(500, (60, 90)) + 100).astype(np.float32)
    model = NoiseModel(1.0, 3.0, 100.0)
    runs = [deconvolve(image, kernel, num_iter=3, stop="discrepancy", noise=model, discrepancy=1e-9, engine=e)
            for e in ("fft", "boxes")]
    assert runs[0].parameters["discrepancy"] == pytest.approx(runs[1].parameters["discrepancy"], rel=1e-4)


def test_stop_errors_name_the_problem():
    image = np.ones((20, 30), np.float32)
    with pytest.raises(ValueError, match="needs noise=NoiseModel"):
        richardson_lucy(image, np.ones(3), 5, stop="discrepancy")
    with pytest.raises(ValueError, match="unknown stop"):
        richardson_lucy(image, np.ones(3), 5, stop="never")
    with pytest.raises(ValueError, match="gain_e_per_dn"):
        NoiseModel(0.0, 1.0)
    with pytest.raises(ValueError, match="lacks a noise field"):
        NoiseModel.from_sensor({"gain_e_per_dn": 7.3})
    with pytest.raises(ValueError, match="iterative methods"):
        deconvolve(image, np.ones(3), "wiener", stop="discrepancy", noise=NoiseModel(1.0, 1.0))
    assert wiener(image, np.ones(3)).shape == image.shape


def run_deblur(argv):
    parser = argparse.ArgumentParser(prog="lensmotion")
    deblur.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["deblur", *argv])
    return args.handler(args)


def test_deblur_stops_by_discrepancy_when_the_sidecar_knows_the_sensor(tmp_path, noisy_capture, capsys):
    noisy, _, psf = noisy_capture
    source = tmp_path / "capture.tif"
    write_image(source, noisy.dn, metadata=noisy.metadata)
    np.save(tmp_path / "psf.npy", psf)
    out = tmp_path / "sharp.tif"
    assert run_deblur([str(source), "--out", str(out), "--psf", str(tmp_path / "psf.npy"), "--iterations", "300",
                       "--accelerate", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["stop"] == "discrepancy" and report["iterations"] < 300
    assert report["discrepancy"] <= report["discrepancy_target"] == pytest.approx(0.65)
    assert read_image(out)[1]["deblur"]["stop"] == "discrepancy"
    assert run_deblur([str(source), "--out", str(out), "--psf", str(tmp_path / "psf.npy"), "--iterations", "4",
                       "--stop", "iterations", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["iterations"] == 4


def test_deblur_without_a_sensor_runs_its_iterations_and_refuses_an_explicit_discrepancy(tmp_path, capsys):
    source = tmp_path / "plain.tif"
    write_image(source, np.random.default_rng(0).random((30, 60)).astype(np.float32) + 0.1)
    out = tmp_path / "out.tif"
    assert run_deblur([str(source), "--out", str(out), "--psf-length", "9", "--iterations", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["stop"] == "iterations" and "no sensor noise model" in report["stop_reason"]
    with pytest.raises(CliError, match="needs the sensor's noise model"):
        run_deblur([str(source), "--out", str(out), "--psf-length", "9", "--stop", "discrepancy"])
    assert out.exists()
