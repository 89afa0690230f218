"""The beyond-the-paper comparison: its per-exposure figures against closed forms, and its quick run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lensmotion.reproduce import beyond
from lensmotion.reproduce.common import reproduction_optics


def test_transfer_of_a_box_and_a_delta_follow_their_closed_forms():
    frequencies = np.array([[0.1, 0.0], [0.25, 0.0], [0.0, 0.3], [0.2, 0.2]])
    np.testing.assert_allclose(beyond.transfer(np.ones((1, 1)), frequencies), 1.0)
    length = 8
    box = np.ones((1, length)) / length
    fx = frequencies[:, 0]
    expected = np.abs(np.where(fx == 0, 1.0, np.sin(np.pi * fx * length) / (length * np.sin(np.pi * fx + 1e-300))))
    np.testing.assert_allclose(beyond.transfer(box, frequencies), expected, atol=1e-12)
    assert beyond.transfer(box, np.array([[1 / length, 0.0]]))[0] < 1e-12, "a box's zero at 1 / L"


def test_effective_figures_count_light_and_add_frames_in_power():
    ring = beyond.ring_frequencies(n_directions=4, n_radii=5)
    delta = np.ones((1, 1))
    assert beyond.effective_figures([delta], [1.0], ring) == pytest.approx((1.0, 1.0))
    minimum, gain = beyond.effective_figures([delta], [0.5], ring)
    assert minimum == pytest.approx(math.sqrt(0.5)) and gain == pytest.approx(math.sqrt(2.0)), \
        "half the light: sqrt(2) more noise after deconvolution"
    assert beyond.effective_figures([delta, delta], [0.5, 0.5], ring) == pytest.approx((1.0, 1.0)), \
        "two sharp half exposures gather one exposure's information"
    box = np.ones((1, 10)) / 10
    assert beyond.effective_figures([box], [1.0], np.array([[0.1, 0.0]]))[1] == math.inf


def test_every_exposure_is_sized_to_cover_the_speed():
    from lensmotion.invariance2d import invariant_region
    from lensmotion.multiframe import joint_invariant_speed

    optics = reproduction_optics()
    designs = beyond.design_exposures(optics)
    speed = beyond._SPEED_PX_PER_S
    parabola = designs["parabola"][0]
    low, high = invariant_region(parabola, optics=optics).vertices_px_per_s[:, 0].min(), \
        invariant_region(parabola, optics=optics).vertices_px_per_s[:, 0].max()
    assert -low >= speed and high >= speed
    assert invariant_region(designs["circle"][0], optics=optics).inscribed_speed_px_per_s >= speed
    assert joint_invariant_speed(designs["pair"], optics=optics).speed_px_per_s >= speed
    assert sum(p.exposure_s for p in designs["pair"]) == pytest.approx(beyond._EXPOSURE_S)
    assert designs["coded"].open_fraction == 0.5 and designs["coded"].exposure_s == beyond._EXPOSURE_S


def test_beyond_quick_run_compares_all_five_exposures(quick):
    result = quick("beyond")
    table = result.tables[0]
    assert {row[0] for row in table.rows} == set(beyond.EXPOSURES)
    by_cell = {(row[0], row[1]): row for row in table.rows}
    assert by_cell[("box", "still")][2] == pytest.approx(1.0), "a still object through a still lens is sharp"
    assert by_cell[("box", "x, S")][2] < 0.01 < by_cell[("coded", "x, S")][2], "the code keeps the box's zeros open"
    assert by_cell[("parabola", "45 deg, S")][2] < by_cell[("pair", "45 deg, S")][2], \
        "off its axis the 1D parabola loses frequencies that the pair keeps"
    assert all(row[4] > 10 for row in table.rows), "every deblurred PSNR is computed"
    assert {c.basis for c in result.comparisons} <= {"prediction", "by_construction"}
