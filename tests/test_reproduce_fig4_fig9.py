"""Tests of Fig. 4's start against mid-segment ringing measures and of Fig. 9's filter-constant sensitivity sweep."""

from __future__ import annotations

import numpy as np
import pytest

from lensmotion import designers
from lensmotion.capture import apply_psf, capture
from lensmotion.psf import PathPSF
from lensmotion.reproduce import Context
from lensmotion.reproduce import fig4, fig9
from lensmotion.reproduce.common import dn_to_radiance, lens_path
from lensmotion.scenes import led_scene, night_scene
from lensmotion.units import Optics




def _table(result, title_start):
    (table,) = [table for table in result.tables if table.title.startswith(title_start)]
    return table


# ----------------------------------------------------------------------------------------------------- Fig. 4


def _parabolic_boundaries_s():
    program = designers.parabolic(fig4._EXPOSURE_S, fig4._DISPLACEMENT, fig4._N_SEGMENTS, axis="y")
    boundaries_s = program.waypoint_times_s - program.exposure_start_s
    return program, boundaries_s[(boundaries_s >= 0) & (boundaries_s < fig4._EXPOSURE_S - 1e-9)]


def test_segment_windows_are_equal_apart_and_in_the_middle_third():
    _, boundaries_s = _parabolic_boundaries_s()
    assert boundaries_s.size == fig4._N_SEGMENTS
    windows = fig4.segment_windows(boundaries_s, fig4._EXPOSURE_S, fig4._WINDOW_S)
    ends_s = np.append(boundaries_s[1:], fig4._EXPOSURE_S)
    for (start_window, mids), begin_s, end_s in zip(windows, boundaries_s, ends_s):
        length_s = end_s - begin_s
        assert start_window == pytest.approx((begin_s, begin_s + fig4._WINDOW_S))
        assert mids.shape == (1, 2)  # a parabolic segment holds exactly one window in its middle third
        assert np.allclose(mids[:, 1] - mids[:, 0], fig4._WINDOW_S)
        assert mids[0, 0] >= start_window[1] - 1e-12, "mid-segment window overlaps the start window"
        assert mids[0, 0] >= begin_s + length_s / 3 - 1e-3 and mids[-1, 1] <= begin_s + 2 * length_s / 3 + 1e-3
        assert 0.5 * (mids[0, 0] + mids[-1, 1]) == pytest.approx(0.5 * (begin_s + end_s))
    # One long segment (the linear motion) is tiled in its middle third by back-to-back windows.
    ((start_window, mids),) = fig4.segment_windows([0.0], 0.3, 0.012)
    assert len(mids) == 8 and np.allclose(mids[1:, 0], mids[:-1, 1])
    assert mids[0, 0] >= 0.1 - 1e-9 and mids[-1, 1] <= 0.2 + 1e-9
    with pytest.raises(ValueError, match="would overlap"):
        fig4.segment_windows([0.0, 0.03], 0.06, 0.011)


def test_sign_test_count():
    # P(X >= 7 | 8, 1/2) = 9/256 < 0.05 <= P(X >= 6) = 37/256; 5 of 5 is 1/32; 4 pairs can never reach 0.05.
    assert fig4.sign_test_count(8) == 7
    assert fig4.sign_test_count(5) == 5
    assert fig4.sign_test_count(4) == 5
    assert fig4.sign_test_count(1) == 2


def _synthetic_residual(times_s, boundaries_s, rng, ringing_px):
    """A steady 90 Hz wobble and white noise, plus a decaying 250 Hz ringing of ``ringing_px`` after each start."""
    residual = 0.05 * np.sin(2 * np.pi * 90 * times_s) + rng.normal(0.0, 0.02, times_s.size)
    for start_s in boundaries_s:
        after = np.clip(times_s - start_s, 0.0, None)
        residual += np.where(times_s >= start_s, ringing_px * np.exp(-after / 0.004) * np.cos(2 * np.pi * 250 * after),
                             0.0)
    return residual


