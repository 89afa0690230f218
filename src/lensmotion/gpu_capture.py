"""Capture simulation on a GPU through CuPy (optional): blur, compositing, optics and CCD noise on the device.

The model is :func:`lensmotion.capture.capture`'s, written once against an array module: CuPy for
``device='cuda'``, numpy for ``device='cpu'`` (which is how the tests check this code on machines without a GPU).
Each layer is blurred over the whole frame by 2D real FFTs (no bounding boxes: the device has the throughput), the
background with mirrored edges and the layers with zeros outside the frame; then the over operator, the clip at
0, the optics along x and along y (mirrored edges), and the sensor: Poisson shot noise of signal and dark charge,
Gaussian read noise, full well, gain, bias and the ADC. The noise comes from the array module's ``RandomState``
(CuPy's or numpy's), so a seed gives other frames than the CPU path's generators, with the same statistics.
CuPy is not a dependency: install ``cupy-cuda12x`` (or the build for your CUDA) to use it.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

from lensmotion.capture import _window_bounds
from lensmotion.filters import filter_shifted, source_index
from lensmotion.gpu import array_module
from lensmotion.sensor import electrons_to_dn

__all__ = ["render_on_device", "expose_on_device"]


def _blur(xp, frame, psf, mode, dtype):
    """``out[p] = sum_j k[j] frame[p + origin - j]`` over the whole frame, outside it mirrored or zero (2D FFTs).

    Parameters
    ----------
    xp : module
        numpy or cupy.
    frame : array, shape (rows, cols), on the device
    psf : PathPSF
        Kernel and its integer origin ``origin_rc``.
    mode : {'reflect', 'constant'}
    dtype : numpy dtype

    Returns
    -------
    array, shape (rows, cols), ``dtype``, on the device
    """
    kernel = np.asarray(psf.kernel, dtype=np.float64)
    rows, cols = frame.shape
    k_rows, k_cols = kernel.shape
    window_rows, window_cols = _window_bounds(psf, (0, rows), (0, cols))
    row_index = source_index(*window_rows, rows, mode)
    col_index = source_index(*window_cols, cols, mode)
    window = frame[xp.asarray(np.maximum(row_index, 0))][:, xp.asarray(np.maximum(col_index, 0))]
    if np.any(row_index < 0) or np.any(col_index < 0):  # 'constant': positions outside the frame are zero
        window *= xp.asarray((row_index >= 0)[:, np.newaxis] & (col_index >= 0)[np.newaxis, :], dtype=dtype)
    grid = tuple(scipy.fft.next_fast_len(n, real=True) for n in window.shape)
    spectrum = xp.fft.rfftn(window, s=grid, axes=(0, 1))
    spectrum *= xp.fft.rfftn(xp.asarray(kernel.astype(dtype)), s=grid, axes=(0, 1))
    full = xp.fft.irfftn(spectrum, s=grid, axes=(0, 1))
    return full[k_rows - 1:k_rows - 1 + rows, k_cols - 1:k_cols - 1 + cols].astype(dtype, copy=False)


def _filter_axis(xp, image, taps, axis):
    """``image`` filtered along ``axis`` with symmetric odd ``taps`` (mirrored edges, scipy.ndimage 'reflect'): the
    CPU capture's sums of shifted slices (:func:`lensmotion.filters.filter_shifted`, whose numpy calls dispatch to
    CuPy for device arrays) over the image extended by mirrored indices."""
    half = taps.size // 2
    index = source_index(-half, image.shape[axis] + half, image.shape[axis], "reflect")
    out = xp.empty_like(image)
    filter_shifted(xp.take(image, xp.asarray(index), axis=axis), taps, out, axis)
    return out


def render_on_device(scene, kernels, optics_taps, *, device="cuda"):
    """The irradiance of a capture: layers blurred by their kernels and composited, then the optics (float32).

    Parameters
    ----------
    scene : Scene
        Background and moving layers.
    kernels : dict of str to PathPSF
        The kernel of ``'background'`` and of every layer by name (as :func:`lensmotion.capture.capture` makes
        them).
    optics_taps : ndarray, shape (2 r + 1,)
        Symmetric taps of the optics and pixel aperture per axis (:func:`lensmotion.capture.optics_kernel`).
    device : {'cuda', 'cpu'}, optional
        CuPy on the current CUDA device (default), or numpy.

    Returns
    -------
    array, shape ``scene.shape``, float32, on the device (``cupy.asnumpy`` or ``numpy.asarray`` brings it back)

    Raises
    ------
    RuntimeError
        ``device='cuda'`` without CuPy or without a CUDA device (the message says which).
    """
    xp = array_module(device)
    dtype = np.float32
    image = _blur(xp, xp.asarray(scene.background, dtype=dtype), kernels["background"], "reflect", dtype)
    for layer in scene.layers:
        alpha = xp.asarray(layer.alpha, dtype=dtype)
        colour = _blur(xp, alpha * xp.asarray(layer.image, dtype=dtype), kernels[layer.name], "constant", dtype)
        coverage = xp.clip(_blur(xp, alpha, kernels[layer.name], "constant", dtype), 0, 1)
        image *= 1 - coverage
        image += xp.maximum(colour, 0)
    xp.maximum(image, 0, out=image)
    taps = np.asarray(optics_taps, dtype=np.float64)
    if taps.size > 1:
        image = _filter_axis(xp, _filter_axis(xp, image, taps, axis=1), taps, axis=0)
    return image


def expose_on_device(image, exposure_s, sensor, photons_per_unit, prnu, seed, *, device="cuda"):
    """The CCD model of :func:`lensmotion.sensor.expose` on the device: a DN frame from an irradiance image.

    Parameters
    ----------
    image : array, shape (rows, cols)
        Irradiance (relative to full scale), on the device or the host.
    exposure_s : float
        Exposure time (s), for the dark charge.
    sensor : SensorParams
    photons_per_unit : float
        Photons per pixel per unit of ``image`` over the exposure.
    prnu : ndarray, shape (rows, cols)
        The sensor's relative gain ``1 + PRNU`` (:func:`lensmotion.sensor.prnu_pattern`).
    seed : int
        Seed of the array module's ``RandomState`` (below 2**32).
    device : {'cuda', 'cpu'}, optional

    Returns
    -------
    ndarray of uint16, shape (rows, cols), on the host
    """
    xp = array_module(device)
    random = xp.random.RandomState(int(seed) % 2**32)
    mean_e = xp.asarray(image, dtype=np.float64) * (photons_per_unit * sensor.quantum_efficiency)
    mean_e *= xp.asarray(prnu, dtype=np.float64)
    mean_e += sensor.dark_current_e_per_s * exposure_s
    electrons = random.poisson(mean_e).astype(np.float64)
    if sensor.read_noise_e > 0:
        electrons += random.normal(0.0, sensor.read_noise_e, size=electrons.shape)
    dn = electrons_to_dn(electrons, sensor, xp=xp)
    return dn.get() if hasattr(dn, "get") else dn
