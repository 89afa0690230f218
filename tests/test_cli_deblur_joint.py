"""`lensmotion deblur-joint`: frames of the orthogonal pair from files, their PSFs from the sidecars, one image."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lensmotion import designers, scenes, units
from lensmotion.cli import main
from lensmotion.image_io import read_image, write_image
from lensmotion.multiframe import capture_sequence, multiframe_richardson_lucy, multiframe_wiener
from lensmotion.psf import program_psf

OPTICS = units.Optics()


@pytest.fixture()
def pair_files(tmp_path):
    """Two frames of a still scene through the orthogonal pair, written with sidecars as `capture` writes them."""
    programs = designers.orthogonal_pair(0.3, 300.0, 20, optics=OPTICS)
    scene = scenes.Scene(scenes.head_scene(shape=(96, 160)).background)
    sequence = capture_sequence(scene, programs, optics=OPTICS, rng=5)
    paths = []
    for index, (frame, program) in enumerate(zip(sequence.frames, programs)):
        path = tmp_path / f"frame_{'xy'[index]}.tif"
        write_image(path, frame.dn, metadata={"program": program.to_dict(), "optics": OPTICS.to_dict()})
        paths.append(path)
    return paths, programs, [frame.dn.astype(np.float64) for frame in sequence.frames]


def test_the_joint_deblur_of_two_files_is_the_library_s_joint_solve(pair_files, tmp_path, capsys):
    paths, programs, frames = pair_files
    kernels = [program_psf(program, optics=OPTICS) for program in programs]
    out = tmp_path / "joint.tif"
    assert main(["deblur-joint", *map(str, paths), "--out", str(out), "--balance", "0.02", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    restored, metadata = read_image(out)
    np.testing.assert_allclose(restored, multiframe_wiener(frames, kernels, 0.02).astype(np.float32), rtol=1e-6)
    assert report["method"] == "wiener" and len(report["frames"]) == 2
    assert metadata["deblur_joint"]["frames"][1]["psf_shape"] == list(kernels[1].kernel.shape)
    rl = tmp_path / "rl.tif"
    assert main(["deblur-joint", *map(str, paths), "--out", str(rl), "--method", "rl", "--iterations", "5"]) == 0
    np.testing.assert_allclose(read_image(rl)[0], multiframe_richardson_lucy(frames, kernels, 5).astype(np.float32),
                               rtol=1e-5, atol=1e-3)


def test_programs_can_come_from_files_and_bad_frames_are_named(pair_files, tmp_path, capsys):
    paths, programs, frames = pair_files
    bare = [tmp_path / "bare_x.tif", tmp_path / "bare_y.tif"]
    for path, frame in zip(bare, frames):
        write_image(path, frame.astype(np.float32))
    assert main(["deblur-joint", *map(str, bare), "--out", str(tmp_path / "o.tif")]) == 2
    assert "records no program; pass each frame's program with --programs" in capsys.readouterr().err
    program_paths = [tmp_path / "px.json", tmp_path / "py.json"]
    for path, program in zip(program_paths, programs):
        program.save(path)
    assert main(["deblur-joint", *map(str, bare), "--out", str(tmp_path / "o.tif"), "--programs",
                 *map(str, program_paths)]) == 0
    assert main(["deblur-joint", *map(str, bare), "--out", str(tmp_path / "o.tif"), "--programs",
                 str(program_paths[0])]) == 2
    assert "1 programs for 2 frames" in capsys.readouterr().err
    small = tmp_path / "small.tif"
    write_image(small, np.ones((8, 8), np.float32), metadata={"program": programs[1].to_dict()})
    assert main(["deblur-joint", str(paths[0]), str(small), "--out", str(tmp_path / "refused.tif")]) == 2
    assert "the frames must match" in capsys.readouterr().err
    assert not (tmp_path / "refused.tif").exists(), "a refused run writes nothing"
