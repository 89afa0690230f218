"""Batches of deblurs: --out-dir with a local pool and a Dask scheduler, the manifest, Ctrl-C and resume, bad inputs."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.ndimage import convolve1d

from lensmotion import batch
from lensmotion.cli import main
from lensmotion.image_io import read_image, write_image
from lensmotion.psf import sqrt_psf
from lensmotion.restoration import richardson_lucy

ITEMS = 40


def make_captures(folder, count, shape=(48, 96), seed=0):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for index in range(count):
        scene = rng.random(shape).astype(np.float32) + 0.1
        write_image(folder / f"cap{index:03d}.tif", convolve1d(scene, sqrt_psf(9), axis=1, mode="reflect"),
                    metadata={"capture": {"index": index}})
    return sorted(folder.glob("*.tif"))


def manifest_of(folder):
    return json.loads((folder / batch.MANIFEST_NAME).read_text())


def statuses(folder):
    return {entry["status"] for entry in manifest_of(folder)["items"]}


def test_forty_captures_on_a_local_pool_and_on_a_dask_scheduler_agree_byte_for_byte(tmp_path, capsys):
    distributed = pytest.importorskip("distributed", reason="the Dask comparison needs distributed (test extra)")
    inputs = make_captures(tmp_path / "in", ITEMS)
    local, dask = tmp_path / "local", tmp_path / "dask"
    options = ["--psf-length", "9", "--iterations", "6"]
    assert main(["deblur", str(tmp_path / "in"), "--out-dir", str(local), "--workers", "2", *options]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://",
                                  dashboard_address=None) as cluster:
        assert main(["deblur", str(tmp_path / "in" / "*.tif"), "--out-dir", str(dask), "--scheduler",
                     cluster.scheduler_address, *options]) == 0
    err = capsys.readouterr().err
    assert "40 inputs, 0 complete and skipped, 40 to do on 2 worker processes" in err
    for path in inputs:
        assert (local / path.name).read_bytes() == (dask / path.name).read_bytes()
    image, metadata = read_image(local / inputs[7].name)
    np.testing.assert_allclose(image, richardson_lucy(read_image(inputs[7])[0], sqrt_psf(9), 6, workers=1),
                               rtol=1e-6, atol=1e-7)
    assert metadata["capture"] == {"index": 7} and metadata["deblur"]["iterations"] == 6
    document = manifest_of(local)
    assert document["version"] == 1 and len(document["items"]) == ITEMS
    assert {entry["status"] for entry in document["items"]} == {"done"}
    assert all(entry["iterations"] == 6 and entry["time_s"] > 0 and entry["error"] is None
               for entry in document["items"])


def test_ctrl_c_halfway_keeps_finished_items_and_a_rerun_does_only_the_rest(tmp_path, interrupt_halfway):
    make_captures(tmp_path / "in", ITEMS, shape=(96, 192))
    out = tmp_path / "out"
    command = [sys.executable, "-m", "lensmotion", "deblur", str(tmp_path / "in"), "--out-dir", str(out),
               "--psf-length", "9", "--iterations", "400", "--workers", "2"]
    returncode, err = interrupt_halfway(
        command, lambda: sum(entry["status"] == "done" for entry in manifest_of(out)["items"]), ITEMS)
    assert returncode == 130, err
    first = manifest_of(out)["items"]
    finished = {entry["output"] for entry in first if entry["status"] == "done"}
    assert len(finished) >= 4 and {entry["status"] for entry in first} == {"done", "pending"}
    for entry in first:  # what the manifest says is what the folder holds: the items in flight finished too
        assert os.path.exists(entry["output"]) == (entry["status"] == "done")
    stamps = {path: os.stat(path).st_mtime_ns for path in finished}
    assert not list(out.glob("*.tmp*")) and not list(out.glob(".*")), "no temporaries left behind"
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{len(finished)} complete and skipped" in rerun.stderr
    second = {entry["output"]: entry for entry in manifest_of(out)["items"]}
    assert len(second) == ITEMS and all(second[path]["status"] == "skipped" for path in finished)
    assert all(second[path]["iterations"] == 400 for path in finished), "a skipped item keeps how it was made"
    assert sum(entry["status"] == "done" for entry in second.values()) == ITEMS - len(finished)
    assert all(os.stat(path).st_mtime_ns == stamps[path] for path in finished), "finished items are not redone"


def test_corrupt_inputs_fail_alone_and_the_exit_status_counts_them(tmp_path, capsys):
    inputs = make_captures(tmp_path / "in", 5)
    (tmp_path / "in" / "broken.tif").write_bytes(b"II*\x00" + b"\x00" * 20)
    (tmp_path / "in" / "text.png").write_text("not an image")
    out = tmp_path / "out"
    assert main(["deblur", str(tmp_path / "in"), "--out-dir", str(out), "--psf-length", "9", "--iterations", "3",
                 "--workers", "1"]) == 2
    entries = {os.path.basename(entry["input"]): entry for entry in manifest_of(out)["items"]}
    assert entries["broken.tif"]["status"] == "failed" and "broken.tif" in entries["broken.tif"]["error"]
    assert entries["text.png"]["status"] == "failed" and "text.png" in entries["text.png"]["error"]
    assert all(entries[path.name]["status"] == "done" for path in inputs)
    assert not (out / "broken.tif").exists() and not (out / "text.tif").exists()
    err = capsys.readouterr().err
    assert "5 done, 0 skipped, 2 failed" in err and "broken.tif" in err
    assert main(["deblur", str(tmp_path / "in"), "--out-dir", str(out), "--psf-length", "9", "--iterations", "3",
                 "--workers", "1", "--force"]) == 2
    assert "0 skipped" in capsys.readouterr().err, "--force redoes complete items"


def test_an_input_changed_after_its_output_is_redone(tmp_path, capsys):
    inputs = make_captures(tmp_path / "in", 2)
    out = tmp_path / "out"
    options = ["--out-dir", str(out), "--psf-length", "9", "--iterations", "2", "--workers", "1"]
    assert main(["deblur", *map(str, inputs), *options]) == 0
    later = os.stat(out / inputs[0].name).st_mtime + 5
    os.utime(inputs[0], (later, later))
    assert main(["deblur", *map(str, inputs), *options]) == 0
    assert "1 complete and skipped, 1 to do" in capsys.readouterr().err


def test_batch_usage_errors_name_the_problem(tmp_path, capsys):
    inputs = make_captures(tmp_path / "a", 2)
    make_captures(tmp_path / "b", 1)
    assert main(["deblur", *map(str, inputs), "--out", str(tmp_path / "x.tif"), "--psf-length", "9"]) == 2
    assert "need --out-dir" in capsys.readouterr().err
    assert main(["deblur", str(tmp_path / "a"), str(tmp_path / "b"), "--out-dir", str(tmp_path / "o"),
                 "--psf-length", "9"]) == 2
    assert "would both be written to" in capsys.readouterr().err
    assert main(["deblur", str(tmp_path / "nothing*.tif"), "--out-dir", str(tmp_path / "o"), "--psf-length",
                 "9"]) == 2
    assert "no file matches" in capsys.readouterr().err
    assert main(["deblur", str(inputs[0]), "--out", str(tmp_path / "x.tif"), "--psf-length", "9", "--force"]) == 2
    assert "--force goes with --out-dir" in capsys.readouterr().err
    assert main(["deblur", str(tmp_path / "a"), "--out-dir", str(tmp_path / "no" / "deeper"), "--psf-length",
                 "9"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["deblur", str(tmp_path / "a"), "--out-dir", str(tmp_path / "o"), "--psf-length", "9", "--workers",
                 "2", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_worker_count_follows_cores_memory_and_items():
    shape = (3248, 4872)
    per_item = batch.bytes_per_item(shape)
    assert batch.worker_count(100, shape, memory_bytes=64 << 30, cpus=2) == (2, "2 cores")
    workers, why = batch.worker_count(100, shape, memory_bytes=(1 << 30) + 3 * per_item, cpus=8)
    assert workers == 3 and "holds 3 items" in why
    assert batch.worker_count(100, shape, memory_bytes=1 << 20, cpus=8)[0] == 1
    assert batch.worker_count(1, shape, memory_bytes=64 << 30, cpus=8) == (1, "1 item")
    assert batch.worker_count(100, shape, 5) == (5, "5 asked for")


def test_worker_count_keeps_a_batch_of_little_work_in_this_process():
    small = (406, 609)
    workers, why = batch.worker_count(8, small, memory_bytes=64 << 30, cpus=2)
    assert workers == 1 and "2.0 Mpixel in all, less work than starting worker processes" in why
    assert batch.worker_count(8, small, 2, memory_bytes=64 << 30, cpus=2) == (2, "2 asked for")
    # just enough pixels for the pool
    rows = batch.IN_PROCESS_PIXELS // (8 * 1000) + 1
    assert batch.worker_count(8, (rows, 1000), memory_bytes=64 << 30, cpus=2) == (2, "2 cores")


def test_a_small_batch_says_it_runs_in_this_process(tmp_path, capsys):
    make_captures(tmp_path / "in", 3)
    assert main(["deblur", str(tmp_path / "in"), "--out-dir", str(tmp_path / "out"), "--psf-length", "9",
                 "--iterations", "2"]) == 0
    err = capsys.readouterr().err
    assert "3 to do on 1 worker process (3 items of at most 48x96: 0.0 Mpixel in all, less work than starting " \
           "worker processes)" in err
    assert len(list((tmp_path / "out").glob("*.tif"))) == 3


def test_outputs_keep_their_names_and_png_becomes_tif_for_floats(tmp_path):
    items = batch.plan([tmp_path / "a.png", tmp_path / "b.tif"], tmp_path / "out", "float32")
    assert [item.output.name for item in items] == ["a.tif", "b.tif"]
    items = batch.plan([tmp_path / "a.png"], tmp_path / "out", "uint16")
    assert items[0].output.name == "a.png"


def test_a_second_batch_into_a_busy_folder_is_refused_naming_the_holder(tmp_path, capsys):
    inputs = make_captures(tmp_path / "in", 2)
    out = tmp_path / "out"
    out.mkdir()
    options = ["--out-dir", str(out), "--psf-length", "9", "--iterations", "2", "--workers", "1"]
    with batch.exclusive_batch(out / batch.MANIFEST_NAME):
        assert main(["deblur", *map(str, inputs), *options]) == 2
        err = capsys.readouterr().err
        assert "is in use by another batch (pid" in err and str(os.getpid()) in err
        assert not (out / batch.MANIFEST_NAME).exists() and not (out / inputs[0].name).exists()
    assert main(["deblur", *map(str, inputs), *options]) == 0, "free again once the first batch is done"
