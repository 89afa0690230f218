"""Bad input on the command line: one clear line and exit status 2, no traceback, nothing half-written."""

import argparse
import json

import pytest

from lensmotion import designers
from lensmotion.cli import main


@pytest.fixture
def program_file(tmp_path):
    path = tmp_path / "program.json"
    designers.parabolic(0.3, 250, 14).save(path)
    return path


def edited(tmp_path, program_file, change):
    data = json.loads(program_file.read_text())
    change(data)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    return path


def fails(capsys, argv, message):
    status = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert status == 2, err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(design=5), "'design' must be an object"),
    (lambda d: d["segments"][0].update(duration_s=1e308), "longer than the 600 s a program may last"),
    (lambda d: d["segments"][1].update(duration_s=True), "must be a number, got True"),
])
def test_hand_edited_programs_are_refused_by_every_reader(tmp_path, program_file, capsys, change, message):
    bad = edited(tmp_path, program_file, change)
    for argv in (["device", "dump", bad], ["simulate-lens", bad],
                 ["capture", "--scene", "bar", "--program", bad, "--out", tmp_path / "x.tif"]):
        fails(capsys, argv, message)
    assert not (tmp_path / "x.tif").exists()


@pytest.mark.parametrize("literal, message", [
    (str(10 ** 400), "exposure_s is a number too large to represent"),
    ("7" * 4400, "program file holds a number too large to read"),
    ("[" * 100_000 + "]" * 100_000, "program file is nested too deeply"),
])
def test_hostile_program_files_are_refused_by_every_reader(tmp_path, program_file, capsys, literal, message):
    text = program_file.read_text()
    data = json.loads(text)
    bad = tmp_path / "bad.json"
    bad.write_text(text.replace(f'"exposure_s": {data["exposure_s"]!r}', f'"exposure_s": {literal}'))
    assert bad.read_text() != text
    for argv in (["device", "dump", bad], ["simulate-lens", bad],
                 ["capture", "--scene", "bar", "--program", bad, "--out", tmp_path / "x.tif"]):
        fails(capsys, argv, f"bad.json: {message}")
    assert not (tmp_path / "x.tif").exists()


def test_outputs_that_are_folders_or_files_in_the_way(tmp_path, program_file, capsys):
    fails(capsys, ["design", "parabolic", "--save", tmp_path], "is a folder")
    blocker = tmp_path / "blocker"
    blocker.write_text("keep me")
    fails(capsys, ["demo", "--out", blocker, "--path", "ideal", "--quiet"], "exists and is not a folder")
    fails(capsys, ["reproduce", "eq3", "--out", blocker], "exists and is not a folder")
    assert blocker.read_text() == "keep me"


def test_impossible_sizes_are_refused_not_allocated(tmp_path, program_file, capsys):
    fails(capsys, ["design", "kernel", "--shape", "heart", "--size-px", "1e6"], "--size-px must be between 2 and 1000")
    fails(capsys, ["capture", "--scene", "head", "--shape", "64,64", "--program", program_file,
                   "--velocity-px-per-s", "1e12,0", "--out", tmp_path / "x.tif"], "more than four sensors")
    fails(capsys, ["simulate-lens", program_file, "--idle-s", "1e9"], "--idle-s must be between")


def test_type_errors_name_the_expected_form(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["design", "linear", "--start", "1,2,3", "--end", "2000,2048"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "expected X,Y (two numbers separated by a comma), got '1,2,3'" in err and "_parse_pair" not in err
    with pytest.raises(SystemExit):
        main(["demo", "--shape", "big"])
    assert "expected ROWS,COLS (two integers), got 'big'" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["design", "parabolic", "--exposure-s", "-1"], "--exposure-s must be a positive finite number"),
    (["design", "parabolic", "--exposure-s", "1e6"], "--exposure-s = 1e+06 s is longer than the 600 s"),
    (["design", "parabolic", "--segments", "1"], "--segments must be an integer >= 2"),
    (["design", "parabolic", "--displacement", "5000"], "--displacement = 5000 does not fit the safe window"),
    (["design", "parabolic", "--plot", "plotnoext"], "a figure file must end in .png, .svg, .pdf; this name has no "
                                                     "file extension"),
    (["design", "cross", "--arm-length", "-3"], "--arm-length must be"),
])
def test_errors_name_the_options_the_user_typed(argv, message, capsys):
    fails(capsys, argv, message)


