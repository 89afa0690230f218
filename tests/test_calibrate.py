"""Tests of PSF calibration on simulated noisy captures: N, global shift, non-parametric kernel, errors."""

import numpy as np
import pytest

from lensmotion import designers, scenes, units
from lensmotion.calibrate import Calibration, CalibrationError, calibrate, fit_nonparametric_psf, fit_sqrt_psf
from lensmotion.capture import apply_psf, capture_program
from lensmotion.psf import program_psf, sqrt_psf

G = units.DEFAULT_PX_PER_POSITION
SEARCH = {"n_range": (2, 340), "max_shift_px": 175}


@pytest.fixture(scope="module")
def scene():
    return scenes.Scene(scenes.head_scene(shape=(256, 1400)).background[:64])


@pytest.fixture(scope="module")
def reference(scene):
    return capture_program(scene, designers.hold(0.3), rng=1).dn


def _motion_capture(scene, n_px, seed=2, axis="x"):
    program = designers.parabolic(0.3, n_px / G, 14, axis=axis)
    return program, capture_program(scene, program, rng=seed).dn


@pytest.mark.parametrize("n_px", [40, 100, 178, 270])
def test_sqrt_fit_recovers_n_and_the_global_shift(scene, reference, n_px):
    program, captured = _motion_capture(scene, n_px)
    fit = fit_sqrt_psf(reference, captured, **SEARCH)
    assert abs(fit.n_px - n_px) <= 2
    vertex_shift_px = G * (program.design["vertex_positions"][0] - units.CENTRE_POSITION)
    assert fit.shift_px[0] == pytest.approx(vertex_shift_px, abs=0.5)
    assert fit.shift_px[1] == 0.0
    assert 0.95 < fit.r_squared <= 1 and fit.rms_residual > 0
    assert fit.relative_residual == pytest.approx(
        fit.rms_residual / np.sqrt(np.mean(captured[:, slice(*fit.metadata["compared_interval"])].astype(float) ** 2)),
        rel=1e-6)


def test_gain_and_offset_absorb_exposure_differences(scene, reference):
    _, captured = _motion_capture(scene, 120)
    changed = captured.astype(float) * 0.6 + 40.0
    plain = fit_sqrt_psf(reference, captured, **SEARCH)
    fit = fit_sqrt_psf(reference, changed, **SEARCH)
    assert fit.n_px == plain.n_px
    assert fit.gain == pytest.approx(0.6 * plain.gain, rel=1e-4)
    assert fit.offset == pytest.approx(0.6 * plain.offset + 40.0, rel=1e-4)
    assert fit.r_squared == pytest.approx(plain.r_squared, abs=1e-6)


def test_noise_free_model_data_give_an_exact_fit(scene):
    """Data made by blurring with the model itself and a Fourier fractional shift: N, shift and gain come back."""
    from lensmotion.psf import PathPSF, sqrt_psf

    sharp = scene.background
    blurred = apply_psf(sharp, PathPSF(sqrt_psf(150, kind="sampled")[None, :], (0.0, 60.0)))
    padded = np.pad(blurred, ((0, 0), (300, 300)), mode="symmetric")
    frequencies = np.fft.rfftfreq(padded.shape[1])
    shifted = np.fft.irfft(np.fft.rfft(padded, axis=1) * np.exp(-2j * np.pi * frequencies * 0.3), n=padded.shape[1])
    captured = 2.0 * shifted[:, 300:-300] + 5.0
    fit = fit_sqrt_psf(sharp, captured, **SEARCH)
    assert fit.n_px == 150
    assert fit.shift_px[0] == pytest.approx(-59.7, abs=0.02)
    assert fit.gain == pytest.approx(2.0, rel=1e-3)
    assert fit.r_squared > 0.9999


