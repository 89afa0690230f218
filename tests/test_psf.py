"""Tests of lensmotion.psf against the closed forms of theory reference 1.2, 1.3 and 1.8 (T1-T6, T8, T9)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special

from lensmotion import designers, psf, units
from lensmotion.invariance import invariance_distance
from lensmotion.program import MotionProgram, Segment

OPTICS = units.Optics()
G = OPTICS.px_per_position
CENTRE = float(units.CENTRE_POSITION)
EXPOSURE_S = 0.3
LENGTH_PX = 178.0
V_MAX_PX_PER_S = 4.0 * LENGTH_PX / EXPOSURE_S


def continuous_parabola(n_samples, *, exposure_s=EXPOSURE_S, length_px=LENGTH_PX, delta_s=0.0):
    """Mid-interval samples of x_L(t) = 2048 + d (2 (t + delta) / T - 1)^2 with d = N / g (vertex at the centre)."""
    times_s = (np.arange(n_samples) + 0.5) * exposure_s / n_samples
    lens_positions = CENTRE + length_px / G * (2.0 * (times_s + delta_s) / exposure_s - 1.0) ** 2
    return times_s, lens_positions


def vertex_px(velocity_px_per_s, *, exposure_s=EXPOSURE_S, length_px=LENGTH_PX):
    """Closed-form vertex of s(t) + v t: the mid-exposure position v T / 2 minus the offset v^2 T^2 / (16 N)."""
    v = velocity_px_per_s
    return v * exposure_s / 2.0 - v**2 * exposure_s**2 / (16.0 * length_px)


def vertex_aligned_psf(velocity_px_per_s, n_samples, bin_px, *, length_px=LENGTH_PX, shift_px=0.0):
    """Continuous-parabola PSF with the vertex moved to ``shift_px`` (area splatting)."""
    times_s, lens = continuous_parabola(n_samples, length_px=length_px)
    displacement = psf.relative_displacement_px(times_s, lens, velocity_px_per_s)
    displacement[:, 0] -= vertex_px(velocity_px_per_s, length_px=length_px) - shift_px
    return psf.displacement_psf(displacement, bin_px=bin_px, splat="area")


def l1_aligned(first, second):
    """L1 distance of two 1D profiles whose index 0 is the same displacement."""
    size = max(len(first), len(second))
    a = np.zeros(size)
    b = np.zeros(size)
    a[:len(first)] = first
    b[:len(second)] = second
    return float(np.abs(a - b).sum())


# --- T1: every path PSF sums to one -----------------------------------------------------------------------------


PROGRAMS = {
    "parabolic": lambda: designers.parabolic(0.3, 1000, 20),
    "parabolic_odd_y": lambda: designers.parabolic(0.3, 700, 15, axis="y", direction=-1),
    "linear": lambda: designers.linear(0.2, (1500.0, 2000.0), (2600.0, 2300.0)),
    "hold": lambda: designers.hold(0.1),
    "cross": lambda: designers.cross(1.0, 300),
    "star": lambda: designers.star(1.0, 200, 6, angle_deg=15.0),
    "circle": lambda: designers.circle(0.3, 150),
}


@pytest.mark.parametrize("name", sorted(PROGRAMS))
@pytest.mark.parametrize("velocity", [(0.0, 0.0), (850.0, -300.0), (-2500.0, 40.0)])
@pytest.mark.parametrize("splat,bin_px", [("bilinear", 1.0), ("area", 1.0), ("bilinear", 0.5), ("area", 0.25)])
def test_t1_path_psfs_sum_to_one(name, velocity, splat, bin_px):
    kernel = psf.program_psf(PROGRAMS[name](), velocity, rate_hz=5000, bin_px=bin_px, splat=splat)
    assert kernel.kernel.dtype == np.float64
    assert abs(kernel.kernel.sum() - 1.0) < 1e-9
    assert kernel.kernel.min() >= 0.0
    assert kernel.bin_px == bin_px


def test_program_psf_is_path_psf_of_the_exposure_path():
    program = designers.parabolic(0.3, 600, 12, axis="y")
    times_s, positions = program.exposure_path(8000)
    direct = psf.path_psf(times_s, positions, (120.0, 40.0))
    via_program = psf.program_psf(program, (120.0, 40.0), rate_hz=8000)
    np.testing.assert_array_equal(direct.kernel, via_program.kernel)
    assert direct.origin_rc == via_program.origin_rc


def test_relative_displacement_matches_closed_form():
    times_s = np.linspace(0.0, 0.3, 7)
    lens = np.stack([2048 + 100 * np.sin(times_s), 1900 + 50 * times_s], axis=1)
    optics = units.Optics(px_per_position=-0.2)
    displacement = psf.relative_displacement_px(times_s, lens, (300.0, -50.0), optics=optics,
                                                reference_positions=(2000.0, 1900.0))
    expected_x = -0.2 * (lens[:, 0] - 2000.0) + 300.0 * times_s
    expected_y = -0.2 * (lens[:, 1] - 1900.0) - 50.0 * times_s
    np.testing.assert_allclose(displacement, np.stack([expected_x, expected_y], axis=1), rtol=0, atol=1e-12)
    # A scalar velocity is v_x only; a 1D lens path moves x only.
    scalar = psf.relative_displacement_px(times_s, lens[:, 0], 300.0)
    np.testing.assert_allclose(scalar[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(scalar[:, 0], G * (lens[:, 0] - CENTRE) + 300.0 * times_s, atol=1e-12)


def test_bilinear_splat_keeps_the_centroid_and_puts_weight_on_neighbours(rng):
    displacement = rng.normal(scale=[4.0, 2.5], size=(500, 2))
    weights = rng.uniform(0.1, 1.0, size=500)
    kernel = psf.displacement_psf(displacement, weights=weights, bin_px=0.5, splat="bilinear")
    expected = np.average(displacement, axis=0, weights=weights)
    np.testing.assert_allclose(kernel.shift_px, expected, rtol=0, atol=1e-9)

    single = psf.displacement_psf(np.array([[0.25, -1.5]]), splat="bilinear")
    np.testing.assert_allclose(single.kernel, [[0.375, 0.125], [0.375, 0.125]], atol=1e-15)
    # Bin (0, 0) of the kernel is displacement (0, -2): zero displacement sits at row 2, column 0.
    assert single.origin_rc == (2.0, 0.0)


def test_area_splat_uses_half_open_bins():
    kernel = psf.displacement_psf(np.array([-0.5, 0.49, 0.5, 1.2, 2.51]), splat="area")
    # Bins [k - 1/2, k + 1/2): k = 0 gets -0.5 and 0.49, k = 1 gets 0.5 and 1.2, k = 3 gets 2.51.
    np.testing.assert_allclose(kernel.kernel, [[0.4, 0.4, 0.0, 0.2]], atol=1e-15)
    assert kernel.origin_rc == (0.0, 0.0)
    coarse = psf.displacement_psf(np.array([0.0, 0.9, 1.1, -1.0]), bin_px=2.0, splat="area")
    np.testing.assert_allclose(coarse.kernel, [[0.75, 0.25]], atol=1e-15)
    assert coarse.origin_rc == (0.0, 0.0)


def test_profile_and_shift_of_a_2d_kernel():
    kernel = psf.displacement_psf(np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 2.0]]), splat="area")
    np.testing.assert_allclose(kernel.profile("x"), [2 / 3, 0, 0, 1 / 3])
    np.testing.assert_allclose(kernel.profile("y"), [2 / 3, 0, 1 / 3])
    np.testing.assert_allclose(kernel.shift_px, (1.0, 2 / 3), atol=1e-12)
    with pytest.raises(ValueError, match="axis"):
        kernel.profile("z")


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"displacement_px": np.array([0.0, np.nan])}, "NaN"),
        ({"displacement_px": np.zeros((0, 2))}, "shape"),
        ({"displacement_px": np.zeros((3, 3))}, "shape"),
        ({"displacement_px": np.zeros(3), "bin_px": 0.0}, "bin_px"),
        ({"displacement_px": np.zeros(3), "weights": np.ones(2)}, "weights"),
        ({"displacement_px": np.zeros(3), "weights": -np.ones(3)}, "weights"),
        ({"displacement_px": np.zeros(3), "splat": "gaussian"}, "splat"),
    ],
)
def test_displacement_psf_rejects_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        psf.displacement_psf(**kwargs)


def test_relative_displacement_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="lens_positions"):
        psf.relative_displacement_px(np.zeros(4), np.zeros((3, 2)))


# --- the 1/sqrt model and T2 ------------------------------------------------------------------------------------


def test_sqrt_psf_sampled_and_its_norms():
    n = 178
    harmonic = special.digamma(n + 1) + np.euler_gamma
    taps = psf.sqrt_psf(n)
    assert taps.shape == (n,)
    np.testing.assert_allclose(taps * np.sqrt(np.arange(1, n + 1)), taps[0], rtol=1e-12)
    # L1 norm of 1/sqrt(i) for N = 178 is 25.26 and the L2 norm sqrt(H_178) = 2.400 (theory reference 1.3).
    assert 1.0 / taps[0] == pytest.approx(25.26, abs=0.005)
    energy = psf.sqrt_psf(n, normalization="energy")
    assert np.sum(energy**2) == pytest.approx(1.0, rel=1e-12)
    assert 1.0 / energy[0] == pytest.approx(np.sqrt(harmonic), rel=1e-12)
    assert 1.0 / energy[0] == pytest.approx(2.400, abs=0.0005)


def test_sqrt_psf_pixel_integrated_closed_form():
    taps = psf.sqrt_psf(44, kind="pixel_integrated")
    i = np.arange(1, 45)
    np.testing.assert_allclose(taps, (np.sqrt(i) - np.sqrt(i - 1)) / np.sqrt(44), rtol=1e-12)
    assert taps.sum() == pytest.approx(1.0, abs=1e-12)
    assert taps[0] / taps[1] == pytest.approx(1 + np.sqrt(2), rel=1e-12)


@pytest.mark.parametrize(
    "args,kwargs,message",
    [
        ((0,), {}, "length_px"),
        ((17.5,), {}, "length_px"),
        ((10,), {"kind": "fitted"}, "kind"),
        ((10,), {"normalization": "max"}, "normalization"),
    ],
)
def test_sqrt_psf_rejects_bad_input(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        psf.sqrt_psf(*args, **kwargs)


def test_t2_continuous_parabola_gives_pixel_integrated_taps():
    # Vertex at -0.5 px: area bins [k - 1/2, k + 1/2) then hold displacements xi in [k, k + 1), i.e. tap i = k + 1.
    times_s, lens = continuous_parabola(400_000)
    kernel = psf.path_psf(times_s, lens, 0.0, reference_positions=(CENTRE + 0.5 / G, CENTRE), splat="area")
    expected = psf.sqrt_psf(178, kind="pixel_integrated")
    assert kernel.kernel.shape == (1, 178)
    assert kernel.origin_rc == (0.0, 0.0)
    np.testing.assert_allclose(kernel.kernel[0], expected, rtol=0, atol=2e-5)
    assert kernel.kernel.sum() == pytest.approx(1.0, abs=1e-12)
    assert kernel.kernel[0, 0] / kernel.kernel[0, 1] == pytest.approx(2.4142, abs=0.002)


# --- T3 and 3.11 item 4: invariance of the continuous parabola inside the range --------------------------------


@pytest.mark.parametrize("ratio", [0.1, 0.25, 0.5, 0.95])
def test_t3_vertex_aligned_l1_distance_support_and_offset(ratio):
    velocity = ratio * V_MAX_PX_PER_S
    static = vertex_aligned_psf(0.0, 200_000, 0.05)
    moving = vertex_aligned_psf(velocity, 200_000, 0.05)
    tolerance = 0.005 if ratio <= 0.5 else 0.01
    # Both kernels start at the vertex (bin 0), so index-by-index comparison is the vertex-aligned L1 distance.
    assert l1_aligned(moving.profile(), static.profile()) == pytest.approx(ratio, abs=tolerance)
    assert moving.kernel.shape[1] * 0.05 == pytest.approx(LENGTH_PX * (1 + ratio) ** 2, abs=0.2)
    # Where the peak lands without alignment: v T / 2 - v^2 T^2 / (16 N).
    times_s, lens = continuous_parabola(200_000)
    raw = psf.path_psf(times_s, lens, velocity, bin_px=0.05, splat="area")
    peak_px = (np.argmax(raw.profile()) - raw.origin_rc[1]) * 0.05
    offset_px = peak_px - velocity * EXPOSURE_S / 2
    assert offset_px == pytest.approx(-(velocity**2) * EXPOSURE_S**2 / (16 * LENGTH_PX), abs=0.1)


def test_beyond_v_max_the_vertex_is_lost():
    static = vertex_aligned_psf(0.0, 200_000, 0.05)
    inside = vertex_aligned_psf(0.95 * V_MAX_PX_PER_S, 200_000, 0.05)
    times_s, lens = continuous_parabola(200_000)
    outside = psf.path_psf(times_s, lens, 1.05 * V_MAX_PX_PER_S, bin_px=0.05, splat="area")
    # Inside the range the 1/sqrt peak stays. Outside, the slowest relative speed is 0.05 v_max = 0.2 N / T, so a
    # 0.05 px bin holds at most 0.05 / (0.2 N) = 1.4e-3, a ninth of the static kernel's vertex bin (1.2e-2).
    assert inside.kernel.max() == pytest.approx(static.kernel.max(), rel=0.02)
    assert outside.kernel.max() < 0.15 * static.kernel.max()
    # No relative rest point: the displacement is monotone, so the kernel is a chirp over its whole support.
    assert outside.kernel.shape[1] * 0.05 == pytest.approx(
        1.05 * V_MAX_PX_PER_S * EXPOSURE_S, abs=0.2)


# --- T4: at |v| = v_max one branch over 4N ----------------------------------------------------------------------


def test_t4_single_branch_at_the_edge_of_the_range():
    times_s, lens = continuous_parabola(400_000)
    displacement = psf.relative_displacement_px(times_s, lens, V_MAX_PX_PER_S)
    # The vertex is at t = 0 where s + v t = N; put it at -0.5 px so bins hold (i - 1, i].
    displacement[:, 0] -= LENGTH_PX + 0.5
    kernel = psf.displacement_psf(displacement, splat="area")
    assert kernel.kernel.shape == (1, 4 * 178)
    np.testing.assert_allclose(kernel.kernel[0], psf.sqrt_psf(4 * 178, kind="pixel_integrated"), rtol=0, atol=2e-5)

    fine = psf.path_psf(times_s, lens, V_MAX_PX_PER_S, bin_px=0.05, splat="area")
    frequencies, modulation = psf.mtf(fine)
    band = (frequencies >= 0.05) & (frequencies <= 0.5)
    ratio = modulation[band] ** 2 * 8 * LENGTH_PX * frequencies[band]
    assert ratio.mean() == pytest.approx(0.25, abs=0.02)
    assert 0.2 < ratio.min() and ratio.max() < 0.3


# --- T5: the 1/|f| spectrum ---------------------------------------------------------------------------------------


def test_t5_spectrum_follows_the_bound_inside_the_range():
    means = []
    table = {0.0: [0.86, 0.91, 1.05, 0.97], 0.25: [0.88, 0.92, 0.99, 0.98], 0.5: [1.06, 1.08, 1.00, 1.05]}
    for ratio_v, expected in table.items():
        times_s, lens = continuous_parabola(400_000)
        kernel = psf.path_psf(times_s, lens, ratio_v * V_MAX_PX_PER_S, bin_px=0.05, splat="area")
        frequencies, modulation = psf.mtf(kernel)
        band = (frequencies >= 0.05) & (frequencies <= 0.5)
        ratio = modulation[band] ** 2 * 8 * LENGTH_PX * frequencies[band]
        assert ratio.min() >= 0.7 and ratio.max() <= 1.35
        means.append(ratio.mean())
        # Direct DFT at the table's frequencies (theory reference 1.2) gives the same ratios.
        centres = (np.arange(kernel.kernel.shape[1]) - kernel.origin_rc[1]) * 0.05
        for frequency, value in zip((0.05, 0.1, 0.25, 0.5), expected):
            spectrum = np.sum(kernel.kernel[0] * np.exp(-2j * np.pi * frequency * centres))
            assert abs(spectrum) ** 2 * 8 * LENGTH_PX * frequency == pytest.approx(value, abs=0.03)
    assert np.mean(means) == pytest.approx(1.0, abs=0.05)


# --- MTF and T6: the static-camera box ----------------------------------------------------------------------------


def test_mtf_of_a_box_is_the_dirichlet_kernel():
    length = 12
    frequencies, modulation = psf.mtf(np.ones(length), n_samples=1024)
    assert frequencies[-1] == pytest.approx(0.5)
    inner = frequencies[1:]
    expected = np.abs(np.sin(np.pi * inner * length) / (length * np.sin(np.pi * inner)))
    np.testing.assert_allclose(modulation[1:], expected, atol=1e-12)
    assert modulation[0] == 1.0
    # 2D kernels are projected; a PathPSF brings its own bin size.
    _, projected = psf.mtf(np.ones((3, length)), n_samples=1024)
    np.testing.assert_allclose(projected, modulation, atol=1e-15)
    fine = psf.displacement_psf(np.arange(length) * 0.5, bin_px=0.5, splat="area")
    fine_frequencies, _ = psf.mtf(fine, n_samples=1024)
    assert fine_frequencies[-1] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "args,kwargs,message",
    [
        ((np.zeros(5),), {}, "non-zero"),
        ((np.ones(5),), {"n_samples": 4}, "n_samples"),
        ((np.ones((2, 2, 2)),), {}, "1D or 2D"),
    ],
)
def test_mtf_rejects_bad_input(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        psf.mtf(*args, **kwargs)


@pytest.mark.parametrize("source", ["hold", "linear"])
def test_t6_static_camera_box_has_zeros_at_k_over_l(source):
    length_px = 178.0
    if source == "hold":
        # Static lens, object at v = L / T: the ordinary motion blur of a static camera.
        kernel = psf.program_psf(designers.hold(0.3), length_px / 0.3, rate_hz=200_000, bin_px=0.05, splat="area")
    else:
        # Constant lens velocity over L / g positions: the same box for a static object.
        program = designers.linear(0.3, (CENTRE - 500.0, CENTRE), (CENTRE + 500.0, CENTRE))
        kernel = psf.program_psf(program, rate_hz=200_000, bin_px=0.05, splat="area")
    assert kernel.kernel.shape[1] * 0.05 == pytest.approx(length_px, abs=0.06)
    # Grid spacing 1 / (n 0.05) = 1 / 1424 cycles/px puts k / 178 = 8k / 1424 on the grid.
    frequencies, modulation = psf.mtf(kernel, n_samples=28_480)
    for k in range(1, 40):
        assert frequencies[8 * k] == pytest.approx(k / length_px)
        assert modulation[8 * k] < 2e-3
        # Half-way between zeros the sinc envelope 1 / (pi f L) is large.
        assert modulation[8 * k + 4] == pytest.approx(1 / (np.pi * (k + 0.5)), rel=0.02)


# --- T8: the N_s-segment parabola of the paper -------------------------------------------------------------------


def _position_psf(program, bin_positions, shift_positions=0.0, splat="area"):
    """PSF in lens positions (g = 1) with zero displacement at the vertex plus ``shift_positions``."""
    vertex = program.design["vertex_positions"]
    return psf.program_psf(program, optics=units.Optics(px_per_position=1.0),
                           reference_positions=(vertex[0] - shift_positions, vertex[1]), bin_px=bin_positions,
                           splat=splat)


@pytest.mark.parametrize("n_segments", [10, 12, 15, 20, 30])
def test_t8_segment_v_max_is_eq3(n_segments):
    program = designers.parabolic(EXPOSURE_S, 1000, n_segments)
    expected = 4 * 1000 / EXPOSURE_S * (1 - 1 / n_segments)
    assert program.max_segment_speed_positions_per_s() == pytest.approx(expected, rel=1e-12)
    assert designers.eq3_v_max_positions_per_s(EXPOSURE_S, 1000, n_segments) == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize("n_segments", [10, 12, 20, 30])
def test_t8_even_segments_put_2_over_ns_near_the_vertex(n_segments):
    d = 1000.0
    program = designers.parabolic(EXPOSURE_S, d, n_segments)
    near_vertex = 4 * d / n_segments**2
    bin_positions = near_vertex / 10
    # Shift by half a bin: area bin k then holds displacements [(k - 1) b, k b); bins 1..10 cover [0, 4d/N_s^2).
    kernel = _position_psf(program, bin_positions, shift_positions=bin_positions / 2)
    first_bin = int(round(kernel.origin_rc[1])) + 1
    mass = kernel.profile()[:first_bin + 10].sum()
    assert mass == pytest.approx(2 / n_segments, abs=1e-9)
    # For d = 250, N_s = 14 the first pixel holds 14.8% of the light (theory reference 1.3).
    # T = 0.28 s keeps the 14 segments at exactly 20 ms (the light shares do not depend on T).
    small = designers.parabolic(0.28, 250, 14)
    # Vertex at -0.5 px: area bin 0 = [-0.5, 0.5) px then holds the first pixel [0, 1) px from the vertex.
    pixel = psf.program_psf(small, reference_positions=(small.design["vertex_positions"][0] + 0.5 / G, CENTRE),
                            splat="area", rate_hz=100_000)
    assert pixel.origin_rc == (0.0, 0.0)
    # 2/14 from the two segments next to the vertex (0.908 px) plus (1 - 0.908) / (3.63 - 0.908) of the next two.
    assert pixel.profile()[0] == pytest.approx(0.148, abs=0.0005)


def test_t8_odd_segments_give_a_delta_at_d_over_ns_squared():
    d, n_segments = 1000.0, 15
    program = designers.parabolic(EXPOSURE_S, d, n_segments)
    stationary = d / n_segments**2
    bin_positions = stationary / 100
    kernel = _position_psf(program, bin_positions)
    profile = kernel.profile()
    index = int(round(kernel.origin_rc[1] + stationary / bin_positions))
    assert np.argmax(profile) == index
    assert profile[index] == pytest.approx(1 / n_segments, abs=2e-3)
    # The lens is stationary for the middle segment only: the rest of the bins hold much less.
    assert np.delete(profile, index).max() < 0.05 * profile[index]


# --- T9: a timing offset acts like a velocity --------------------------------------------------------------------


def _extended_parabola_program(delta_s, *, margin_s=0.03, d=LENGTH_PX / G):
    """Tick-per-segment parabola over [-margin, T + margin], exposure window shifted by ``delta_s``."""
    settle_s = 0.2
    ticks = np.arange(-round(margin_s * 1000), round((EXPOSURE_S + margin_s) * 1000) + 1)
    times_s = ticks / 1000.0
    positions = CENTRE - d / 2 + d * (2 * times_s / EXPOSURE_S - 1) ** 2
    segments = [Segment((positions[0], CENTRE), settle_s)]
    segments += [Segment((x, CENTRE), 0.001) for x in positions[1:]]
    return MotionProgram((positions[0], CENTRE), tuple(segments), exposure_start_s=settle_s + margin_s + delta_s,
                         exposure_s=EXPOSURE_S)


def origin_aligned_l1(first, second):
    """L1 distance of two PathPSF x profiles on the same bin grid, aligned on their zero-displacement bins."""
    offset = int(round(first.origin_rc[1] - second.origin_rc[1]))
    a, b = first.profile(), second.profile()
    if offset < 0:
        a, b, offset = b, a, -offset
    return l1_aligned(a, np.concatenate([np.zeros(offset), b]))


@pytest.mark.parametrize("delta_s", [0.005, -0.005, 0.012])
def test_t9_timing_offset_moves_2delta_over_t_into_the_tails(delta_s):
    lens_vertex = (CENTRE - LENGTH_PX / G / 2, CENTRE)
    shifted = psf.program_psf(_extended_parabola_program(delta_s), rate_hz=100_000, reference_positions=lens_vertex,
                              bin_px=0.25, splat="area")
    on_time = _extended_parabola_program(0.0)
    static = psf.program_psf(on_time, rate_hz=100_000, bin_px=0.25, splat="area")
    assert invariance_distance(shifted, static) == pytest.approx(2 * abs(delta_s) / EXPOSURE_S, abs=0.005)

    # s(t + delta) = s(t) + 2 A delta t + const: the offset is the velocity 2 A delta = 8 N delta / T^2 ...
    acceleration_px_per_s2 = 4 * LENGTH_PX / EXPOSURE_S**2
    equivalent_velocity = 8 * LENGTH_PX * delta_s / EXPOSURE_S**2
    # ... whose vertex, A delta T - A delta^2 past the lens vertex, is moved onto the shifted kernel's (at 0).
    vertex_shift_px = acceleration_px_per_s2 * (delta_s * EXPOSURE_S - delta_s**2)
    equivalent = psf.program_psf(on_time, equivalent_velocity, rate_hz=100_000, bin_px=0.25, splat="area",
                                 reference_positions=(lens_vertex[0] + vertex_shift_px / G, CENTRE))
    assert origin_aligned_l1(shifted, equivalent) < 0.005
    if delta_s == 0.005:
        # Theory reference 1.3: T = 300 ms, d = 1000, delta = 5 ms -> 79 px/s and 3.3% tail mass.
        assert equivalent_velocity == pytest.approx(79, abs=0.5)


# --- theory 3.11 item 3: the 1/sqrt fit recovers N = g d ---------------------------------------------------------


def fit_sqrt_length(profile, candidates):
    """Least-squares fit of a * B_N (sampled 1/sqrt(i), started at offset 0..2 of ``profile``) over N and a."""
    best = (np.inf, None)
    for length in candidates:
        taps = psf.sqrt_psf(int(length))
        for start in range(3):
            model = np.zeros(max(len(profile), start + length))
            model[start:start + length] = taps
            data = np.zeros_like(model)
            data[:len(profile)] = profile
            amplitude = model @ data / (model @ model)
            residual = float(np.sum((data - amplitude * model) ** 2))
            if residual < best[0]:
                best = (residual, int(length))
    return best[1]


@pytest.mark.parametrize("d,expected", [(250, 44), (500, 89), (1000, 178), (1500, 267)])
def test_sqrt_model_fit_recovers_g_times_d(d, expected):
    profile = psf.program_psf(designers.parabolic(EXPOSURE_S, d, 14)).profile()
    fitted = fit_sqrt_length(profile, range(int(0.6 * G * d), int(1.5 * G * d)))
    assert fitted == pytest.approx(expected, rel=0.03)