def test_a_folder_given_as_a_file_is_called_a_folder(tmp_path, capsys):
    for argv in (["simulate-lens", tmp_path], ["device", "dump", tmp_path],
                 ["capture", "--scene", "bar", "--program", tmp_path, "--out", tmp_path / "x.tif"]):
        fails(capsys, argv, "is a folder, not a program file")
    fails(capsys, ["deblur", tmp_path, "--psf-length", "3", "--out", tmp_path / "x.tif"], "is a folder, not an image")


def _parsers():
    from lensmotion.cli import build_parser

    pending = [("lensmotion", build_parser())]
    while pending:
        name, parser = pending.pop()
        yield name, parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                pending += [(f"{name} {choice}", sub) for choice, sub in action.choices.items()]


def test_every_option_of_every_command_says_what_it_does():
    missing = [f"{name} {action.option_strings[-1]}" for name, parser in _parsers() for action in parser._actions
               if action.option_strings and action.help in (None, "") and action.dest != "help"]
    assert missing == []


def test_help_is_written_for_users_not_developers():
    import importlib
    import pkgutil

    from lensmotion import cli

    docstrings = {importlib.import_module(f"lensmotion.cli.{name}").__doc__.strip()
                  for _, name, _ in pkgutil.iter_modules(cli.__path__)} | {cli.__doc__.strip()}
    for name, parser in _parsers():
        description = (parser.description or "").strip()
        assert description and description not in docstrings, f"{name} shows a module docstring, or nothing"
    assert "Lens positions are the 12-bit readings" in build_help("lensmotion")
    assert "Lens positions are the 12-bit readings" in build_help("lensmotion design")


def build_help(command):
    return dict(_parsers())[command].format_help()


@pytest.fixture(scope="module")
def capture_pair(tmp_path_factory):
    """A stationary-lens reference and a motion capture written by `lensmotion capture`, with their sidecars."""
    folder = tmp_path_factory.mktemp("pair")
    designers.hold(0.3).save(folder / "hold.json")
    designers.parabolic(0.3, 100, 14).save(folder / "mi.json")
    for name, program in (("ref", "hold"), ("cap", "mi")):
        assert main(["capture", "--scene", "head", "--static", "--shape", "40,300", "--seed", "3", "--program",
                     str(folder / f"{program}.json"), "--out", str(folder / f"{name}.tif")]) == 0
    return folder


def _pair_with_sidecar(capture_pair, tmp_path, which, change=None, text=None):
    """Copies of the pair in ``tmp_path``, the ``which`` image's sidecar changed by ``change(data)`` or replaced."""
    import shutil

    for name in ("ref.tif", "cap.tif", "ref.tif.json", "cap.tif.json"):
        shutil.copy(capture_pair / name, tmp_path / name)
    sidecar = tmp_path / f"{which}.tif.json"
    if change is not None:
        data = json.loads(sidecar.read_text())
        change(data)
        text = json.dumps(data)
    sidecar.write_text(text)
    return ["calibrate", "--reference", tmp_path / "ref.tif", "--capture", tmp_path / "cap.tif",
            "--db", tmp_path / "cal.sqlite", "--accept-poor-fit"]


def test_an_intact_capture_pair_calibrates(capture_pair, tmp_path, capsys):
    argv = _pair_with_sidecar(capture_pair, tmp_path, "cap", change=lambda d: None)
    assert main([str(a) for a in argv]) == 0, capsys.readouterr().err
    assert "stored as calibration 1" in capsys.readouterr().out


