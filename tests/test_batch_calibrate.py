"""Batches of calibrations: --pairs from a CSV or a folder, local pool against Dask, skip and resume, bad pairs."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from lensmotion import designers, pairs, scenes, units
from lensmotion.calibration_db import CalibrationDB
from lensmotion.capture import apply_psf
from lensmotion.cli import main
from lensmotion.image_io import write_image
from lensmotion.psf import PathPSF, sqrt_psf

G = units.DEFAULT_PX_PER_POSITION


def make_pairs(folder, lengths_px, shape=(64, 480), seed=0, layout="csv"):
    """One shared reference and one capture per N in ``lengths_px`` (``2 (B_N * sharp) + 5 + noise``).

    Each capture's sidecar records a parabolic program of that N, which keys its calibration. ``layout`` 'csv'
    writes ``pairs.csv`` beside a ``img/`` folder; 'folder' writes ``NAME_reference.tif`` / ``NAME_capture.tif``.
    Returns the pairs list (the CSV or the folder).
    """
    folder.mkdir(parents=True, exist_ok=True)
    sharp = 1500.0 * scenes.head_scene(shape=(shape[0] * 4, shape[1])).background[: shape[0]]
    rng = np.random.default_rng(seed)
    images = folder / ("img" if layout == "csv" else "pairs")
    images.mkdir(exist_ok=True)
    rows = ["reference,capture"]
    for index, n_px in enumerate(lengths_px):
        program = designers.parabolic(0.3, n_px / G, 6)
        blurred = apply_psf(sharp, PathPSF(sqrt_psf(n_px)[None, :], (0.0, 0.0)))
        capture = (2.0 * blurred + 5.0 + rng.normal(0.0, 2.0, shape)).astype(np.float32)
        if layout == "csv":
            reference_path, capture_path = images / "still.tif", images / f"cap{index:03d}.tif"
        else:
            reference_path, capture_path = images / f"p{index:03d}_reference.tif", images / f"p{index:03d}_capture.tif"
        if not reference_path.exists():
            write_image(reference_path, sharp.astype(np.float32), metadata={"program": designers.hold(0.3).to_dict()})
        write_image(capture_path, capture, metadata={"program": program.to_dict()})
        rows.append(f"img/{reference_path.name},img/{capture_path.name}")
    if layout == "csv":
        (folder / "pairs.csv").write_text("\n".join(rows) + "\n")
        return folder / "pairs.csv"
    return images


def manifest_entries(path):
    return {os.path.basename(entry["capture"]): entry for entry in json.loads(path.read_text())["items"]}


def stored(db_path):
    """Every stored calibration's figures and kernel bytes, by capture file name."""
    with CalibrationDB(db_path) as db:
        records = [db.get(row["id"]) for row in db.list()]
    return {os.path.basename(record.metadata["sources"]["capture"]["path"]):
            (record.n_px, record.shift_px, record.gain, record.offset, record.r_squared, record.kernel.tobytes())
            for record in records}


LENGTHS = [20 + 3 * index for index in range(12)]


def test_pairs_on_a_local_pool_and_on_a_dask_scheduler_fit_the_same_and_find_each_n(tmp_path, capsys):
    distributed = pytest.importorskip("distributed", reason="the Dask comparison needs distributed (test extra)")
    listing = make_pairs(tmp_path / "session", LENGTHS)
    local_db, dask_db = tmp_path / "local.sqlite", tmp_path / "dask.sqlite"
    assert main(["calibrate", "--pairs", str(listing), "--db", str(local_db), "--workers", "2",
                 "--n-range", "2,120"]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://",
                                  dashboard_address=None) as cluster:
        assert main(["calibrate", "--pairs", str(listing), "--db", str(dask_db), "--scheduler",
                     cluster.scheduler_address, "--manifest", str(tmp_path / "dask.json"), "--n-range", "2,120"]) == 0
    err = capsys.readouterr().err
    assert "12 pairs from" in err and "on 2 worker processes" in err and "12 done, 0 skipped, 0 failed" in err
    local, dask = stored(local_db), stored(dask_db)
    assert len(local) == len(LENGTHS) and local == dask, "the same fits, kernels byte for byte, either way"
    for index, n_px in enumerate(LENGTHS):
        assert local[f"cap{index:03d}.tif"][0] == n_px, "each pair's own N, from its own capture"
    entries = manifest_entries(listing.with_name("pairs.manifest.json"))
    assert {entry["status"] for entry in entries.values()} == {"done"}
    assert [entries[f"cap{index:03d}.tif"]["n_px"] for index in range(len(LENGTHS))] == LENGTHS
    assert all(entry["calibration"] is not None and entry["r_squared"] > 0.95 and entry["time_s"] > 0
               for entry in entries.values())
    with CalibrationDB(local_db) as db:
        keys = {json.dumps(record.metadata["key"], sort_keys=True) for record in map(db.get, range(1, 13))}
    assert len(keys) == len(LENGTHS), "each calibration is stored under its capture's own program"


