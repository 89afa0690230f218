"""Tests of the native CCD kernel (native/src/lenssensor.c): its Poisson and normal samplers against scipy.stats,
its digitisation against the Python model's, and its refusals."""

import numpy as np
import pytest
import scipy.stats

from lensmotion import native_sensor
from lensmotion.sensor import SensorParams, electrons_to_dn, expose, noise_engine

pytestmark = pytest.mark.skipif(not native_sensor.available(),
                                reason=f"native sensor kernel not built: {native_sensor.load_error()}")

SEED = [11, 22, 33, 44]


def _poisson_bins(mean, draws):
    """Bins of whole counts with at least 20 expected draws each (the tails merged into the outer bins)."""
    low = int(scipy.stats.poisson.ppf(1e-9, mean))
    high = int(scipy.stats.poisson.isf(1e-9, mean)) + 1
    edges = [low]
    probability = 0.0
    for k in range(low, high):
        probability += scipy.stats.poisson.pmf(k, mean)
        if probability * draws >= 20:
            edges.append(k + 1)
            probability = 0.0
    edges[-1] = high
    return np.array(edges)


@pytest.mark.parametrize("mean", [0.02, 0.7, 4.5, 9.99, 10.0, 13.7, 37.5, 640.0, 2.5e4, 3.0e6])
def test_poisson_draws_follow_scipy_poisson_by_chi_square(mean):
    """Inversion below a mean of 10, PTRS (both squeezes and the exact test) above; a wrong constant in either
    shifts the histogram far beyond chance at this sample size."""
    draws = 200_000
    counts = native_sensor.poisson(np.full(draws, mean), SEED)
    assert counts.dtype == np.int64 and counts.min() >= 0
    edges = _poisson_bins(mean, draws)
    observed = np.histogram(counts, bins=edges)[0].astype(float)
    observed[0] += np.count_nonzero(counts < edges[0])
    observed[-1] += np.count_nonzero(counts >= edges[-1])
    cdf = scipy.stats.poisson.cdf(edges - 1, mean)
    expected = np.diff(cdf)
    expected[0] += cdf[0]
    expected[-1] += 1.0 - cdf[-1]
    expected *= draws / expected.sum()
    statistic, p_value = scipy.stats.chisquare(observed, expected)
    assert p_value > 1e-4, f"mean {mean}: chi-square {statistic:.1f} on {len(expected) - 1} dof"
    assert counts.mean() == pytest.approx(mean, abs=5 * np.sqrt(mean / draws))


def test_poisson_of_mixed_means_keeps_every_pixel_s_mean_and_variance():
    """Means changing from pixel to pixel, around the switch between the two samplers: the sum of the standardised
    draws of each mean is a standard normal, and their variance is 1."""
    rng = np.random.default_rng(0)
    levels = np.array([0.0, 0.3, 9.5, 10.0, 10.5, 120.0, 5000.0])
    means = levels[rng.integers(0, levels.size, 700_000)]
    counts = native_sensor.poisson(means, SEED)
    assert np.all(counts[means == 0.0] == 0)
    for level in levels[1:]:
        chosen = counts[means == level]
        standardised = (chosen - level) / np.sqrt(level)
        assert abs(standardised.mean()) * np.sqrt(chosen.size) < 4.5, level
        assert standardised.var() == pytest.approx(1.0, abs=0.03), level


def test_poisson_is_repeatable_from_its_seed_and_differs_across_seeds():
    means = np.linspace(0, 50, 1000)
    first = native_sensor.poisson(means, SEED)
    np.testing.assert_array_equal(first, native_sensor.poisson(means, SEED))
    assert np.count_nonzero(first != native_sensor.poisson(means, [11, 22, 33, 45])) > 500


def test_normal_draws_follow_scipy_norm_including_the_ziggurat_tail():
    draws = native_sensor.standard_normal(20_000_000, SEED)
    assert scipy.stats.kstest(draws[:1_000_000], "norm").pvalue > 1e-4
    for threshold in (1.0, 2.0, 3.0):
        share = np.count_nonzero(np.abs(draws) > threshold) / draws.size
        expected = 2 * scipy.stats.norm.sf(threshold)
        assert share == pytest.approx(expected, abs=5 * np.sqrt(expected / draws.size)), threshold
    assert np.count_nonzero(draws > 0) / draws.size == pytest.approx(0.5, abs=0.0006)
    # Beyond the base layer's edge r (Marsaglia and Tsang's 3.6541528853610088 for 256 layers) every draw comes
    # from the tail sampler: its share, and its shape given that it is in the tail.
    edge = 3.6541528853610088
    tail = np.abs(draws[np.abs(draws) > edge])
    expected_share = 2 * scipy.stats.norm.sf(edge)
    assert tail.size / draws.size == pytest.approx(expected_share, abs=5 * np.sqrt(expected_share / draws.size))
    conditional = scipy.stats.kstest(tail, lambda t: 1.0 - scipy.stats.norm.sf(t) / scipy.stats.norm.sf(edge))
    assert conditional.pvalue > 1e-4


