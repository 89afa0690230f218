"""Tests of the ``lensmotion deblur`` sub-command (parser built from the deblur module alone)."""

import argparse
import json

import numpy as np
import pytest
from scipy.ndimage import convolve1d

from lensmotion.cli import CliError, deblur
from lensmotion.image_io import read_image, write_image
from lensmotion.psf import sqrt_psf
from lensmotion.restoration import richardson_lucy, wiener


def run(argv):
    parser = argparse.ArgumentParser(prog="lensmotion")
    deblur.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["deblur", *argv])
    return args.handler(args)


@pytest.fixture
def blurred_file(tmp_path):
    scene = np.random.default_rng(0).random((40, 96)).astype(np.float32) + 0.1
    blurred = convolve1d(scene, sqrt_psf(15), axis=1, mode="reflect")
    path = tmp_path / "blurred.tif"
    write_image(path, blurred, metadata={"capture": {"exposure_s": 0.3, "displacement_positions": 84}})
    return path, blurred


def test_deblur_with_generated_psf_matches_library_and_records_metadata(tmp_path, blurred_file, capsys):
    path, blurred = blurred_file
    out = tmp_path / "sharp.tif"
    assert run([str(path), "--out", str(out), "--psf-length", "15", "--iterations", "7", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    image, metadata = read_image(out)
    np.testing.assert_allclose(image, richardson_lucy(blurred, sqrt_psf(15), 7), rtol=1e-6, atol=1e-7)
    assert metadata["capture"] == {"exposure_s": 0.3, "displacement_positions": 84}
    assert metadata["deblur"]["method"] == "rl" and metadata["deblur"]["iterations"] == 7
    assert metadata["deblur"]["psf"] == {"source": "sqrt_psf", "length_px": 15, "axis": "x", "shape": [1, 15]}
    assert report["output"] == str(out.resolve()) and report["boundary"] == "valid"


@pytest.mark.parametrize("suffix", [".npy", ".json", ".tif"])
def test_psf_files_and_vertical_axis(tmp_path, suffix):
    kernel = sqrt_psf(9)
    scene = np.random.default_rng(1).random((64, 32)) + 0.1
    blurred = convolve1d(scene, kernel, axis=0, mode="reflect").astype(np.float32)
    write_image(tmp_path / "in.tif", blurred)
    psf_path = tmp_path / f"psf{suffix}"
    if suffix == ".npy":
        np.save(psf_path, kernel)
    elif suffix == ".json":
        psf_path.write_text(json.dumps({"kernel": kernel.tolist()}))
    else:
        write_image(psf_path, kernel[np.newaxis, :].astype(np.float32))
    axis = [] if suffix == ".tif" else ["--axis", "y"]
    run([str(tmp_path / "in.tif"), "--out", str(tmp_path / "out.tif"), "--psf", str(psf_path),
         "--iterations", "5", *axis])
    expected_psf = kernel[:, np.newaxis] if axis else kernel[np.newaxis, :]
    np.testing.assert_allclose(read_image(tmp_path / "out.tif")[0],
                               richardson_lucy(blurred, expected_psf, 5), rtol=1e-5, atol=1e-6)


def test_png_output_needs_explicit_dtype(tmp_path, blurred_file):
    path, blurred = blurred_file
    with pytest.raises(ValueError, match="PNG cannot store float32"):
        run([str(path), "--out", str(tmp_path / "o.png"), "--psf-length", "15"])
    scaled = tmp_path / "scaled.tif"
    write_image(scaled, blurred * 1000)
    run([str(scaled), "--out", str(tmp_path / "o.png"), "--psf-length", "15", "--iterations", "4",
         "--dtype", "uint16"])
    expected = np.rint(richardson_lucy(blurred * 1000, sqrt_psf(15), 4))
    np.testing.assert_allclose(read_image(tmp_path / "o.png")[0], expected, atol=1)


def test_wiener_method_matches_library(tmp_path, blurred_file):
    path, blurred = blurred_file
    run([str(path), "--out", str(tmp_path / "w.tif"), "--psf-length", "15", "--method", "wiener",
         "--balance", "0.02"])
    image, metadata = read_image(tmp_path / "w.tif")
    np.testing.assert_allclose(image, wiener(blurred, sqrt_psf(15), 0.02), rtol=1e-6, atol=1e-7)
    assert metadata["deblur"]["boundary"] == "reflect" and metadata["deblur"]["balance"] == 0.02


def test_tv_method_runs_and_records_weight(tmp_path, blurred_file):
    path, _ = blurred_file
    run([str(path), "--out", str(tmp_path / "tv.tif"), "--psf-length", "15", "--method", "tv",
         "--iterations", "3", "--regularization", "0.004"])
    assert read_image(tmp_path / "tv.tif")[1]["deblur"]["regularization"] == 0.004


def test_user_errors_are_clear(tmp_path, blurred_file):
    path, _ = blurred_file
    (tmp_path / "psf.txt").write_text("1 2 3")
    with pytest.raises(CliError, match="unknown PSF file type"):
        run([str(path), "--out", str(tmp_path / "o.tif"), "--psf", str(tmp_path / "psf.txt")])
    (tmp_path / "psf.json").write_text('{"taps": [1, 2]}')
    with pytest.raises(CliError, match="'kernel' list"):
        run([str(path), "--out", str(tmp_path / "o.tif"), "--psf", str(tmp_path / "psf.json")])
    with pytest.raises(CliError, match="no closed-form Wiener"):
        run([str(path), "--out", str(tmp_path / "o.tif"), "--psf-length", "5", "--method", "wiener",
             "--boundary", "valid"])
    with pytest.raises(CliError, match="--iterations"):
        run([str(path), "--out", str(tmp_path / "o.tif"), "--psf-length", "5", "--iterations", "0"])
    assert not (tmp_path / "o.tif").exists()


def test_a_broken_sidecar_only_warns_when_no_metadata_is_needed(tmp_path, blurred_file, capsys):
    path, blurred = blurred_file
    (tmp_path / "blurred.tif.json").write_text("{broken", encoding="utf-8")
    out = tmp_path / "sharp.tif"
    assert run([str(path), "--out", str(out), "--psf-length", "15", "--iterations", "3"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "not valid JSON" in err and "ignored" in err
    image, metadata = read_image(out)
    np.testing.assert_allclose(image, richardson_lucy(blurred, sqrt_psf(15), 3), rtol=1e-6, atol=1e-7)
    assert "capture" not in metadata and metadata["deblur"]["psf"]["length_px"] == 15
    with pytest.raises(ValueError, match="not valid JSON"):
        run([str(path), "--out", str(tmp_path / "auto.tif"), "--calibration", "auto",
             "--db", str(tmp_path / "none.sqlite")])
    assert not (tmp_path / "auto.tif").exists()


def test_a_colour_input_is_deblurred_as_its_luminance(tmp_path, capsys):
    import tifffile

    grey = (np.random.default_rng(1).random((30, 64)) * 4000).astype(np.uint16)
    tifffile.imwrite(tmp_path / "rgb.tif", np.stack([grey] * 3, axis=-1), photometric="rgb")
    write_image(tmp_path / "grey.tif", grey)
    for name in ("rgb", "grey"):
        assert run([str(tmp_path / f"{name}.tif"), "--out", str(tmp_path / f"{name}-out.tif"), "--psf-length", "9",
                    "--iterations", "3"]) == 0
    assert "Rec. 709 luminance" in capsys.readouterr().err
    np.testing.assert_array_equal(read_image(tmp_path / "rgb-out.tif")[0], read_image(tmp_path / "grey-out.tif")[0])


@pytest.mark.parametrize("options, message", [
    (["--method", "tv"], "--device cuda goes with --method rl"),
    (["--stop", "discrepancy"], "--stop discrepancy runs on the cpu"),
    (["--tol", "0.001"], "drop tol=0.001"),
])
def test_deblur_on_a_device_refuses_what_it_lacks(tmp_path, blurred_file, monkeypatch, options, message):
    from lensmotion import gpu

    # numpy stands in for CuPy, so that the refusals after the device check are reached on any machine
    monkeypatch.setattr(gpu, "array_module", lambda device: np)
    path, _ = blurred_file
    with pytest.raises(CliError, match=message):
        run([str(path), "--out", str(tmp_path / "out.tif"), "--psf-length", "15", "--device", "cuda", *options])
    assert not (tmp_path / "out.tif").exists()


def test_deblur_on_a_device_writes_the_device_result_and_says_so(tmp_path, blurred_file, monkeypatch):
    from lensmotion import gpu

    monkeypatch.setattr(gpu, "array_module", lambda device: np)
    path, blurred = blurred_file
    out = tmp_path / "out.tif"
    assert run([str(path), "--out", str(out), "--psf-length", "15", "--iterations", "6", "--device", "cuda"]) == 0
    image, metadata = read_image(out)
    np.testing.assert_array_equal(image, gpu.richardson_lucy_on_device(blurred, sqrt_psf(15), 6, device="cpu"))
    assert metadata["deblur"]["device"] == "cuda" and metadata["deblur"]["stop"] == "iterations"
