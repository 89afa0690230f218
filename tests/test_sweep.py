"""Tests of the Dask sweep engine: seeding, configuration, metrics against closed forms, worker independence."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lensmotion import designers, sweep, units
from lensmotion.tasks import open_runner, task_seed_sequence

CONFIG_TOML = """
[sweep]
name = "t"
path = "ideal"
repeats = 2
seed = 7
metrics = ["v_max", "psf_length", "fitted_n", "psnr_deblurred"]

[grid]
exposure_s = [0.3, 0.5]
displacement_positions = [500]
n_segments = [20]
velocity_px_per_s = [0.0, 600.0]
"""

CONFIG_YAML = """
sweep:
  name: t
  path: ideal
  repeats: 2
  seed: 7
  metrics: [v_max, psf_length, fitted_n, psnr_deblurred]
grid:
  exposure_s: [0.3, 0.5]
  displacement_positions: [500]
  n_segments: [20]
  velocity_px_per_s: [0.0, 600.0]
"""


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_toml_and_yaml_configs_are_the_same(tmp_path):
    toml = sweep.load_config(_write(tmp_path, "a.toml", CONFIG_TOML))
    yaml = sweep.load_config(_write(tmp_path, "a.yaml", CONFIG_YAML))
    assert toml == yaml
    assert len(toml.tasks()) == 2 * 2 * 2


@pytest.mark.parametrize("grid, extra, message", [
    ({"exposure_s": [0.3], "n_segments": [20]}, {}, "needs 'displacement_positions'"),
    ({"exposure_s": [0.3], "displacement_positions": [1], "n_segments": [20], "speed": [1]}, {}, "unknown grid key"),
    ({"exposure_s": [0.3], "displacement_positions": [1], "n_segments": [2.5]}, {}, "integers >= 2"),
    ({"exposure_s": [0.3], "displacement_positions": [1], "n_segments": [20], "velocity_px_per_s": [0],
      "velocity_m_per_s": [0]}, {}, "not both"),
    ({"exposure_s": [0.3], "displacement_positions": [1], "n_segments": [20]},
     {"metrics": ["repeatability_rmse"]}, "repeats >= 2"),
    ({"exposure_s": [0.3], "displacement_positions": [1], "n_segments": [20]}, {"path": "real"}, "path must be"),
    ({"exposure_s": [0.3], "displacement_positions": [1], "n_segments": [20]}, {"metrics": ["speed"]}, "unknown metric"),
])
def test_bad_configurations_are_named(grid, extra, message):
    with pytest.raises(ValueError, match=message):
        sweep.SweepConfig(grid=grid, **extra)


@pytest.mark.parametrize("name", ["../../escape", "a/b", "/abs", "..", "a\\b", "", ".hidden", "x" * 101, 7,
                                  "ok..no"])
def test_names_that_would_leave_the_output_folder_are_refused(name):
    grid = {"exposure_s": [0.3], "displacement_positions": [1], "n_segments": [20]}
    with pytest.raises(ValueError, match="name must be a plain file name"):
        sweep.SweepConfig(grid=grid, name=name)
    assert sweep.SweepConfig(grid=grid, name="exposure_vs_speed-2.v1").name == "exposure_vs_speed-2.v1"


def test_an_escaping_name_writes_nothing(tmp_path, capsys):
    from lensmotion.cli import main

    (tmp_path / "deep").mkdir()
    config = _write(tmp_path / "deep", "a.toml", CONFIG_TOML.replace('name = "t"', 'name = "../../escape"'))
    assert main(["sweep", str(config), "--workers", "0", "--out", str(tmp_path / "deep" / "o")]) == 2
    assert "name must be a plain file name" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.toml", "deep"]


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="not valid TOML"):
        sweep.load_config(_write(tmp_path, "b.toml", "[grid\n"))
    with pytest.raises(ValueError, match=".toml, .yaml or .yml"):
        sweep.load_config(_write(tmp_path, "b.json", "{}"))
    with pytest.raises(ValueError, match="unknown \\[sweep\\] key"):
        sweep.load_config(_write(tmp_path, "c.toml", CONFIG_TOML.replace('name = "t"', 'nme = "t"')))
    with pytest.raises(FileNotFoundError):
        sweep.load_config(tmp_path / "missing.toml")


def test_yaml_errors_are_one_line_with_file_line_and_column(tmp_path):
    bad = _write(tmp_path, "bad.yaml", CONFIG_YAML.replace("seed: 7", "seed: [7"))
    lines = CONFIG_YAML.splitlines()
    seed_line = lines.index("  seed: 7") + 1
    with pytest.raises(ValueError) as caught:
        sweep.load_config(bad)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{bad}: not valid YAML: ")
    # The unclosed '[' opens at column 9 of the seed line; the next line's "metrics:" colon (column 10) breaks it.
    assert message.endswith(f"but got ':' at line {seed_line + 1}, column 10 (while parsing a flow sequence at "
                            f"line {seed_line}, column 9)")
    indented = _write(tmp_path, "indent.yaml", "grid:\n  a: 1\n   b: 2\n")
    with pytest.raises(ValueError, match=r"indent.yaml: not valid YAML: mapping values are not allowed here at "
                                         r"line 3, column 5$"):
        sweep.load_config(indented)


def test_cli_seed_must_be_a_whole_number_at_least_zero(tmp_path, capsys):
    from lensmotion.cli import main

    config = _write(tmp_path, "a.toml", CONFIG_TOML)
    for text in ("-1", "1.5"):
        with pytest.raises(SystemExit) as caught:
            main(["sweep", str(config), "--seed", text, "--workers", "0", "--out", str(tmp_path / "o")])
        assert caught.value.code == 2
        assert f"argument --seed: expected a seed, a whole number >= 0 such as 1; got '{text}'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_metrics_match_closed_forms(tmp_path):
    config = sweep.load_config(_write(tmp_path, "a.toml", CONFIG_TOML))
    rows, files = sweep.run_sweep(config, tmp_path / "out", progress=False)
    optics = units.Optics()
    for row in rows:
        v_max = 4 * row["displacement_positions"] / row["exposure_s"] * (1 - 1 / row["n_segments"])
        assert row["v_max_positions_per_s"] == pytest.approx(v_max)
        assert row["v_max_px_per_s"] == pytest.approx(v_max * optics.px_per_position)
        assert row["psf_length_px"] == pytest.approx(optics.px_per_position * 500, rel=2e-3)
        ratio = row["velocity_px_per_s"] / row["v_max_px_per_s"]
        # Inside the range the shift-minimised L1 distance is |v| / v_max (theory reference 1.2), up to the
        # rounding of the N_s-segment approximation.
        assert row["invariance_l1"] == pytest.approx(ratio, abs=0.06)
        if row["velocity_px_per_s"] == 0:
            assert abs(row["fitted_n_px"] - optics.px_per_position * 500) <= 2
    psnr = {(r["exposure_s"], r["velocity_px_per_s"]): r["psnr_deblurred_db"] for r in rows}
    assert psnr[(0.5, 600.0)] < psnr[(0.5, 0.0)]
    with open(files[0], newline="") as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == len(rows) == 4
    assert float(table[0]["v_max_px_per_s"]) == rows[0]["v_max_px_per_s"]
    assert any(path.suffix == ".png" for path in files)


@pytest.mark.slow
def test_results_do_not_depend_on_worker_count(tmp_path):
    config = sweep.load_config(_write(tmp_path, "a.toml", CONFIG_TOML))
    serial, _ = sweep.run_sweep(config, tmp_path / "serial", progress=False)
    results = []
    for workers in (1, 2):
        with open_runner(workers=workers) as runner:
            rows, _ = sweep.run_sweep(config, tmp_path / f"w{workers}", runner=runner, progress=False)
        results.append(rows)
    assert results[0] == results[1] == serial


def test_cli_json(tmp_path):
    config = _write(tmp_path, "a.toml", CONFIG_TOML.replace('"psnr_deblurred"', '"psf_length"'))
    completed = subprocess.run([sys.executable, "-m", "lensmotion", "sweep", str(config), "--out", str(tmp_path / "o"),
                                "--workers", "0", "--json"], capture_output=True, text=True, check=False)
    assert completed.returncode == 0, completed.stderr
    report = json.loads(completed.stdout)
    assert len(report["rows"]) == 4 and all(Path(path).exists() for path in report["files"])
    bad = subprocess.run([sys.executable, "-m", "lensmotion", "sweep", str(tmp_path / "none.toml")],
                         capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "no such sweep configuration" in bad.stderr


def test_parabolic_design_used_by_tasks_is_the_designer():
    params = sweep.SweepConfig(grid={"exposure_s": [0.4], "displacement_positions": [800], "n_segments": [10]},
                               metrics=("psf_length",)).tasks()[0]
    result = sweep.sweep_task(params, task_seed_sequence(0, params))
    program = designers.parabolic(0.4, 800, 10)
    _, positions = program.exposure_path()
    assert result["psf_length_px"] == pytest.approx(0.178 * np.ptp(positions[:, 0]))


def test_the_shipped_example_runs_and_its_table_is_aligned(tmp_path, capsys):
    from lensmotion.cli import main

    assert main(["sweep", "--example"]) == 0
    example = capsys.readouterr().out
    config_path = _write(tmp_path, "sweep.toml", example.replace('"psnr_deblurred"', '"psf_length"'))
    assert sweep.load_config(config_path).name == "exposure_vs_speed"
    assert main(["sweep", str(config_path), "--workers", "0", "--out", str(tmp_path / "o")]) == 0
    lines = capsys.readouterr().out.splitlines()
    header, rule, rows = lines[0], lines[1], lines[2:]
    assert len(rows) == 9 and set(rule) == {"-", " "}
    starts = [index for index, char in enumerate(rule) if char == "-" and (index == 0 or rule[index - 1] == " ")]
    for line in [header, *rows]:
        assert all(line[index - 2:index] == "  " for index in starts[1:]), f"columns start where the rule does: {line}"
    assert main(["sweep"]) == 2 and "lensmotion sweep --example > sweep.toml" in capsys.readouterr().err
