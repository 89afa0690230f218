"""Tests of the CCD noise model against its closed-form flat-field mean and variance (theory 3.11 item 9), with the
native noise kernel and with the numpy fallback."""

import numpy as np
import pytest

from lensmotion import native_sensor
from lensmotion.sensor import (SensorParams, electrons_to_dn, expose, flat_field_dn_mean, flat_field_dn_variance,
                               noise_engine, prnu_pattern)

EXPOSURE_S = 0.3


@pytest.fixture(autouse=True, params=["native", "numpy"])
def engine(request, monkeypatch):
    """Every test once with the C kernel drawing the noise and once with numpy (the fallback without it)."""
    if request.param == "native":
        if not native_sensor.available():
            pytest.skip(f"native sensor kernel not built: {native_sensor.load_error()}")
    else:
        monkeypatch.setattr(native_sensor, "available", lambda: False)
    assert noise_engine() == request.param
    return request.param


@pytest.mark.parametrize("mean_signal_e", [500.0, 9000.0, 20000.0])
def test_flat_field_mean_and_variance_match_closed_form(mean_signal_e):
    params = SensorParams()
    photons = np.full((400, 500), mean_signal_e / params.quantum_efficiency)
    frame = expose(photons, EXPOSURE_S, params, rng=1).astype(float)
    expected_mean = flat_field_dn_mean(mean_signal_e, EXPOSURE_S, params)
    expected_variance = flat_field_dn_variance(mean_signal_e, EXPOSURE_S, params)
    assert frame.mean() == pytest.approx(expected_mean, rel=2e-3)
    assert frame.var() == pytest.approx(expected_variance, rel=0.05)


def test_quantisation_term_is_needed_at_low_noise():
    """At 1 DN of read noise the 1/12 DN^2 of rounding is 8% of the variance: the formula must include it."""
    params = SensorParams(read_noise_e=7.3, dark_current_e_per_s=0.0, prnu_sigma=0.0)
    frame = expose(np.zeros((500, 500)), EXPOSURE_S, params, rng=2).astype(float)
    with_quantisation = flat_field_dn_variance(0.0, EXPOSURE_S, params)
    without = flat_field_dn_variance(0.0, EXPOSURE_S, params, include_quantisation=False)
    assert with_quantisation == pytest.approx(1.0 + 1.0 / 12.0)
    assert frame.var() == pytest.approx(with_quantisation, rel=0.02)
    assert frame.var() / without - 1 > 0.05


def test_prnu_is_a_fixed_pattern_independent_of_the_capture_seed():
    params = SensorParams(read_noise_e=0.0, dark_current_e_per_s=0.0, prnu_sigma=0.05)
    photons = np.full((200, 200), 20000.0 / params.quantum_efficiency)
    stack = np.stack([expose(photons, EXPOSURE_S, params, rng=seed).astype(float) for seed in range(8)])
    pattern = prnu_pattern(photons.shape, params)
    temporal_mean = stack.mean(axis=0)
    correlation = np.corrcoef(temporal_mean.ravel(), pattern.ravel())[0, 1]
    assert correlation > 0.95
    assert pattern.std() == pytest.approx(0.05, rel=0.02)
    other = prnu_pattern(photons.shape, SensorParams(prnu_seed=1, prnu_sigma=0.05))
    assert abs(np.corrcoef(other.ravel(), pattern.ravel())[0, 1]) < 0.02


def test_full_well_and_adc_range_clip():
    default = expose(np.full((50, 50), 1e7), EXPOSURE_S, rng=3)
    assert np.all(default == 4095), "with the defaults 30000 e- / 7.3 + 100 = 4210 DN: the ADC clips first"
    params = SensorParams(gain_e_per_dn=10.0)
    saturated = expose(np.full((50, 50), 1e7), EXPOSURE_S, params, rng=3)
    assert np.all(saturated == round(params.full_well_e / params.gain_e_per_dn + params.bias_dn))
    assert electrons_to_dn(np.array([-1e6, 1e9]), SensorParams(full_well_e=1e9)).tolist() == [0, 4095]
    assert saturated.dtype == np.uint16


def test_same_seed_same_frame_and_bad_input():
    photons = np.full((20, 30), 1000.0)
    np.testing.assert_array_equal(expose(photons, 0.1, rng=5), expose(photons, 0.1, rng=5))
    with pytest.raises(ValueError, match="non-negative"):
        expose(-photons, 0.1)
    with pytest.raises(ValueError, match="exposure_s"):
        expose(photons, 0.0)
    with pytest.raises(ValueError, match="gain_e_per_dn"):
        SensorParams(gain_e_per_dn=0)
    with pytest.raises(ValueError, match="quantum_efficiency"):
        SensorParams(quantum_efficiency=1.5)


def test_frame_does_not_depend_on_thread_count():
    photons = np.full((1100, 40), 2000.0)
    np.testing.assert_array_equal(expose(photons, 0.1, rng=9, workers=1), expose(photons, 0.1, rng=9, workers=2))


def test_photons_per_unit_scales_the_input_like_a_scaled_copy():
    """An irradiance image and its photon scale give the frame statistics of the scaled photon image."""
    params = SensorParams()
    irradiance = np.full((300, 400), 0.25, dtype=np.float32)
    scaled = expose(irradiance, EXPOSURE_S, params, rng=4, photons_per_unit=40000.0).astype(float)
    mean_signal_e = 0.25 * 40000.0 * params.quantum_efficiency
    assert scaled.mean() == pytest.approx(flat_field_dn_mean(mean_signal_e, EXPOSURE_S, params), rel=2e-3)
    assert scaled.var() == pytest.approx(flat_field_dn_variance(mean_signal_e, EXPOSURE_S, params), rel=0.05)
    # ... and it is the frame of the scaled copy itself, draw for draw (0.25 * 40000 is exact)
    copy = expose(irradiance * np.float32(40000.0), EXPOSURE_S, params, rng=4)
    np.testing.assert_array_equal(scaled, copy)
    for bad in (0.0, -1.0, float("nan"), "2"):
        with pytest.raises(ValueError, match="photons_per_unit"):
            expose(irradiance, EXPOSURE_S, params, photons_per_unit=bad)