def test_ringing_measures_tell_start_ringing_from_a_steady_wobble():
    _, boundaries_s = _parabolic_boundaries_s()
    times_s = np.arange(2.0, 298.0) * 1e-3
    rng = np.random.default_rng(4)
    noise = rng.normal(0.0, 0.02, times_s.size)
    ringing = fig4.ringing_measures(times_s, _synthetic_residual(times_s, boundaries_s, rng, 0.5), noise,
                                    boundaries_s, fig4._EXPOSURE_S)
    assert ringing["starts_above_mid"] == fig4._N_SEGMENTS >= ringing["sign_test_count"] == 7
    assert ringing["start_over_mid"] > 3
    # The detection threshold comes from the noise series alone: twice its median peak-to-peak.
    assert ringing["threshold_px"] == pytest.approx(2 * ringing["noise_pp_px"])
    assert 2.5 * 0.02 < ringing["noise_pp_px"] < 5 * 0.02
    # Without ringing, the same steady wobble shows no start effect: no sign-test pass, ratio near 1.
    steady = fig4.ringing_measures(times_s, _synthetic_residual(times_s, boundaries_s, rng, 0.0), noise,
                                   boundaries_s, fig4._EXPOSURE_S)
    assert steady["starts_above_mid"] < steady["sign_test_count"]
    assert 0.6 < steady["start_over_mid"] < 1.6
    # A perfect path (zero residual) has zero peak-to-peak everywhere.
    flat = fig4.ringing_measures(times_s, np.zeros_like(times_s), noise, boundaries_s, fig4._EXPOSURE_S)
    assert np.all(flat["start_px"] == 0) and np.all(flat["mid_windows_px"] == 0) and flat["starts_above_mid"] == 0
    # Missing samples (NaN) are skipped, and a window with fewer than 3 samples gives no value.
    assert np.isnan(fig4.peak_to_peak_px(times_s, np.full_like(times_s, np.nan), (0.0, 0.012)))
    assert fig4.peak_to_peak_px(times_s, times_s, (0.0, 0.012)) == pytest.approx(0.009)  # samples at 2 .. 11 ms


def _led_scene(optics):
    rows = 2 * int(abs(optics.positions_to_px(fig4._DISPLACEMENT)) / 2) + 72
    cols = int(fig4._LED_VELOCITY_PX_PER_S * fig4._EXPOSURE_S) + 120
    return led_scene((rows, cols), velocity_px_per_s=(fig4._LED_VELOCITY_PX_PER_S, 0.0), start_rc=(rows / 2.0, 60.0),
                     level=300.0)


def test_ideal_lens_path_shows_no_ringing_in_the_captures():
    """Through the ideal path the residual is the centroid's noise and bias only: no window reaches the detection
    threshold in the middle of a segment, and starts are no larger than mid-segment windows beyond chance."""
    optics = Optics()
    scene = _led_scene(optics)
    program, _ = _parabolic_boundaries_s()
    passes = crossings = windows = 0
    seeds = range(40)
    for seed in seeds:
        trace = fig4._trace(Context(".", quick=True, seed=seed, progress=False), "parabolic", program, scene, optics,
                            source="ideal")
        ringing = trace["ringing"]
        assert np.all(trace["path_error_px"] == 0)
        assert ringing["start_px"].size == fig4._N_SEGMENTS
        crossings += int(np.count_nonzero(ringing["mid_windows_px"] >= ringing["threshold_px"]))
        windows += ringing["mid_windows_px"].size
        assert np.median(ringing["start_px"]) < ringing["threshold_px"]
        assert 0.5 < ringing["start_over_mid"] < 2.0
        passes += ringing["starts_above_mid"] >= ringing["sign_test_count"]
    # The sign test's false-positive rate is about 5% a seed (measured: 13 of 256 seeds with the native noise, 8 of 256
    # with numpy's): more than 8 of 40 has a chance below 0.1% at that rate (these seeds give 7).
    assert passes <= 8, f"{passes} of {len(seeds)} seeds"
    # A mid-segment window reaches the threshold by chance only rarely (noise alone, no ringing anywhere).
    assert crossings <= 0.02 * windows, f"{crossings} of {windows} mid-segment windows at the threshold"


