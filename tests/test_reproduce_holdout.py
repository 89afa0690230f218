"""What the reproduction's agreements rest on: row bases, g from one pair, the held-out noise model."""

from __future__ import annotations

import json

import pytest

from lensmotion import repeatability
from lensmotion.lens_model import PsdParams
from lensmotion.reproduce import holdout
from lensmotion.reproduce.base import BASES, Comparison, Context, ExperimentResult
from lensmotion.reproduce.common import G_FROM_ONE_PAIR, n_row_basis
from lensmotion.reproduce.report import basis_counts, render_markdown, write_report
from lensmotion.reproduce.table1 import _PAPER_D
from lensmotion.units import Optics


def test_a_comparison_must_say_what_its_agreement_rests_on():
    row = dict(experiment="x", quantity="q", paper=1.0, lensmotion=1.0, tolerance="t", agrees=True)
    with pytest.raises(TypeError):
        Comparison(**row)  # basis and why are required
    with pytest.raises(ValueError, match="basis must be one of"):
        Comparison(**row, basis="guess", why="w")
    with pytest.raises(ValueError, match="says why"):
        Comparison(**row, basis="prediction", why=" ")
    with pytest.raises(ValueError, match="names the parameter"):
        Comparison(**row, basis="calibrated", why="w")
    with pytest.raises(ValueError, match="only a calibrated row"):
        Comparison(**row, basis="prediction", why="w", parameter="g")
    assert Comparison(**row, basis="calibrated", why="w", parameter="g").to_dict()["parameter"] == "g"


def test_the_report_counts_agreeing_predictions_apart(tmp_path):
    result = ExperimentResult("x", "X")
    result.compare("a", 1, 1, "same", True, basis="prediction", why="held out")
    result.compare("b", 1, 2, "same", False, basis="prediction", why="held out")
    result.compare("c", 1, 1, "same", True, basis="calibrated", why="fitted", parameter="g")
    result.compare("d", 1, 1, "same", True, basis="by_construction", why="closed form")
    assert basis_counts([result]) == {"prediction": (1, 2), "calibrated": (1, 1), "by_construction": (1, 1)}
    markdown = render_markdown([result], {"quick": True, "seed": 1})
    assert "predictions agreeing (nothing in the model was set from these numbers)**: 1 of 2" in markdown
    assert "| c | 1 | 1 | same | yes | calibrated: g | fitted |" in markdown
    paths = write_report([result], tmp_path, {"quick": True, "seed": 1})
    rows = json.loads(paths["results"].read_text())
    assert [(row["basis"], row["parameter"]) for row in rows] == [
        ("prediction", None), ("prediction", None), ("calibrated", "g"), ("by_construction", None)]


def test_g_from_one_pair_makes_the_other_n_rows_predictions():
    default = Context("/tmp/unused")
    assert default.optics.px_per_position == pytest.approx(44 / 250) == G_FROM_ONE_PAIR
    assert n_row_basis(default, calibration_pair=True)["basis"] == "calibrated"
    assert n_row_basis(default)["basis"] == "prediction"
    mean_g = Context("/tmp/unused", optics=Optics(px_per_position=0.178))
    assert n_row_basis(mean_g)["basis"] == "calibrated" == n_row_basis(mean_g, calibration_pair=True)["basis"]
    other = Context("/tmp/unused", optics=Optics(px_per_position=-0.2))
    assert n_row_basis(other, calibration_pair=True)["basis"] == "prediction"
    for context in (default, mean_g, other):
        for pair in (True, False):
            basis = n_row_basis(context, calibration_pair=pair)
            Comparison("x", "q", 1, 1, "t", True, **basis)  # every combination is a valid row