def test_a_second_run_skips_stored_pairs_and_force_refits_them(tmp_path, capsys):
    listing = make_pairs(tmp_path / "s", LENGTHS[:3], layout="folder")
    db_path = tmp_path / "cal.sqlite"
    command = ["calibrate", "--pairs", str(listing), "--db", str(db_path), "--workers", "1", "--n-range", "2,120"]
    assert main(command) == 0
    first = manifest_entries(listing / pairs.FOLDER_MANIFEST_NAME)
    (listing / pairs.FOLDER_MANIFEST_NAME).unlink()  # the database alone says what is calibrated
    assert main(command) == 0
    assert "0 done, 3 skipped, 0 failed" in capsys.readouterr().err
    second = manifest_entries(listing / pairs.FOLDER_MANIFEST_NAME)
    for name, entry in second.items():
        assert entry["status"] == "skipped" and entry["calibration"] == first[name]["calibration"]
        assert entry["n_px"] == first[name]["n_px"] and entry["r_squared"] == first[name]["r_squared"]
    assert len(stored(db_path)) == 3
    assert main([*command, "--axis", "x", "--method", "nonparametric"]) == 0, "another method is another fit"
    assert main([*command, "--force"]) == 0
    assert "3 done, 0 skipped" in capsys.readouterr().err
    with CalibrationDB(db_path) as db:
        assert len(db.list()) == 9


def test_ctrl_c_halfway_keeps_stored_fits_and_a_rerun_fits_only_the_rest(tmp_path, interrupt_halfway):
    lengths = [20 + (index % 10) * 4 for index in range(40)]
    listing = make_pairs(tmp_path / "big", lengths, shape=(200, 1600))
    db_path = tmp_path / "cal.sqlite"
    manifest = listing.with_name("pairs.manifest.json")
    command = [sys.executable, "-m", "lensmotion", "calibrate", "--pairs", str(listing), "--db", str(db_path),
               "--workers", "2", "--method", "nonparametric", "--n-range", "2,200"]
    returncode, err = interrupt_halfway(
        command, lambda: sum(entry["status"] == "done" for entry in manifest_entries(manifest).values()),
        len(lengths))
    assert returncode == 130, err
    first = manifest_entries(manifest)
    finished = {name for name, entry in first.items() if entry["status"] == "done"}
    assert {entry["status"] for entry in first.values()} == {"done", "pending"}
    with sqlite3.connect(db_path) as connection:
        assert connection.execute("SELECT COUNT(*) FROM calibrations").fetchone()[0] == len(finished), \
            "the manifest's done items are exactly the stored ones"
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{len(lengths) - len(finished)} done, {len(finished)} skipped, 0 failed" in rerun.stderr
    second = manifest_entries(manifest)
    assert all(second[name]["status"] == "skipped" and second[name]["calibration"] == first[name]["calibration"]
               for name in finished)
    assert len(stored(db_path)) == len(lengths), "every capture calibrated once: nothing fitted twice"


def test_bad_pairs_fail_alone_and_the_exit_status_counts_them(tmp_path, capsys):
    listing = make_pairs(tmp_path / "s", LENGTHS[:3])
    images = listing.parent / "img"
    (images / "broken.tif").write_bytes(b"II*\x00" + b"\x00" * 20)
    write_image(images / "small.tif", np.ones((10, 10), np.float32))
    with listing.open("a") as rows:
        rows.write("img/still.tif,img/broken.tif\n")
        rows.write("img/still.tif,img/small.tif\n")
        rows.write("img/gone.tif,img/cap000.tif.json\n")
        rows.write("img/cap001.tif,img/still.tif\n")  # swapped: the still image as the capture fits no blur
    db_path = tmp_path / "cal.sqlite"
    assert main(["calibrate", "--pairs", str(listing), "--db", str(db_path), "--workers", "2",
                 "--n-range", "2,120"]) == 4
    err = capsys.readouterr().err
    entries = manifest_entries(listing.with_name("pairs.manifest.json"))
    assert all(entries[f"cap{index:03d}.tif"]["status"] == "done" for index in range(3))
    assert "broken.tif" in entries["broken.tif"]["error"]
    assert "64x480" in entries["small.tif"]["error"] and "10x10" in entries["small.tif"]["error"]
    assert "gone.tif: no such file" in entries["cap000.tif.json"]["error"]
    assert entries["still.tif"]["error"].startswith("poor fit") and entries["still.tif"]["problems"]
    assert entries["still.tif"]["n_px"] is not None, "a refused fit still records its figures"
    assert "3 done, 0 skipped, 4 failed" in err and "pairs.csv line 8" in err
    assert len(stored(db_path)) == 3, "failed and refused pairs store nothing"


