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
    assert status == 1 and "poor fit" in err, "motion along x fitted as y"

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


def test_a_poor_fit_is_refused_and_never_preferred(pair, capsys, tmp_path):
    db = tmp_path / "cal.sqlite"
    swapped = ("calibrate", "--reference", pair / "cap.tif", "--capture", pair / "ref.tif", "--db", db,
               "--key-from", pair / "mi.json", "--json")
    status, out, err = run(capsys, *swapped)
    assert status == 1 and "poor fit" in err and "nothing stored" in err and "looks swapped" in err
    assert json.loads(out)["stored_id"] is None and json.loads(out)["problems"]
    assert not db.exists(), "a refused fit stores nothing (and creates no database)"

    status, out, err = run(capsys, *swapped, "--accept-poor-fit")
    assert status == 0 and "stored because of --accept-poor-fit" in err
    assert "created the calibration database" in err and str(db) in err
    poor_id = json.loads(out)["stored_id"]
    status, out, err = run(capsys, "calibrate", "--reference", pair / "ref.tif", "--capture", pair / "cap.tif",
                           "--db", db, "--json")
    assert status == 0 and "created" not in err, "the database is announced only when it is created"
    good = json.loads(out)
    status, out, err = run(capsys, *swapped, "--accept-poor-fit")
    newest_poor_id = json.loads(out)["stored_id"]
    assert newest_poor_id > good["stored_id"]

    status, out, err = run(capsys, "deblur", pair / "cap.tif", "--calibration", "auto", "--db", db,
                           "--out", tmp_path / "d.tif", "--json")
    assert status == 0 and json.loads(out)["psf"]["id"] == good["stored_id"], "the best fit, not the newest"
    assert f"using calibration {good['stored_id']}" in err and "the best of 3" in err

    status, out, _ = run(capsys, "calibrations", "--db", db, "--json")
    problems = {row["id"]: row["problems"] for row in json.loads(out)["calibrations"]}
    assert problems[good["stored_id"]] == [] and problems[poor_id] and problems[newest_poor_id]
    status, out, _ = run(capsys, "calibrations", "--db", db, "--prune", "--dry-run", "--json")
    assert json.loads(out)["deleted"] == [poor_id, newest_poor_id]
    status, out, _ = run(capsys, "calibrations", "--db", db, "--json")
    assert len(json.loads(out)["calibrations"]) == 3, "a dry run deletes nothing"
    status, _, err = run(capsys, "calibrations", "--db", db, "--delete", poor_id, "999")
    assert status == 2 and "no calibration with id 999" in err and "nothing deleted" in err
    status, out, _ = run(capsys, "calibrations", "--db", db, "--delete", poor_id)
    assert status == 0 and "deleted 1 calibration" in out
    status, out, _ = run(capsys, "calibrations", "--db", db, "--prune", "--json")
    assert json.loads(out)["deleted"] == [newest_poor_id]
    status, out, _ = run(capsys, "calibrations", "--db", db, "--json")
    assert [row["id"] for row in json.loads(out)["calibrations"]] == [good["stored_id"]]


def test_calibrate_db_in_a_missing_folder_is_refused(pair, capsys, tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    status, _, err = run(capsys, "calibrate", "--reference", pair / "ref.tif", "--capture", pair / "cap.tif",
                         "--db", tmp_path / "nodir" / "cal.sqlite")
    assert status == 2 and "folder" in err and "does not exist" in err
    assert not (tmp_path / "nodir").exists(), "like --out and --save, --db never creates folders"
    kept = list(work.glob("cal.unstored-*.json"))
    assert len(kept) == 1 and kept[0].name in err, "the fit that could not be stored is kept in the working folder"


def test_a_colour_background_captures_like_its_greyscale_twin(pair, capsys, tmp_path):
    import imageio.v3 as iio

    grey = (np.random.default_rng(4).random((64, 96)) * 200).astype(np.uint8)
    iio.imwrite(tmp_path / "rgb.png", np.stack([grey] * 3, axis=-1))
    iio.imwrite(tmp_path / "grey.png", grey)
    frames = {}
    for name in ("rgb", "grey"):
        status, out, err = run(capsys, "capture", "--background", tmp_path / f"{name}.png", "--program",
                               pair / "hold.json", "--no-noise", "--out", tmp_path / f"{name}.tif", "--json")
        assert status == 0
        assert json.loads(out)["saturated_fraction"] == 0.0
        frames[name] = read_image(tmp_path / f"{name}.tif")[0]
        assert ("Rec. 709 luminance" in err) == (name == "rgb")
    np.testing.assert_array_equal(frames["rgb"], frames["grey"])
