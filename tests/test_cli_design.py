"""`lensmotion design`: the table, the JSON keys against the analysis, saved programs, plots and errors."""

import json

import pytest

from lensmotion import designers
from lensmotion.cli import main
from lensmotion.program import MotionProgram


def run(capsys, *argv):
    status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_parabolic_json_matches_eq3_and_the_paper_numbers(capsys):
    status, out, _ = run(capsys, "design", "parabolic", "--exposure-s", "0.3", "--displacement", "1000",
                         "--segments", "20", "--json")
    assert status == 0
    data = json.loads(out)
    assert data["v_max_positions_per_s"] == pytest.approx(4 * 1000 / 0.3 * (1 - 1 / 20))
    assert data["v_max_px_per_s"] == pytest.approx(0.178 * data["v_max_positions_per_s"])
    assert data["psf_length_px"] == pytest.approx(178.0)
    low, high = data["invariant_velocity_range_px_per_s"]
    assert low == pytest.approx(-high) and high == pytest.approx(data["v_max_px_per_s"])


def test_table_names_the_figures(capsys):
    status, out, _ = run(capsys, "design", "parabolic", "--exposure-s", "0.5", "--displacement", "500",
                         "--segments", "10", "--commands")
    assert status == 0
    assert "v_max, paper eq. 3" in out and "invariance range" in out and "PSF length N" in out
    assert out.count("move_linear") == 11 and out.count("move_now") == 1


def test_save_and_plot_write_files_that_load(tmp_path, capsys):
    program_path, plot_path = tmp_path / "p.json", tmp_path / "p.png"
    status, _, _ = run(capsys, "design", "parabolic", "--save", program_path, "--plot", plot_path, "--json")
    assert status == 0
    assert MotionProgram.load(program_path) == designers.parabolic(0.3, 1000.0, 20)
    assert plot_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv", [
    ["design", "cross", "--exposure-s", "0.5", "--arm-length", "200"],
    ["design", "star", "--exposure-s", "0.5", "--arm-length", "100", "--arms", "6"],
    ["design", "circle", "--radius", "80"],
    ["design", "hold"],
    ["design", "linear", "--start", "1800,2048", "--end", "2300,2048"],
    ["design", "kernel", "--shape", "hexagon", "--size-px", "10", "--exposure-s", "0.5"],
])
def test_every_designer_runs_and_plots(argv, tmp_path, capsys):
    status, out, err = run(capsys, *argv, "--plot", tmp_path / "d.png", "--save", tmp_path / "d.json", "--json")
    assert status == 0, err
    assert json.loads(out)["designer"] == MotionProgram.load(tmp_path / "d.json").name
    assert (tmp_path / "d.png").stat().st_size > 10_000


def test_polyline_from_csv_and_json(tmp_path, capsys):
    csv_path = tmp_path / "points.csv"
    csv_path.write_text("t_s,x,y\n0,2048,2048\n0.1,2148,2048\n0.25,2148,2200\n")
    json_path = tmp_path / "points.json"
    json_path.write_text(json.dumps([[0, 2048, 2048], [0.1, 2148, 2048], [0.25, 2148, 2200]]))
    programs = []
    for path in (csv_path, json_path):
        status, _, err = run(capsys, "design", "polyline", "--points", path, "--save", tmp_path / "p.json", "--json")
        assert status == 0, err
        programs.append(MotionProgram.load(tmp_path / "p.json"))
    assert programs[0] == programs[1]
    assert programs[0].exposure_s == pytest.approx(0.25)
    assert programs[0].max_segment_speed_positions_per_s() == pytest.approx(152 / 0.15)


@pytest.mark.parametrize("argv, message", [
    (["design", "parabolic", "--displacement", "4000"], "does not fit the safe window"),
    (["design", "parabolic", "--exposure-s", "0.3005"], "whole number"),
    (["design", "parabolic", "--segments", "1"], "--segments"),
    (["design", "cross", "--exposure-s", "0.01", "--fraction", "0.5", "--arm-length", "100"], "actuator limits"),
    (["design", "kernel", "--shape", "disk", "--size-px", "1"], "--size-px"),
    (["design", "linear", "--start", "1800", "--end", "2300,2048"], "X,Y"),
])
def test_impossible_designs_fail_with_a_clear_message(argv, message, capsys):
    with pytest.raises(SystemExit) if message == "X,Y" else _no_exit():
        status, _, err = run(capsys, *argv)
        assert status == 2 and message in err


def test_polyline_points_file_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,x\n0,1\n")
    status, _, err = run(capsys, "design", "polyline", "--points", bad)
    assert status == 2 and "t_s, x and y" in err
    status, _, err = run(capsys, "design", "polyline", "--points", tmp_path / "missing.json")
    assert status == 2 and "no such points file" in err


class _no_exit:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_actuator_limits_are_options(tmp_path, capsys):
    argv = ["design", "cross", "--exposure-s", "0.3", "--arm-length", "300", "--json"]
    status, out, err = run(capsys, *argv)
    assert status == 0 and json.loads(out)["scaled_to_limits"]["fraction_used"] > 0.1 and "note:" in err
    status, out, err = run(capsys, *argv, "--max-acceleration-positions-per-s2", "1e9")
    assert status == 0 and json.loads(out)["designer"] == "cross" and json.loads(out)["scaled_to_limits"] is None
    assert "note:" not in err
    status, _, err = run(capsys, "design", "parabolic", "--max-speed-positions-per-s", "1000")
    assert status == 2 and "beyond the actuator limit of 1000" in err
    status, _, err = run(capsys, "design", "parabolic", "--max-speed-positions-per-s", "-5")
    assert status == 2 and "must be a positive number" in err
