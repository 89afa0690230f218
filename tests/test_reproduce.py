"""Tests of the reproduction: report files and schema, eq. 3, the 1/sqrt fit, and the quick experiments' outcomes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from lensmotion import designers, psf, units
from lensmotion.reproduce import Context, ExperimentResult, FigureRef, Table, resolve_names, run_experiment, write_report
from lensmotion.calibrate import fit_sqrt_length
from lensmotion.reproduce.registry import EXPERIMENTS
from lensmotion.reproduce.report import render_html

KEYS = {"experiment", "quantity", "paper", "lensmotion", "tolerance", "agrees", "basis", "why", "parameter"}




def _by_quantity(result, text):
    matches = [c for c in result.comparisons if text in c.quantity]
    assert matches, f"no comparison mentions {text!r}"
    return matches


def test_fit_recovers_exact_model_and_path_length():
    for n in (5, 44, 178, 267):
        profile = np.concatenate([np.zeros(3), psf.sqrt_psf(n), np.zeros(10)])
        fit = fit_sqrt_length(profile)
        assert (fit.length_px, fit.vertex_index, fit.flipped) == (n, 3, False)
        assert fit.relative_residual < 1e-6
        assert fit_sqrt_length(profile[::-1]).length_px == n
    # Theory reference 1.3: the sampled model fitted to the ideal parabola's PSF returns N = g d.
    for d in (250, 500, 1000, 1500):
        fit = fit_sqrt_length(psf.program_psf(designers.parabolic(0.3, d, 14)).profile("x"))
        assert abs(fit.length_px - 0.178 * d) <= 1.5
    with pytest.raises(ValueError, match="non-negative"):
        fit_sqrt_length([1.0, -1.0, 0.0])


def test_resolve_names():
    assert resolve_names(["all"])[0] == "eq3" and len(resolve_names([])) == len(EXPERIMENTS) == 12
    assert resolve_names(["fig9", "eq3", "fig9"]) == ["eq3", "fig9"]
    with pytest.raises(ValueError, match="unknown experiment.*fig99"):
        resolve_names(["fig99"])


def test_report_schema_and_escaping(tmp_path):
    result = ExperimentResult("demo", "A <title> & more")
    result.compare("length N (px)", 44, 45.0, "within 10%", True, basis="calibrated", parameter="g", why="set from it")
    result.compare("claim", "holds", np.float64(np.nan), "-", False, basis="prediction", why="held out")
    result.tables.append(Table("t", ("a", "b"), ((1, 2.5),)))
    result.figures.append(FigureRef("x.png", "caption with `code`"))
    failed = ExperimentResult("broken", "broken one", error="RuntimeError: boom")
    paths = write_report([result, failed], tmp_path, {"quick": True, "seed": 1})
    data = json.loads(paths["results"].read_text())
    assert isinstance(data, list) and len(data) == 2
    assert all(set(item) == KEYS for item in data)
    assert data[1]["lensmotion"] is None and data[0]["agrees"] is True
    html = paths["html"].read_text()
    assert "A &lt;title&gt; &amp; more" in html and "<code>code</code>" in html and "boom" in html
    markdown = paths["markdown"].read_text()
    assert "| length N (px) | 44 | 45 | within 10% | yes | calibrated: g | set from it |" in markdown
    assert "![caption with `code`](x.png)" in markdown
    assert render_html([result], {}).count("<table>") == 3


def test_eq3_agrees_with_the_paper(tmp_path):
    result = run_experiment("eq3", Context(tmp_path, quick=True, progress=False))
    assert result.error is None and result.all_agree
    inside = {c.quantity.split("T=")[1].split(" ")[0]: c.lensmotion for c in _by_quantity(result, "inside the invariant")}
    assert inside == {"300": True, "400": True, "500": False}
    assert (tmp_path / "eq3_vmax.png").stat().st_size > 0


def test_eq3_outcome_follows_the_optics(tmp_path):
    from lensmotion import units

    # At twice the distance the subject's image is half as fast: inside the range at 500 ms too.
    far = run_experiment("eq3", Context(tmp_path, optics=units.Optics(subject_distance_m=11.2), progress=False))
    assert [c.lensmotion for c in _by_quantity(far, "inside the invariant")] == [True, True, True]


def test_cli_reproduce_eq3(tmp_path):
    completed = subprocess.run([sys.executable, "-m", "lensmotion", "reproduce", "eq3", "--quick", "--workers", "0",
                                "--out", str(tmp_path), "--json"], capture_output=True, text=True, check=False)
    assert completed.returncode == 0, completed.stderr
    summary = json.loads(completed.stdout)
    assert summary["experiments"]["eq3"]["error"] is None
    assert {"report.html", "report.md", "results.json", "eq3_vmax.png"} <= {p.name for p in tmp_path.iterdir()}
    bad = subprocess.run([sys.executable, "-m", "lensmotion", "reproduce", "nope", "--out", str(tmp_path)],
                         capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "unknown experiment" in bad.stderr


@pytest.mark.native
def test_strict_fails_a_run_with_a_disagreeing_row(tmp_path, capsys):
    from lensmotion.cli import main

    argv = ["reproduce", "eq3", "--quick", "--workers", "0", "--focal-length-mm", "50", "--json"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0, "disagreements are reported, not an error"
    report = json.loads(capsys.readouterr().out)
    assert [d["experiment"] for d in report["disagreements"]] == ["eq3"]
    assert main([*argv, "--strict", "--out", str(tmp_path / "b")]) == 1
    assert "1 comparison(s) disagree with the paper (--strict)" in capsys.readouterr().err
    assert main(["reproduce", "eq3", "--quick", "--workers", "0", "--strict", "--out", str(tmp_path / "c")]) == 0


def test_fig4_ringing_visible(quick):
    result = quick("fig4")
    for comparison in result.comparisons:
        assert comparison.agrees, comparison


@pytest.mark.native
def test_fig6_best_fit_n(quick):
    result = quick("fig6")
    (n,) = _by_quantity(result, "best-fit N")
    assert abs(n.lensmotion - 0.178 * 250) <= 0.1 * 0.178 * 250
    assert all(c.agrees for c in result.comparisons)


@pytest.mark.native
def test_fig5_deblurring_improves(quick):
    result = quick("fig5")
    assert _by_quantity(result, "deblurred vs motion capture")[0].agrees


def test_fig7_vertex_peak_threshold_from_segment_geometry():
    from lensmotion.reproduce.fig7 import edge_peak_ratio, window_peak

    optics = units.Optics()
    # The closed form at |v| = v_max is 3/4 whenever the window lies between the vertex box 4N/N_s^2 and twice it.
    for d, n_segments in ((1000, 20), (500, 14), (1500, 20), (2000, 30)):
        assert edge_peak_ratio(optics.px_per_position * d, n_segments) == pytest.approx(0.75, abs=1e-12)
    # The ideal path's binned kernels: about 1 well inside the range, the closed form at the edge, below it beyond.
    for d, n_segments in ((1000, 20), (500, 14), (1500, 20)):
        program = designers.parabolic(0.4, d, n_segments)
        v_max = abs(float(optics.positions_to_px(designers.eq3_v_max_positions_per_s(0.4, d, n_segments))))

        def ratio(r):
            head = psf.program_psf(program, r * v_max, optics=optics, rate_hz=100_000).profile("x")
            static = psf.program_psf(program, 0.0, optics=optics, rate_hz=100_000).profile("x")
            return window_peak(head) / window_peak(static)

        assert all(ratio(r) > 0.85 for r in (0.5, 0.8, 0.9)), (d, n_segments)
        assert ratio(1.0) == pytest.approx(0.75, abs=0.09)
        assert ratio(1.05) < 0.75 and ratio(1.1) < 0.5
    with pytest.raises(ValueError, match="even"):
        edge_peak_ratio(178.0, 15)


@pytest.mark.native
@pytest.mark.slow
def test_fig7_vertex_kept_at_300_and_400_lost_at_500(quick):
    result = quick("fig7")
    comparisons = _by_quantity(result, "motion invariance covers")
    ratios = {c.quantity.split("T=")[1].split(" ")[0]: c.lensmotion for c in comparisons}
    # Threshold 3/4: the ideal segment path's window-peak ratio at |v| = v_max (reproduce.fig7.edge_peak_ratio).
    assert ratios["300"] > 0.85 and ratios["400"] > 0.85 and ratios["500"] < 0.6, ratios
    assert all(c.agrees for c in comparisons)


@pytest.mark.native
def test_fig8_n_within_ten_percent(quick):
    result = quick("fig8")
    for comparison in _by_quantity(result, "best-fit N"):
        d = int(comparison.quantity.split("d=")[1].split(" ")[0])
        assert abs(comparison.lensmotion - 0.178 * d) <= 0.1 * 0.178 * d
    assert _by_quantity(result, "needed to restore")[0].agrees
    assert _by_quantity(result, "MTF (mean")[0].agrees


@pytest.mark.native
@pytest.mark.slow
def test_table1_repeatability_grows_with_d(quick):
    result = quick("table1")
    (slope,) = _by_quantity(result, "slope of position-domain")
    assert slope.lensmotion > 0
    # Three repeats per cell are too few for a stable N_s trend; the full run reports it (10 repeats).
    paper_rows = [c for c in _by_quantity(result, "change over the N_s range") if "not in the paper" not in c.quantity]
    assert len(paper_rows) == 4


@pytest.mark.native
@pytest.mark.slow
def test_table1_pixel_integrated_model_is_an_additional_labelled_measurement(quick):
    result = quick("table1")
    # The paper's metric (eq. 2's sampled model) is still the compared image-domain slope.
    (paper_slope,) = [c for c in _by_quantity(result, "slope of image-domain RMSE with d")
                      if "not in the paper" not in c.quantity]
    extra = _by_quantity(result, "pixel-integrated model")
    assert len(extra) == 3 and all(c.quantity.startswith("additional, not in the paper") for c in extra)
    tables = {table.title: table for table in result.tables}
    sampled = next(t for title, t in tables.items() if title.startswith("Image domain against d"))
    exact = next(t for title, t in tables.items() if title.startswith("Additional, not in the paper: image domain"))
    assert [row[0] for row in exact.rows] == [row[0] for row in sampled.rows]
    assert paper_slope.lensmotion == pytest.approx(np.polyfit([r[0] for r in sampled.rows],
                                                              [r[2] for r in sampled.rows], 1)[0])
    for s_row, e_row in zip(sampled.rows, exact.rows):
        # The exact dwell takes out eq. 2's vertex misfit: lower noise-free and commanded-path residuals ...
        assert e_row[3] < s_row[3] and e_row[6] < s_row[6]
        # ... the noise-free RMSE splits exactly into the mean profile's misfit and the run-to-run part ...
        assert e_row[3] ** 2 == pytest.approx(e_row[4] ** 2 + e_row[5] ** 2, rel=1e-9)
        # ... and both models find N near g d (pixels).
        assert abs(e_row[7] - 0.178 * e_row[0]) <= 0.05 * 0.178 * e_row[0]


def test_cross_filter_kernel_physics():
    from lensmotion.reproduce.fig9 import cross_filter_kernel, matched_streak_fraction

    # Matching the near-highlight streak light: fraction * H(arm) / H(length) = 0.1 (1/r density, harmonic sums).
    harmonic = lambda n: float(np.sum(1.0 / np.arange(1, n + 1)))
    fraction = matched_streak_fraction(18, 0.1, length_px=600)
    assert fraction == pytest.approx(0.1 * harmonic(600) / harmonic(18), rel=1e-12)
    kernel = cross_filter_kernel(fraction, length_px=600, scatter_fraction=0.0)
    assert kernel.sum() == pytest.approx(1.0) and kernel[600, 600] == pytest.approx(1.0 - fraction)
    right = kernel[600, 601:]
    assert np.allclose(right * np.arange(1, 601), right[0])  # density ~ 1/r along the arm
    assert np.allclose(right, kernel[601:, 600]) and np.allclose(right, kernel[600, :600][::-1])
    halo = cross_filter_kernel(0.0, length_px=50, scatter_fraction=0.03, scatter_width_px=10.0)
    assert halo.sum() == pytest.approx(1.0) and halo[50, 50] == pytest.approx(0.97 + halo[50, 51], rel=1e-3)
    with pytest.raises(ValueError, match="sum below 1"):
        cross_filter_kernel(0.9, scatter_fraction=0.2)


@pytest.mark.native
def test_fig9_streaks_and_mid_tones(quick):
    result = quick("fig9")
    assert _by_quantity(result, "within 1 px of the rest point")[0].agrees
    assert _by_quantity(result, "streaks next to a highlight")[0].agrees
    # The filter matched to the same near-highlight streaks spends ~20% of the light on long streaks and 3% on
    # scatter (core 77% vs the lens's 90%): the veil lowers the text's contrast and gradients (paper, section 6).
    assert _by_quantity(result, "Michelson contrast")[0].lensmotion > 1.0
    assert _by_quantity(result, "gradient energy")[0].lensmotion > 1.05


def test_every_row_of_every_experiment_says_what_its_agreement_rests_on(quick):
    from lensmotion.reproduce.base import BASES

    for name in EXPERIMENTS:
        result = quick(name)
        assert result.error is None, f"{name}: {result.error}"
        assert result.comparisons, f"{name} compares nothing"
        for comparison in result.comparisons:
            row = comparison.to_dict()
            assert row["basis"] in BASES and row["why"].strip(), (name, row["quantity"])
            assert (row["basis"] == "calibrated") == bool(row["parameter"]), (name, row["quantity"])