@pytest.mark.parametrize(("text", "message"), [
    ("reference\nimg/a.tif\n", "no capture column"),
    ("reference,capture,speed\na,b,1\n", "unknown column 'speed'"),
    ("reference,capture\na,\n", "line 2: the capture cell is blank"),
    ("reference,capture,axis\na,b,z\n", "line 2: axis must be x or y, got 'z'"),
    ("reference,capture\na,b\nc,b\n", "line 3: b is listed already on line 2"),
    ("reference,capture\na,b,c\n", "line 2: 3 cells, but the header names 2 columns"),
    ("# only a comment\n", "no header and no pairs"),
    ("reference,capture\n", "the header has no pairs below it"),
])
def test_a_malformed_pairs_csv_is_refused_naming_the_line(tmp_path, capsys, text, message):
    listing = tmp_path / "pairs.csv"
    listing.write_text(text)
    assert main(["calibrate", "--pairs", str(listing), "--db", str(tmp_path / "cal.sqlite")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "cal.sqlite").exists() and not (tmp_path / "pairs.manifest.json").exists()


def test_the_csv_sets_each_pairs_axis_and_program_and_blank_rows_and_comments_are_skipped(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps(designers.parabolic(0.3, 250, 6, axis="y").to_dict()))
    (tmp_path / "pairs.csv").write_text("# session 12\nCapture,Reference,axis,key_from\n\n"
                                        "c.tif,r.tif,y,p.json\n d.tif , r.tif ,,\n")
    first, second = pairs.read_pairs_csv(tmp_path / "pairs.csv")
    assert (first.capture, first.reference, first.axis, first.key_from) == (
        tmp_path / "c.tif", tmp_path / "r.tif", "y", tmp_path / "p.json")
    assert (second.capture, second.axis, second.key_from) == (tmp_path / "d.tif", None, None)
    assert first.where == "pairs.csv line 4"


def test_a_folder_of_pairs_needs_both_halves_of_each(tmp_path, capsys):
    folder = tmp_path / "f"
    folder.mkdir()
    write_image(folder / "a_reference.tif", np.ones((8, 8), np.float32))
    write_image(folder / "notes_reference.txt.png", np.ones((8, 8), np.uint8))
    assert main(["calibrate", "--pairs", str(folder), "--db", str(tmp_path / "cal.sqlite")]) == 2
    assert "a_reference.tif has no a_capture.tif" in capsys.readouterr().err
    (folder / "a_reference.tif").unlink()
    (folder / "notes_reference.txt.png").unlink()
    assert main(["calibrate", "--pairs", str(folder)]) == 2
    assert "no pairs; a folder of pairs holds NAME_reference.tif" in capsys.readouterr().err


def test_batch_options_go_with_pairs_and_pairs_exclude_a_single_pair(tmp_path, capsys):
    listing = make_pairs(tmp_path / "s", LENGTHS[:1])
    assert main(["calibrate", "--pairs", str(listing), "--reference", str(listing)]) == 2
    assert "leave out --reference and --capture" in capsys.readouterr().err
    assert main(["calibrate", "--reference", "a.tif", "--capture", "b.tif", "--workers", "2"]) == 2
    assert "--workers goes with --pairs" in capsys.readouterr().err
    assert main(["calibrate", "--capture", "b.tif"]) == 2
    assert "--reference STILL --capture MOVING" in capsys.readouterr().err
    assert main(["calibrate", "--pairs", str(listing), "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err
    assert main(["calibrate", "--pairs", str(tmp_path / "nowhere.csv")]) == 2
    assert "no such pairs list" in capsys.readouterr().err
    assert main(["calibrate", "--pairs", str(listing), "--manifest", str(tmp_path / "no" / "m.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_no_store_fits_every_pair_and_json_prints_the_entries(tmp_path, capsys):
    listing = make_pairs(tmp_path / "s", LENGTHS[:2])
    assert main(["calibrate", "--pairs", str(listing), "--no-store", "--json", "--workers", "1",
                 "--n-range", "2,120", "--db", str(tmp_path / "cal.sqlite")]) == 0
    document = json.loads(capsys.readouterr().out)
    assert [entry["n_px"] for entry in document["items"]] == LENGTHS[:2]
    assert all(entry["calibration"] is None and entry["status"] == "done" for entry in document["items"])
    assert not (tmp_path / "cal.sqlite").exists()


def test_a_second_calibration_batch_on_a_busy_manifest_is_refused(tmp_path, capsys):
    from lensmotion import batch

    listing = make_pairs(tmp_path / "s", LENGTHS[:1])
    with batch.exclusive_batch(listing.with_name("pairs.manifest.json")):
        assert main(["calibrate", "--pairs", str(listing), "--db", str(tmp_path / "cal.sqlite")]) == 2
        assert "in use by another batch" in capsys.readouterr().err
    assert not (tmp_path / "cal.sqlite").exists()