@pytest.mark.parametrize("which, change, message", [
    ("cap", lambda d: d.update(scene=[]), "'scene' must be an object, got a list"),
    ("ref", lambda d: d.update(scene=[]), "'scene' must be an object, got a list"),
    ("cap", lambda d: d["scene"].update(layers={"a": 1}), "'scene.layers' must be a list, got an object"),
    ("cap", lambda d: d["scene"].update(layers=[5]), "'scene.layers[0]' must be an object, got a number"),
    ("ref", lambda d: d["scene"]["layers"][0].update(velocity_px_per_s="fast"),
     "'scene.layers[0].velocity_px_per_s' must be a list of numbers, got 'fast'"),
    ("cap", lambda d: d["scene"]["layers"][0].update(velocity_px_per_s=[1, None]),
     "'scene.layers[0].velocity_px_per_s' must be a list of numbers, got [1, None]"),
    ("cap", lambda d: d["scene"]["layers"][0].update(name=7), "'scene.layers[0].name' must be a string, got 7"),
    ("cap", lambda d: d.update(optics={"bogus": 1}),
     "'optics' has an unknown field 'bogus' (it holds focal_length_mm, pixel_pitch_um, px_per_position, "
     "subject_distance_m)"),
    ("cap", lambda d: d.update(optics=[1, 2]), "'optics' must be an object, got a list"),
    ("cap", lambda d: d["optics"].update(px_per_position="0.178"),
     "'optics.px_per_position' must be a number, got '0.178'"),
    ("cap", lambda d: d["optics"].update(px_per_position=True), "'optics.px_per_position' must be a number, got True"),
    ("cap", lambda d: d["optics"].update(px_per_position=0), "'optics': Optics.px_per_position must be non-zero"),
    ("cap", lambda d: d["optics"].update(focal_length_mm=10 ** 400), "'optics.focal_length_mm' is a number too large"),
    ("cap", lambda d: d.update(program=5), "'program': a program must be a JSON object, got int"),
    ("cap", lambda d: d["program"].update(exposure_s="long"), "'program': exposure_s must be a number, got 'long'"),
    ("ref", lambda d: d["program"].pop("segments"), "'program': program is missing the key(s) segments"),
])
def test_a_malformed_capture_sidecar_names_the_file_and_the_field(capture_pair, tmp_path, capsys, which, change,
                                                                   message):
    fails(capsys, _pair_with_sidecar(capture_pair, tmp_path, which, change), f"{which}.tif.json: {message}")
    assert not (tmp_path / "cal.sqlite").exists()


@pytest.mark.parametrize("text, message", [
    ("[" * 100_000 + "]" * 100_000, "metadata sidecar is not valid JSON (nested too deeply)"),
    ('{"seed": ' + "1" * 5000 + "}", "metadata sidecar is not valid JSON (it holds a number too large to read"),
    ("[1, 2]", "metadata sidecar must hold a JSON object, got list"),
])
def test_a_hostile_sidecar_file_is_refused(capture_pair, tmp_path, capsys, text, message):
    fails(capsys, _pair_with_sidecar(capture_pair, tmp_path, "cap", text=text), f"cap.tif.json: {message}")


def test_image_files_claiming_too_many_pixels_are_refused_unread(capture_pair, tmp_path, capsys):
    import struct

    import tifffile
    from PIL import Image

    bomb = tmp_path / "bomb.png"
    Image.new("1", (14000, 14000)).save(bomb)
    huge = tmp_path / "huge.tif"
    tifffile.imwrite(huge, [[1, 2], [3, 4]], dtype="uint16", photometric="minisblack")
    content = bytearray(huge.read_bytes())
    with tifffile.TiffFile(huge) as tiff:
        for code in (256, 257):
            offset = tiff.pages[0].tags[code].valueoffset
            content[offset:offset + 4] = struct.pack("<I", 473_000)
    huge.write_bytes(bytes(content))
    for path, message in ((bomb, "bomb.png: the image is 14000x14000 (196,000,000 pixels), more than the"),
                          (huge, "huge.tif: the image is 473000x473000 (223,729,000,000 pixels), more than the")):
        fails(capsys, ["deblur", path, "--psf-length", "3", "--out", tmp_path / "out.tif"], message)
        fails(capsys, ["calibrate", "--reference", path, "--capture", capture_pair / "cap.tif", "--no-store"], message)
    assert not (tmp_path / "out.tif").exists()


def test_deblur_refuses_a_malformed_sidecar_of_its_input(capture_pair, tmp_path, capsys):
    _pair_with_sidecar(capture_pair, tmp_path, "cap", change=lambda d: d.update(optics={"bogus": 1}))
    fails(capsys, ["deblur", tmp_path / "cap.tif", "--calibration", "auto", "--db", tmp_path / "cal.sqlite",
                   "--out", tmp_path / "out.tif"], "cap.tif.json: 'optics' has an unknown field 'bogus'")
    assert not (tmp_path / "out.tif").exists()


def test_capture_on_a_missing_gpu_says_why_and_writes_nothing(tmp_path, program_file, capsys):
    from lensmotion import gpu

    if gpu.device_error("cuda") is None:
        pytest.skip("a CUDA device is present: the refusal cannot be seen here")
    out = tmp_path / "x.tif"
    fails(capsys, ["capture", "--scene", "bar", "--shape", "32,64", "--program", program_file, "--device", "cuda",
                   "--out", out], "--device cuda: device='cuda'")
    assert not out.exists() and not out.with_suffix(".json").exists()