def _shifted_model_capture(sharp, n_px, kind, shift_px, noise_dn, seed):
    """``2 (k * sharp)`` shifted by ``shift_px`` (Fourier phase ramp) + 5 DN offset + Gaussian noise."""
    from lensmotion.psf import PathPSF, sqrt_psf

    blurred = apply_psf(sharp, PathPSF(sqrt_psf(n_px, kind=kind)[None, :], (0.0, 0.0)))
    padded = np.pad(blurred, ((0, 0), (300, 300)), mode="symmetric")
    frequencies = np.fft.rfftfreq(padded.shape[1])
    shifted = np.fft.irfft(np.fft.rfft(padded, axis=1) * np.exp(-2j * np.pi * frequencies * shift_px),
                           n=padded.shape[1])
    noise = np.random.default_rng(seed).normal(0.0, noise_dn, sharp.shape)
    return 2.0 * shifted[:, 300:-300] + 5.0 + noise


@pytest.mark.parametrize(("n_px", "shift_px"), [(37, -12.4), (160, 33.7), (300, -80.2)])
def test_pixel_integrated_fit_recovers_n_and_shift(scene, n_px, shift_px):
    """Noisy data blurred with the pixel-integrated kernel: that kind recovers N and the vertex; 'sampled' fits worse."""
    sharp = 1500.0 * scene.background  # DN-like range
    captured = _shifted_model_capture(sharp, n_px, "pixel_integrated", shift_px, noise_dn=4.0, seed=n_px)
    fit = fit_sqrt_psf(sharp, captured, kind="pixel_integrated", **SEARCH)
    assert fit.metadata["kind"] == "pixel_integrated"
    assert abs(fit.n_px - n_px) <= 2
    assert fit.shift_px[0] == pytest.approx(shift_px, abs=0.5)
    assert fit.gain == pytest.approx(2.0, rel=0.02)
    np.testing.assert_allclose(fit.kernel.ravel(), sqrt_psf(fit.n_px, kind="pixel_integrated"), rtol=1e-12)
    # The noise is 4 DN per pixel: the right model leaves only it, the sampled model adds its vertex misfit.
    assert fit.rms_residual == pytest.approx(4.0, rel=0.05)
    sampled = fit_sqrt_psf(sharp, captured, **SEARCH)
    assert sampled.metadata["kind"] == "sampled" and sampled.rms_residual > fit.rms_residual


def test_pixel_integrated_fit_matches_the_commanded_parabola_better(scene):
    """A noise-free capture through the commanded parabola: the exact dwell model beats eq. 2's sampled taps.

    40 segments keep the piecewise-linear path close to the parabola at its vertex (within 0.1 px here).
    """
    program = designers.parabolic(0.3, 150 / G, 40)
    captured = capture_program(scene, program, noise=False).dn
    reference = capture_program(scene, designers.hold(0.3), noise=False).dn
    exact = fit_sqrt_psf(reference, captured, kind="pixel_integrated", **SEARCH)
    sampled = fit_sqrt_psf(reference, captured, **SEARCH)
    assert abs(exact.n_px - 150) <= 2
    vertex_shift_px = G * (program.design["vertex_positions"][0] - units.CENTRE_POSITION)
    # Its first tap covers [0, 1) px from the vertex: the vertex is half a pixel before the tap's centre.
    assert exact.metadata["vertex_px"] == pytest.approx(vertex_shift_px, abs=0.25)
    assert exact.shift_px[0] == pytest.approx(vertex_shift_px + 0.5, abs=0.25)
    assert sampled.metadata["vertex_px"] == sampled.shift_px[0]
    assert exact.rms_residual < 0.5 * sampled.rms_residual


def test_nonparametric_kernel_is_close_to_the_true_path_psf(scene, reference):
    program, captured = _motion_capture(scene, 178)
    fit = fit_nonparametric_psf(reference, captured, **SEARCH)
    true = program_psf(program)
    grid = np.zeros((2, 800))
    for row, (taps, origin) in enumerate([(true.profile("x"), true.origin_rc[1]),
                                          (fit.kernel.ravel(), fit.origin_rc[1])]):
        grid[row, 400 - int(origin):400 - int(origin) + taps.size] = taps
    assert np.abs(grid[0] - grid[1]).sum() < 0.2
    assert fit.kernel.min() >= 0 and fit.kernel.sum() == pytest.approx(1.0)
    assert fit.shift_px[0] == pytest.approx(true.shift_px[0], abs=1.0)
    assert fit.r_squared > 0.98


