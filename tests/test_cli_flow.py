"""The user's file workflow through the CLI: design, capture, calibrate into the database, deblur from it."""

import json

import numpy as np
import pytest

from lensmotion.cli import main
from lensmotion.image_io import read_image


def run(capsys, *argv):
    status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("flow")
    assert main(["design", "parabolic", "--exposure-s", "0.3", "--displacement", "250", "--segments", "14",
                 "--save", str(folder / "mi.json"), "--json"]) == 0
    assert main(["design", "hold", "--exposure-s", "0.3", "--save", str(folder / "hold.json"), "--json"]) == 0
    for name, program, seed in (("ref", "hold", 1), ("cap", "mi", 2)):
        assert main(["capture", "--scene", "bar", "--shape", "200,600", "--program", str(folder / f"{program}.json"),
                     "--path", "ideal", "--seed", str(seed), "--out", str(folder / f"{name}.tif"), "--json"]) == 0
    return folder


def test_calibrate_then_deblur_with_the_stored_calibration(pair, capsys):
    db = pair / "cal.sqlite"
    status, out, _ = run(capsys, "calibrate", "--reference", pair / "ref.tif", "--capture", pair / "cap.tif",
                         "--db", db, "--json")
    assert status == 0
    calibration = json.loads(out)
    assert abs(calibration["n_px"] - 0.178 * 250) <= 2
    status, out, _ = run(capsys, "calibrations", "--db", db, "--json")
    listing = json.loads(out)["calibrations"]
    assert [row["id"] for row in listing] == [calibration["stored_id"]]
    assert listing[0]["key"]["displacement_positions"] == 250

    for selector in ("auto", str(calibration["stored_id"])):
        status, out, _ = run(capsys, "deblur", pair / "cap.tif", "--calibration", selector, "--db", db,
                             "--out", pair / f"deblurred-{selector}.tif", "--iterations", "30", "--json")
        assert status == 0
        assert json.loads(out)["psf"]["n_px"] == calibration["n_px"]

    reference, _ = read_image(pair / "ref.tif")
    captured, _ = read_image(pair / "cap.tif")
    deblurred, metadata = read_image(pair / "deblurred-auto.tif")
    assert metadata["deblur"]["psf"]["source"] == "calibration"
    inner = np.s_[:, 80:-80]
    error_before = np.abs(captured[inner].astype(float) - reference[inner]).mean()
    error_after = np.abs(deblurred[inner] - reference[inner]).mean()
    assert error_after < 0.6 * error_before, "deblurring with the stored PSF (and its shift) approaches the reference"


def test_deblur_names_a_missing_calibration(pair, capsys):
    missing = pair / "missing.sqlite"
    status, _, err = run(capsys, "deblur", pair / "cap.tif", "--calibration", "auto", "--db", missing, "--out",
                         pair / "x.tif")
    assert status == 2 and "no such calibration database" in err
    assert not missing.exists(), "a lookup does not create a database"
    db = pair / "one.sqlite"
    assert main(["calibrate", "--reference", str(pair / "ref.tif"), "--capture", str(pair / "cap.tif"), "--db", str(db),
                 "--json"]) == 0
    capsys.readouterr()
    status, _, err = run(capsys, "deblur", pair / "cap.tif", "--calibration", "7", "--db", db, "--out", pair / "x.tif")
    assert status == 2 and "no calibration with id 7" in err
    status, _, err = run(capsys, "deblur", pair / "cap.tif", "--calibration", "auto", "--key-from", pair / "hold.json",
                         "--db", db, "--out", pair / "x.tif")
    assert status == 2 and "no calibration in" in err
    status, _, err = run(capsys, "deblur", pair / "cap.tif", "--calibration", "latest", "--db", db, "--out",
                         pair / "x.tif")
    assert status == 2 and "id or 'auto'" in err
    assert not (pair / "x.tif").exists()


def test_capture_static_holds_every_layer_still(pair, capsys):
    status, out, _ = run(capsys, "capture", "--scene", "head", "--shape", "120,240", "--static", "--program",
                         pair / "mi.json", "--no-noise", "--out", pair / "static.tif", "--json")
    assert status == 0
    kernels = json.loads(out)["kernels"]
    assert kernels["head"] == kernels["background"], "a still head shares the background's PSF"
    status, out, _ = run(capsys, "capture", "--scene", "head", "--shape", "120,240", "--program", pair / "mi.json",
                         "--no-noise", "--out", pair / "moving.tif", "--json")
    assert json.loads(out)["kernels"]["head"]["shape"] != kernels["background"]["shape"]
    _, metadata = read_image(pair / "static.tif")
    assert metadata["scene"]["builtin"]["static"] is True


def test_calibrate_warns_about_moving_layers_and_poor_fits(pair, capsys):
    for name, program in (("moving-ref", "hold"), ("moving-cap", "mi")):
        assert main(["capture", "--scene", "head", "--shape", "160,480", "--program", str(pair / f"{program}.json"),
                     "--seed", "3", "--out", str(pair / f"{name}.tif"), "--json"]) == 0
    capsys.readouterr()
    status, _, err = run(capsys, "calibrate", "--reference", pair / "moving-ref.tif", "--capture", pair / "moving-cap.tif",
                         "--no-store")
    assert status == 0
    assert "moving layers (head)" in err and "capture --static" in err

    status, _, err = run(capsys, "calibrate", "--reference", pair / "ref.tif", "--capture", pair / "cap.tif",
                         "--axis", "y", "--no-store")
    assert status == 0 and "poor fit" in err, "motion along x fitted as y"

    status, _, err = run(capsys, "calibrate", "--reference", pair / "ref.tif", "--capture", pair / "cap.tif", "--no-store")
    assert status == 0 and "warning" not in err


def test_capture_takes_object_velocities_through_the_optics(pair, capsys):
    status, out, _ = run(capsys, "capture", "--scene", "head", "--shape", "120,240", "--velocity-m-per-s", "0.1,0",
                         "--focal-length-mm", "100", "--subject-distance-m", "3.1", "--program", pair / "mi.json",
                         "--no-noise", "--out", pair / "mps.tif", "--json")
    assert status == 0
    _, metadata = read_image(pair / "mps.tif")
    expected_px_per_s = 0.1 * (0.1 / (3.1 - 0.1)) / 7.4e-6
    assert metadata["scene"]["layers"][0]["velocity_px_per_s"][0] == pytest.approx(expected_px_per_s)
    status, _, err = run(capsys, "capture", "--scene", "head", "--shape", "120,240", "--velocity-px-per-s", "1,0",
                         "--velocity-px-per-s", "2,0", "--program", pair / "mi.json", "--out", pair / "bad.tif")
    assert status == 2 and "1 moving layer(s), got 2 velocities" in err