def test_expose_rows_without_read_noise_is_the_python_digitisation_of_its_poisson_draws():
    """One row of at most one chunk (256 pixels) draws exactly the Poisson stream of ``poisson``: the DN must be
    ``electrons_to_dn`` of those counts, the charge computed as photons x scale x QE x PRNU + dark."""
    params = SensorParams(read_noise_e=0.0)
    rng = np.random.default_rng(3)
    photons = rng.uniform(0.0, 0.02, (1, 256)).astype(np.float32)
    photons[0, :4] = [0.0, 1e-6, 0.5, 5.0]
    prnu = rng.normal(1.0, 0.01, (1, 256))
    photons_scale, dark_e = 1.0e6, 30.0
    out = np.empty((1, 256), dtype=np.uint16)
    native_sensor.expose_rows(photons, prnu, out, params, SEED, photons_scale=photons_scale, dark_e=dark_e)
    means = photons.astype(np.float64) * (photons_scale * params.quantum_efficiency) * prnu + dark_e
    counts = native_sensor.poisson(means.ravel(), SEED).reshape(means.shape)
    np.testing.assert_array_equal(out, electrons_to_dn(counts.astype(np.float64), params))
    assert out[0, 3] == 4095, "5e6 photons saturate"


def test_expose_rows_reads_strided_rows_and_writes_only_its_block():
    params = SensorParams()
    photons = np.full((8, 300), 5000.0)
    view = photons[::2]
    out = np.zeros((4, 400), dtype=np.uint16)
    native_sensor.expose_rows(view, None, out[:, :300], params, SEED)
    assert np.all(out[:, 300:] == 0)
    mean_dn = 5000.0 * params.quantum_efficiency / params.gain_e_per_dn + params.bias_dn
    assert out[:, :300].mean() == pytest.approx(mean_dn, abs=1.0)


@pytest.mark.parametrize("bad, message", [(-1.0, "non-negative"), (np.nan, "finite"), (np.inf, "finite"),
                                          (1e16, "exceeds")])
def test_bad_photons_are_refused_with_the_reason(bad, message):
    photons = np.full((3, 10), 100.0)
    photons[1, 7] = bad
    out = np.empty(photons.shape, dtype=np.uint16)
    with pytest.raises(ValueError, match=message):
        native_sensor.expose_rows(photons, None, out, SensorParams(), SEED)
    with pytest.raises(ValueError, match=message):
        native_sensor.poisson(photons.ravel(), SEED)
    if message != "exceeds":
        with pytest.raises(ValueError, match=message):
            expose(photons, 0.1, rng=0)


def test_bad_planes_and_seeds_are_refused():
    photons = np.full((2, 5), 1.0)
    out = np.empty((2, 5), dtype=np.uint16)
    with pytest.raises(ValueError, match="seed"):
        native_sensor.poisson([1.0], [1, 2, 3])
    with pytest.raises(ValueError, match="uint16"):
        native_sensor.expose_rows(photons, None, np.empty((2, 5), dtype=np.int32), SensorParams(), SEED)
    with pytest.raises(ValueError, match="float32 or float64"):
        native_sensor.expose_rows(photons.astype(np.float16), None, out, SensorParams(), SEED)
    with pytest.raises(ValueError, match="contiguous rows"):
        native_sensor.expose_rows(np.full((5, 2), 1.0).T, None, out, SensorParams(), SEED)
    with pytest.raises(ValueError, match="prnu has shape"):
        native_sensor.expose_rows(photons, np.ones((2, 4)), out, SensorParams(), SEED)
    with pytest.raises(ValueError, match="size"):
        native_sensor.standard_normal(-1, SEED)


def test_the_two_engines_draw_different_streams_of_the_same_model(monkeypatch):
    photons = np.full((64, 64), 3000.0)
    native = expose(photons, 0.3, rng=6)
    monkeypatch.setattr(native_sensor, "available", lambda: False)
    assert noise_engine() == "numpy"
    fallback = expose(photons, 0.3, rng=6)
    assert np.count_nonzero(native != fallback) > native.size // 2
    assert abs(native.astype(float).mean() - fallback.astype(float).mean()) < 1.0