def test_fig4_rows_and_tables(quick):
    result = quick("fig4")
    assert all(comparison.basis == "prediction" and comparison.parameter is None for comparison in result.comparisons)
    (specific,) = [c for c in result.comparisons if c.quantity.startswith("ringing specific to segment starts")]
    above, total = (int(word) for word in specific.lensmotion.split(" of "))
    assert total == fig4._N_SEGMENTS and specific.agrees == (above >= fig4.sign_test_count(total))
    detection = [c for c in result.comparisons if "detection only" in c.tolerance]
    assert len(detection) == 3
    table = _table(result, "Trajectory residuals")
    headers = table.headers
    by_motion = {row[0]: dict(zip(headers, row)) for row in table.rows}
    parabolic = by_motion["parabolic"]
    assert parabolic["start / mid-segment (medians)"] == pytest.approx(
        parabolic["start median p-p (px)"] / parabolic["mid-segment median p-p (px)"])
    assert parabolic["detection threshold (px)"] == pytest.approx(2 * parabolic["noise-only median p-p (px)"])
    assert by_motion["linear"]["mid-segment windows"] == 8 and parabolic["mid-segment windows"] == 8
    # The simulated lens rings after segment starts: the lens path itself (no image) shows it as well.
    assert parabolic["start / mid-segment, true lens path (no image)"] > 1.5
    segments = _table(result, "Parabolic N_s")
    assert len(segments.rows) == fig4._N_SEGMENTS
    assert sum(row[1] > row[2] for row in segments.rows) == above


# ----------------------------------------------------------------------------------------------------- Fig. 9


def test_filter_components_rebuild_the_full_kernel():
    rng = np.random.default_rng(2)
    image = rng.uniform(0.0, 1.0, (37, 53))
    length, beta, width = 25, 1.3, 6.0
    streaks, halo = fig9.filter_components(image, length_px=length, falloff_exponent=beta, scatter_width_px=width,
                                           workers=1)
    kernel = fig9.cross_filter_kernel(0.2, length_px=length, falloff_exponent=beta, scatter_fraction=0.05,
                                      scatter_width_px=width)
    full = apply_psf(image, PathPSF(kernel, (float(length), float(length))), workers=1)
    assert np.allclose(0.75 * image + 0.2 * streaks + 0.05 * halo, full, rtol=0, atol=1e-12)
    # Each part carries all the light (a flat image stays flat) and is cached by its constants.
    cache = {}
    flat_streaks, flat_halo = fig9.filter_components(np.ones((20, 30)), length_px=40, cache=cache, workers=1)
    assert np.allclose(flat_streaks, 1.0) and np.allclose(flat_halo, 1.0)
    assert set(cache) == {("streaks", 40, fig9._FALLOFF_EXPONENT), ("halo", 40, fig9._SCATTER_WIDTH_PX)}
    assert fig9.filter_components(np.zeros((20, 30)), length_px=40, cache=cache, workers=1)[0] is flat_streaks


def test_halo_kernel():
    halo = fig9.halo_kernel(20, 5.0)
    assert halo.shape == (41, 41) and halo.sum() == pytest.approx(1.0)
    assert halo[20, 20] == halo.max() and halo[0, 0] == 0.0  # cut at r = 20
    assert halo[20, 25] / halo[20, 20] == pytest.approx(2.0**-1.5)  # (1 + (r / w)^2)^(-3/2) at r = w
    with pytest.raises(ValueError, match="scatter_width_px"):
        fig9.halo_kernel(20, 0.0)


@pytest.fixture(scope="module")
def night():
    """A small night scene, its text box and the text measures of an ideal '+' lens-motion capture."""
    optics = Optics()
    shape = (240, 480)
    scene = night_scene(shape)
    box = fig9._text_box(scene, shape)
    path = lens_path(designers.cross(fig9._EXPOSURE_S, fig9._ARM_POSITIONS, fraction=fig9._FRACTION), "ideal", None)
    lens = dn_to_radiance(capture(scene, path, optics=optics, workers=1, rng=5))
    return scene, box, fig9._mid_tone(lens, box), optics


