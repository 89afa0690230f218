"""Richardson-Lucy on a GPU through CuPy (optional): the 'valid' model by FFTs on the device, array code shared with numpy.

The iteration is :func:`lensmotion.restoration.richardson_lucy_reference`'s (``x <- x * H^T(y / H x) / H^T 1`` on
the scene grown by the PSF support, started at the image mean), written once against an array module: CuPy for
``device='cuda'``, numpy for ``device='cpu'``. The numpy run is how the tests check the code on machines without a
GPU; on a machine with one, ``tests/test_gpu.py`` also runs it on the device and compares. CuPy is not a
dependency: install ``cupy-cuda12x`` (or the build for your CUDA) to use the GPU.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

__all__ = ["DEVICES", "array_module", "device_error", "richardson_lucy_on_device"]

#: Devices :func:`richardson_lucy_on_device` runs on.
DEVICES = ("cpu", "cuda")
#: Guard against division by a vanishing blurred estimate (as :mod:`lensmotion.restoration`).
_DIVISION_EPS = 1e-12


def array_module(device):
    """numpy, or cupy with a CUDA device present; raise ``RuntimeError`` saying why not."""
    if device not in DEVICES:
        raise ValueError(f"unknown device {device!r}; choose one of {', '.join(DEVICES)}")
    if device == "cpu":
        return np
    try:
        import cupy
    except ImportError as error:
        raise RuntimeError(f"device='cuda' needs CuPy (pip install cupy-cuda12x): {error}") from error
    try:
        count = cupy.cuda.runtime.getDeviceCount()
    except Exception as error:  # CuPy raises its CUDARuntimeError when no driver is present
        raise RuntimeError(f"device='cuda': no usable CUDA device ({error})") from error
    if count < 1:
        raise RuntimeError("device='cuda': CuPy finds no CUDA device")
    return cupy


def device_error(device):
    """Why ``device`` cannot run (a message), or None when it can.

    Parameters
    ----------
    device : {'cpu', 'cuda'}
    """
    try:
        array_module(device)
    except (RuntimeError, ValueError) as error:
        return str(error)
    return None


def richardson_lucy_on_device(image, psf, num_iter=30, *, device="cuda", dtype=np.float32, progress=None,
                              accelerate=False):
    """Richardson-Lucy for the ``'valid'`` model with FFTs on ``device``; the result comes back as numpy.

    Parameters
    ----------
    image : (M, N) array_like
        Blurred, non-negative image.
    psf : (K, L) or (L,) array_like
        PSF centred as in :func:`lensmotion.restoration.richardson_lucy` (origin tap ``(K - 1) // 2``,
        ``(L - 1) // 2``); normalised to unit sum here.
    num_iter : int, optional
        Iterations (default 30).
    device : {'cuda', 'cpu'}, optional
        Where to compute: CuPy on the current CUDA device (default), or numpy.
    dtype : numpy dtype, optional
        Working precision, float32 (default) or float64.
    progress : callable, optional
        Called as ``progress(iteration, num_iter)`` after every iteration.
    accelerate : bool, optional
        Biggs-Andrews extrapolation as in :func:`lensmotion.restoration.richardson_lucy` (each estimate moved along
        the last step by ``alpha = <g_k, g_{k-1}> / <g_{k-1}, g_{k-1}>`` clipped to [0, 1], the sums in float64);
        two more scene-sized buffers.

    Returns
    -------
    (M, N) ndarray of ``dtype``
        The estimate on the image's pixels.

    Raises
    ------
    ValueError
        Bad shapes or values, an unknown device or dtype.
    RuntimeError
        ``device='cuda'`` without CuPy or without a CUDA device (the message says which).
    """
    xp = array_module(device)
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    host_image = np.asarray(image, dtype=dtype)
    kernel = np.atleast_2d(np.asarray(psf, dtype=np.float64))
    if host_image.ndim != 2 or host_image.size == 0:
        raise ValueError(f"image must be a non-empty 2D array, got shape {host_image.shape}")
    if kernel.ndim != 2 or kernel.size == 0 or np.any(kernel < 0) or not kernel.sum() > 0:
        raise ValueError("psf must be a non-empty 1D or 2D array of non-negative values with a positive sum")
    if not np.all(np.isfinite(host_image)) or np.any(host_image < 0):
        raise ValueError("image must be finite and non-negative")
    if int(num_iter) != num_iter or num_iter < 1:
        raise ValueError(f"num_iter must be a positive integer, got {num_iter!r}")
    rows, cols = host_image.shape
    k_rows, k_cols = kernel.shape
    if k_rows > rows or k_cols > cols:
        raise ValueError(f"psf shape {kernel.shape} is larger than the image {host_image.shape}")
    scene_shape = (rows + k_rows - 1, cols + k_cols - 1)
    # A circular FFT grid at least as large as the scene: the valid outputs and the full adjoint never wrap onto
    # anything but zeros.
    grid = tuple(scipy.fft.next_fast_len(n, real=True) for n in scene_shape)

    def spectrum(array):
        return xp.fft.rfftn(array, s=grid, axes=(0, 1))

    def inverse(values):
        return xp.fft.irfftn(values, s=grid, axes=(0, 1)).astype(dtype, copy=False)

    transfer = spectrum(xp.asarray((kernel / kernel.sum()).astype(dtype)))
    adjoint_transfer = xp.conj(transfer)
    data = xp.asarray(host_image)
    observed = (slice(k_rows - 1, k_rows - 1 + rows), slice(k_cols - 1, k_cols - 1 + cols))
    scene = (slice(0, scene_shape[0]), slice(0, scene_shape[1]))

    padded = xp.zeros(grid, dtype=dtype)  # zero outside the observed window, which each adjoint overwrites

    def adjoint(on_image):
        padded[observed] = on_image
        return inverse(spectrum(padded) * adjoint_transfer)[scene]

    sensitivity = adjoint(xp.ones((rows, cols), dtype=dtype))
    seen = sensitivity > 1e-6
    inverse_sensitivity = xp.where(seen, 1 / xp.where(seen, sensitivity, 1), 0).astype(dtype)
    estimate = xp.where(seen, data.mean(), 0).astype(dtype)
    previous = xp.empty_like(estimate) if accelerate else None  # set from the estimate before it is read
    gradient = xp.zeros_like(estimate) if accelerate else None
    alpha = 0.0
    for iteration in range(int(num_iter)):
        if accelerate and alpha > 0:
            moved = xp.maximum(estimate + dtype.type(alpha) * (estimate - previous), 0).astype(dtype, copy=False)
            previous[...] = estimate
            estimate = moved
        elif accelerate:
            previous[...] = estimate
        blurred = inverse(spectrum(estimate) * transfer)[observed]
        ratio = data / xp.maximum(blurred, dtype.type(_DIVISION_EPS))
        correction = adjoint(ratio) * inverse_sensitivity
        if accelerate:
            step = estimate * (correction - 1)
            along = float(xp.sum(step * gradient, dtype=xp.float64))
            before = float(xp.sum(gradient * gradient, dtype=xp.float64))
            gradient = step
            alpha = min(max(along / before, 0.0), 1.0) if before > 0 else 0.0
        estimate *= correction
        xp.maximum(estimate, 0, out=estimate)
        if progress is not None:
            progress(iteration + 1, int(num_iter))
    top = k_rows - 1 - (k_rows - 1) // 2
    left = k_cols - 1 - (k_cols - 1) // 2
    result = estimate[top:top + rows, left:left + cols]
    return np.ascontiguousarray(result.get() if xp is not np else result)