def test_y_axis_by_transposition(scene, reference):
    transposed_scene = scenes.Scene(np.ascontiguousarray(scene.background.T))
    ref_t = capture_program(transposed_scene, designers.hold(0.3), rng=1).dn
    program, captured = _motion_capture(transposed_scene, 90, axis="y")
    fit = calibrate(ref_t, captured, method="sqrt", axis="y", **SEARCH)
    assert abs(fit.n_px - 90) <= 2 and fit.shift_px[0] == 0.0
    assert fit.shift_px[1] == pytest.approx(G * (program.design["vertex_positions"][1] - 2048), abs=0.5)
    assert fit.kernel.shape == (fit.n_px, 1)
    psf = fit.to_psf()
    assert psf.kernel.sum() == pytest.approx(1.0) and float(psf.origin_rc[0]).is_integer()
    assert psf.shift_px[1] == pytest.approx(fit.centroid_shift_px[1], abs=1e-9)


def test_record_round_trip_and_bad_inputs(scene, reference):
    _, captured = _motion_capture(scene, 60)
    fit = fit_sqrt_psf(reference, captured, **SEARCH)
    again = Calibration.from_dict(fit.to_dict())
    np.testing.assert_array_equal(again.kernel, fit.kernel)
    assert again.shift_px == fit.shift_px and again.n_px == fit.n_px
    with pytest.raises(CalibrationError, match="must match"):
        fit_sqrt_psf(reference, captured[:, :-1])
    with pytest.raises(CalibrationError, match="compare"):
        fit_sqrt_psf(reference[:, :300], captured[:, :300], n_range=(2, 200), max_shift_px=100)
    with pytest.raises(CalibrationError, match="n_range"):
        fit_sqrt_psf(reference, captured, n_range=(50, 10))
    with pytest.raises(CalibrationError, match="method"):
        calibrate(reference, captured, method="blind")
    with pytest.raises(CalibrationError, match="flat"):
        fit_sqrt_psf(reference, np.ones_like(captured), **SEARCH)
    with pytest.raises(CalibrationError, match="kind"):
        fit_sqrt_psf(reference, captured, kind="integrated", **SEARCH)


