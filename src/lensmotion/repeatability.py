"""Closed-form repeatability of the lens's PSD readings against the displacement d, and its noise-model fit.

Measured on the lens model with ``hil.repeatability(source="sensor")`` (docs/lens-model.md): the readings about
the mean over runs have RMSE(d)^2 = floor + gain (sigma_n^2 + (v_rms(d) sigma_j)^2), where v_rms = 4 d / (T sqrt 3)
is the parabola's RMS speed, sigma_n the PSD's white noise (LSB) and sigma_j the ADC's timing jitter (s): the
jitter turns into a reading error proportional to the speed, and the closed loop feeds reading errors back into the
path with the same gain as white noise. RMSEs are stated as the paper's 10 captures read them (a plain RMS about
their mean, sqrt(9/10) of the process's standard deviation).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FLOOR_POSITIONS2", "LOOP_GAIN", "TEN_CAPTURE_FACTOR", "rms_speed_positions_per_s", "fit_noise_model",
           "predicted_rmse_positions"]

#: The floor (positions^2: quantisation, the friction draw, the loop's limit cycle) and the closed loop's gain on
#: reading errors, both measured on the lens model itself (N_s = 16, 300 ms), not fitted to the paper.
FLOOR_POSITIONS2 = 0.265
LOOP_GAIN = 1.97
#: The plain RMS of 10 captures about their mean reads sqrt(9/10) of the process's standard deviation.
TEN_CAPTURE_FACTOR = math.sqrt(9.0 / 10.0)


def rms_speed_positions_per_s(displacement_positions, exposure_s):
    """RMS speed of the ideal parabola of displacement d over exposure T: 4 d / (T sqrt 3) (positions/s).

    Parameters
    ----------
    displacement_positions : float
    exposure_s : float
        Exposure T (s).

    Returns
    -------
    float
    """
    return 4.0 * displacement_positions / (exposure_s * math.sqrt(3.0))


def fit_noise_model(rmse_by_d, exposure_s):
    """Sensor noise and timing jitter that make the closed form pass through the given RMSEs.

    Parameters
    ----------
    rmse_by_d : dict
        ``{d: RMSE}`` of the paper (positions, plain RMS of 10 captures about their mean), two or more d values;
        with more than two the fit is least squares in RMSE^2 against d^2.
    exposure_s : float
        Exposure T (s).

    Returns
    -------
    (float, float)
        ``(noise_sigma_lsb, timing_jitter_sigma_s)``.

    Raises
    ------
    ValueError
        With fewer than two d values, or where the RMSEs imply a negative variance (below the model's floor, or
        falling with d).
    """
    if len(rmse_by_d) < 2:
        raise ValueError(f"the noise model needs RMSEs at two or more d values, got {len(rmse_by_d)}")
    d = np.asarray(sorted(rmse_by_d), dtype=float)
    target = (np.asarray([rmse_by_d[key] for key in sorted(rmse_by_d)], dtype=float) / TEN_CAPTURE_FACTOR) ** 2
    slope, intercept = np.polyfit(d ** 2, target, 1)
    noise_variance = (intercept - FLOOR_POSITIONS2) / LOOP_GAIN
    jitter_variance = slope / (LOOP_GAIN * rms_speed_positions_per_s(1.0, exposure_s) ** 2)
    if noise_variance < 0 or jitter_variance < 0:
        raise ValueError(f"RMSEs {rmse_by_d} imply a negative noise ({noise_variance:.3g} LSB^2) or jitter "
                         f"({jitter_variance:.3g} s^2) variance for this lens model")
    return math.sqrt(noise_variance), math.sqrt(jitter_variance)


def predicted_rmse_positions(displacement_positions, noise_sigma_lsb, timing_jitter_sigma_s, exposure_s):
    """The closed form's RMSE (positions, as 10 captures read it) at d for the given noise model.

    Parameters
    ----------
    displacement_positions : float
    noise_sigma_lsb : float
    timing_jitter_sigma_s : float
    exposure_s : float
        Exposure T (s).

    Returns
    -------
    float
    """
    speed = rms_speed_positions_per_s(displacement_positions, exposure_s)
    variance = FLOOR_POSITIONS2 + LOOP_GAIN * (noise_sigma_lsb ** 2 + (speed * timing_jitter_sigma_s) ** 2)
    return math.sqrt(variance) * TEN_CAPTURE_FACTOR
