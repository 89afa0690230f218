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