def test_cli_names_the_vertex_and_the_centroid_shift(scene, tmp_path, capsys):
    """`calibrate --json` gives vertex_shift_px (sqrt only) and centroid_shift_px (both) beside shift_px, whose
    meaning follows the method; the centroid of the 1/sqrt model is its vertex plus sum((i - 1) B(i))."""
    import json

    from lensmotion.cli import main
    from lensmotion.image_io import write_image

    sharp = 1500.0 * scene.background
    captured = _shifted_model_capture(sharp, 90, "sampled", 20.3, noise_dn=1.0, seed=4)
    write_image(tmp_path / "ref.tif", sharp.astype(np.float32))
    write_image(tmp_path / "cap.tif", captured.astype(np.float32))
    common = ["calibrate", "--reference", str(tmp_path / "ref.tif"), "--capture", str(tmp_path / "cap.tif"),
              "--n-range", "2,300", "--max-shift-px", "100", "--no-store"]
    assert main([*common, "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert fit["vertex_shift_px"] == fit["shift_px"] and fit["vertex_shift_px"][0] == pytest.approx(20.3, abs=0.2)
    taps = sqrt_psf(fit["n_px"])
    assert fit["centroid_shift_px"][0] == pytest.approx(fit["vertex_shift_px"][0] + np.sum(np.arange(taps.size) * taps),
                                                        abs=1e-9)
    assert fit["centroid_shift_px"][1] == 0.0
    assert main(common) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert f"vertex shift ({fit['vertex_shift_px'][0]:.2f}, 0.00) px" in line
    assert f"centroid shift ({fit['centroid_shift_px'][0]:.2f}, 0.00) px" in line
    assert main([*common, "--method", "nonparametric", "--json"]) == 0
    free = json.loads(capsys.readouterr().out)
    assert free["vertex_shift_px"] is None and free["centroid_shift_px"] == free["shift_px"]
    assert free["centroid_shift_px"][0] == pytest.approx(fit["centroid_shift_px"][0], abs=1.0)
    assert main([*common, "--method", "nonparametric"]) == 0
    assert "vertex shift" not in capsys.readouterr().out


def test_vertex_shift_of_the_pixel_integrated_kind_is_half_a_pixel_before_its_first_tap(scene):
    sharp = 1500.0 * scene.background
    captured = _shifted_model_capture(sharp, 60, "pixel_integrated", -15.6, noise_dn=1.0, seed=5)
    fit = fit_sqrt_psf(sharp, captured, kind="pixel_integrated", **SEARCH)
    assert fit.vertex_shift_px == (fit.shift_px[0] - 0.5, 0.0)
    assert Calibration.from_dict(fit.to_dict()).vertex_shift_px == fit.vertex_shift_px


def test_cli_capture_then_calibrate_stores_in_the_database(tmp_path, capsys, cli_still_pair):
    import json

    from lensmotion.calibration_db import CalibrationDB
    from lensmotion.cli import main

    program = designers.parabolic(0.3, 100 / G, 14)
    cli_still_pair(program, (48, 1000), "--json")
    captured = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert captured["shape"] == [48, 1000]
    db_path = tmp_path / "cal.sqlite"
    assert main(["calibrate", "--reference", str(tmp_path / "ref.tif"), "--capture", str(tmp_path / "cap.tif"),
                 "--db", str(db_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert abs(summary["n_px"] - 100) <= 2 and summary["stored_id"] == 1
    with CalibrationDB(db_path) as db:
        from lensmotion.calibration_db import CalibrationKey

        stored = db.find(CalibrationKey.from_program(program, units.Optics()))
    assert stored is not None and stored.n_px == summary["n_px"]
    assert stored.metadata["sources"]["capture"]["sha256"]
    (tmp_path / "bad.tif").write_bytes(b"not a tiff")
    assert main(["calibrate", "--reference", str(tmp_path / "bad.tif"), "--capture", str(tmp_path / "cap.tif"),
                 "--no-store"]) == 2
    assert "cannot read image" in capsys.readouterr().err
    assert main(["calibrate", "--reference", str(tmp_path / "ref.tif"), "--capture", str(tmp_path / "cap.tif"),
                 "--db", str(tmp_path / "bad.tif")]) == 2
    assert "bad.tif" in capsys.readouterr().err


def test_sidecars_as_capture_and_shoot_write_them_pass_the_check(tmp_path):
    from lensmotion.cli.calibrate import check_sidecar, key_for, moving_layers

    program = designers.parabolic(0.3, 100 / G, 14)
    shot = {"kind": "lensmotion-shot", "program": program.to_dict(), "optics": units.Optics().to_dict(),
            "camera": {"exposure_s": 0.3}}
    assert check_sidecar(tmp_path / "shot.tif", shot) is shot
    key, again = key_for(None, shot)
    assert again == program and key.px_per_position == units.Optics().px_per_position
    scene = scenes.Scene(np.ones((8, 8)), (scenes.Layer(np.ones((8, 8)), np.ones((8, 8)), (30.0, 0.0), "car"),
                                            scenes.Layer(np.ones((8, 8)), np.ones((8, 8)), (0.0, 0.0), "post")))
    captured = {"scene": scene.describe(), "program": program.to_dict()}
    assert check_sidecar(tmp_path / "cap.tif", captured) is captured
    assert moving_layers(captured) == ["car"]
    assert moving_layers({"scene": []}) == [] and check_sidecar(tmp_path / "other.tif", {"note": 1}) == {"note": 1}