def test_sweep_point_verdict_moves_with_the_scatter(night):
    scene, box, lens_measures, optics = night
    cache = {}

    def point(**constants):
        return fig9.sweep_point(scene, box, lens_measures, 18, optics=optics, seed=7, cache=cache, workers=1,
                                length_px=150, **constants)

    # A steep (1/r^2) streak matched to the emulation needs about its 10% only: with no scatter the filter keeps
    # as much light sharp as the ideal '+' path and the lens motion is not sharper.
    clean = point(falloff_exponent=2.0, scatter_fraction=0.0)
    assert clean["core"] == pytest.approx(1.0 - clean["streak_fraction"]) and clean["core"] > 0.89
    assert not clean["holds"] and clean["contrast_ratio"] < 1.0
    # Strong scatter veils the text: the verdict turns in the lens motion's favour on both measures.
    veiled = point(falloff_exponent=2.0, scatter_fraction=0.2)
    assert veiled["streak_fraction"] == clean["streak_fraction"]
    assert veiled["holds"] and veiled["contrast_ratio"] > clean["contrast_ratio"] + 0.05
    assert veiled["energy_ratio"] > 1.3 * clean["energy_ratio"]
    assert veiled["contrast_ratio"] == pytest.approx(lens_measures[0] / veiled["contrast"])
    # A shallower streak must carry more light for the same near-arm match, which also veils the text.
    shallow = point(falloff_exponent=1.0, scatter_fraction=0.0)
    assert shallow["streak_fraction"] > clean["streak_fraction"] + 0.05
    assert shallow["contrast_ratio"] > clean["contrast_ratio"]
    with pytest.raises(ValueError, match="no light in the sharp core"):
        fig9.sweep_point(scene, box, lens_measures, 18, optics=optics, seed=7, length_px=1200,
                         falloff_exponent=0.5, scatter_fraction=0.1, workers=1)


def test_sweep_design():
    full, reduced = fig9.sweep_design(False), fig9.sweep_design(True)
    assert len(full) == 13 and len(reduced) == 10
    for design in (full, reduced):
        assert all(set(point) <= set(fig9.GUESSED_CONSTANTS) for point in design)
        assert all(point.get(name, default) == default
                   for name, default in fig9.GUESSED_CONSTANTS.items() for point in design[:1])
    for name, default in fig9.GUESSED_CONSTANTS.items():
        values = {point.get(name, default) for point in full}
        assert values == {0.5 * default, default, 2 * default}, name
    assert 2 * fig9._STREAK_LENGTH_PX not in {point.get("length_px") for point in reduced}


def test_fig9_sweep_rows_and_table(quick):
    result = quick("fig9")
    bases = {c.quantity.split(":")[0]: (c.basis, c.parameter) for c in result.comparisons}
    assert bases["share of the light within 1 px of the rest point (simulated '+' path)"] == ("calibrated", "fraction")
    assert bases["streaks next to a highlight"] == ("calibrated", "streak_fraction")
    table = _table(result, "Sensitivity of the verdict")
    assert len(table.rows) == len(fig9.sweep_design(True))
    verdicts = [row[-1] for row in table.rows]
    assert all(row[-1] == ("yes" if row[7] > 1 else "no") for row in table.rows)
    (sweep,) = [c for c in result.comparisons if c.quantity.startswith("contrast verdict across the sweep")]
    assert sweep.lensmotion == f"{verdicts.count('yes')} of {len(verdicts)}"
    assert sweep.agrees == (verdicts.count("yes") == len(verdicts))
    # The sweep's defaults point is the main comparison (the same filter capture).
    (main,) = [c for c in result.comparisons if c.quantity.startswith("Michelson contrast of the text region")]
    assert table.rows[0][0] == "defaults" and table.rows[0][7] == pytest.approx(main.lensmotion, rel=1e-12)
    guessed = next(paragraph for paragraph in result.summary if paragraph.startswith("Guessed constants"))
    assert f"{fig9._STREAK_LENGTH_PX} px" in guessed and f"{fig9._SCATTER_FRACTION:g}" in guessed