def test_the_noise_model_through_two_values_reproduces_them_and_the_defaults_come_from_all_five():
    two = {d: _PAPER_D[d] for d in holdout.FIT_D}
    noise_lsb, jitter_s = repeatability.fit_noise_model(two, 0.3)
    for d, rmse in two.items():
        assert repeatability.predicted_rmse_positions(d, noise_lsb, jitter_s, 0.3) == pytest.approx(rmse, rel=1e-12)
    all_noise_lsb, all_jitter_s = repeatability.fit_noise_model(dict(_PAPER_D), 0.3)
    defaults = PsdParams()
    assert all_noise_lsb == pytest.approx(defaults.noise_sigma_lsb, abs=0.005)
    assert all_jitter_s == pytest.approx(defaults.timing_jitter_sigma_s, abs=0.5e-6)
    assert noise_lsb != pytest.approx(all_noise_lsb, abs=1e-3), "the held-out fit differs from the full one"
    assert repeatability.rms_speed_positions_per_s(1000, 0.3) == pytest.approx(4000 / (0.3 * 3 ** 0.5))


def test_the_noise_fit_refuses_what_it_cannot_fit():
    with pytest.raises(ValueError, match="two or more"):
        repeatability.fit_noise_model({500: 0.9}, 0.3)
    with pytest.raises(ValueError, match="negative"):
        repeatability.fit_noise_model({500: 1.2, 2500: 0.9}, 0.3)  # falls with d: negative jitter variance
    with pytest.raises(ValueError, match="negative"):
        repeatability.fit_noise_model({500: 0.3, 2500: 0.31}, 0.3)  # below the lens model's floor


def test_holdout_quick_run_labels_fits_and_predictions(quick):
    result = quick("holdout")
    assert {c.basis for c in result.comparisons} <= set(BASES)
    fitted = [c for c in result.comparisons if c.basis == "calibrated"]
    assert len(fitted) == 2 and all("d=500," in c.quantity or "d=2500," in c.quantity for c in fitted)
    predicted = [c for c in result.comparisons if c.basis == "prediction"]
    assert any("N_s=12" in c.quantity for c in predicted) and any("d=1500" in c.quantity for c in predicted)
    g_row = next(c for c in result.comparisons if "N = g d" in c.quantity)
    assert g_row.lensmotion == pytest.approx(abs(88 / 91 - 1)), "fig8's d = 500: g d = 88 against the paper's 91"
    assert all(value > 0.5 for value in (c.lensmotion for c in result.comparisons if "RMSE" in c.quantity))


def test_the_mount_resonance_rings_after_a_velocity_step_as_its_closed_form():
    import numpy as np

    from lensmotion.reproduce import mechanisms

    rate_hz, step_s, speed = 20_000.0, 0.01, 4000.0
    times_s = np.arange(0.0, 0.05, 1.0 / rate_hz)
    positions = 2048.0 + speed * np.clip(times_s - step_s, 0.0, None)
    gain, omega, zeta = 0.3, 2 * np.pi * mechanisms.RESONANCE_HZ, mechanisms.RESONANCE_DAMPING
    ringing = mechanisms.resonance_response(times_s, positions, gain)
    after = times_s - step_s
    damped = omega * np.sqrt(1 - zeta ** 2)
    expected = np.where(after > 0, -gain * speed / damped * np.exp(-zeta * omega * after) * np.sin(damped * after), 0)
    assert np.max(np.abs(ringing - expected)) < 0.02 * np.max(np.abs(expected))
    still = mechanisms.resonance_response(times_s, np.full_like(times_s, 2048.0), gain)
    assert np.all(still == 0), "a still element excites nothing"
    doubled = mechanisms.resonance_response(times_s, 2048.0 + 2 * (positions - 2048.0), gain)
    np.testing.assert_allclose(doubled, 2 * ringing, atol=1e-9, err_msg="the ringing is proportional to the step")


def test_mechanism_variants_change_only_their_own_parameters():
    from lensmotion.lens_model import LensParams
    from lensmotion.reproduce import mechanisms

    assert mechanisms.lens_variant("default") == LensParams()
    varied = mechanisms.lens_variant("psd_nonlinearity_3x")
    assert varied.psd.distortion_fraction == 0.03
    assert varied.mechanics == LensParams().mechanics and varied.coil == LensParams().coil
