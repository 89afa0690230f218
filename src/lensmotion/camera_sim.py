"""The simulated camera: a built-in scene exposed, through the lens path the controller reports, on the CCD model.

It stands behind the same :class:`lensmotion.camera.Camera` interface as a GenICam camera. A real camera's image
is blurred by the lens element's real motion; the simulated one is told that motion: before each frame is
acquired, :meth:`SimulatedCamera.expose` gets the lens path of its exposure (the positions the controller
measured while its trigger window was open, :func:`lens_path_from_telemetry`), and the frame is rendered by
:func:`lensmotion.capture.capture` with the sensor model's noise.
"""

from __future__ import annotations

import collections
import time

import numpy as np

from lensmotion import units
from lensmotion.camera import Camera, CameraError, CameraSettings, Frame

__all__ = ["SimulatedCamera", "lens_path_from_telemetry"]


def lens_path_from_telemetry(telemetry, exposure_s, *, source="measured"):
    """The lens path of an exposure from controller telemetry: the samples whose trigger flag was set.

    Parameters
    ----------
    telemetry : lensmotion.telemetry.Telemetry
        A run's telemetry at 1 kHz (decimation 1).
    exposure_s : float
        The camera's exposure (s); the first ``exposure_s`` of the trigger window are used.
    source : {'measured', 'reference'}, optional
        The controller's position measurement (default, what the element did) or its reference.

    Returns
    -------
    lensmotion.capture.LensPath
        Mid-tick sample times from the exposure start, positions in positions.

    Raises
    ------
    CameraError
        No trigger window in the telemetry, or samples of it lost on the line.
    """
    from lensmotion.capture import LensPath

    if source not in ("measured", "reference"):
        raise ValueError(f"source must be 'measured' or 'reference', got {source!r}")
    window = np.flatnonzero(telemetry.trigger)
    if window.size == 0:
        raise CameraError("the controller's telemetry has no trigger window: no exposure to render")
    ticks = telemetry.firmware_tick[window]
    wanted = units.seconds_to_ticks(exposure_s, strict=False)
    inside = ticks < ticks[0] + wanted
    ticks, window = ticks[inside], window[inside]
    if ticks.size != wanted or np.any(np.diff(ticks) != 1):
        raise CameraError(f"the telemetry of the exposure is incomplete ({ticks.size} of {wanted} samples; lost on "
                          "the line?): cannot render the frame")
    positions = (telemetry.measured if source == "measured" else telemetry.reference)[window].astype(np.float64)
    times_s = (np.arange(ticks.size) + 0.5) * units.TICK_S
    return LensPath(times_s, positions, units.ticks_to_seconds(wanted), "telemetry",
                    {"telemetry_source": source, "first_firmware_tick": int(ticks[0])})


class SimulatedCamera(Camera):
    """A monochrome camera simulated from a scene, a lens path and the CCD model.

    Parameters
    ----------
    scene : str or lensmotion.scenes.Scene, optional
        A built-in scene's name (default ``"bar"``) or a Scene.
    shape : tuple of int, optional
        Sensor size (rows, cols) of a built-in scene (default the scene's own).
    sensor : lensmotion.sensor.SensorParams, optional
        The CCD (default ``SensorParams()``: 12-bit).
    optics : lensmotion.units.Optics, optional
        Image shift per lens position (default ``Optics()``).
    rng : int or numpy.random.Generator, optional
        Sensor noise (default a fresh seed, recorded in each frame's ``camera`` facts).

    Notes
    -----
    ``Mono16`` frames hold the sensor's DN as they are (the low ``sensor.bits`` bits significant), ``Mono12``
    needs a 12-bit sensor, ``Mono8`` keeps the top 8 bits. ``trigger="line"`` and ``"software"`` both take the
    exposure that :meth:`expose` describes; ``free-run`` is not simulated.
    """

    def __init__(self, scene="bar", *, shape=None, sensor=None, optics=None, rng=None):
        from lensmotion.scenes import Scene, builtin_scene
        from lensmotion.seeding import recordable_seed, resolve_seed
        from lensmotion.sensor import SensorParams

        if isinstance(scene, str):
            try:
                scene = builtin_scene(scene, shape)
            except ValueError as error:
                raise CameraError(str(error)) from None
        elif not isinstance(scene, Scene):
            raise CameraError(f"scene must be a built-in scene's name or a Scene, got {type(scene).__name__}")
        self.scene = scene
        self.sensor = sensor or SensorParams()
        self.optics = optics or units.Optics()
        self._rng = np.random.default_rng(resolve_seed(rng))
        self._seed = recordable_seed(resolve_seed(rng)) if not isinstance(rng, np.random.Generator) else None
        self._settings = None
        self._started = False
        self._frames = collections.deque()
        self._triggered_at = None

    def info(self):
        """Who the camera is (``backend`` ``"simulated"``)."""
        rows, cols = self.scene.shape
        formats = ["Mono8", "Mono16"] + (["Mono12"] if self.sensor.bits == 12 else [])
        return {"backend": "simulated", "vendor": "lensmotion", "model": "SimulatedCamera", "serial": "",
                "device_id": f"sim:{self.scene.name}", "sensor_width_px": int(cols), "sensor_height_px": int(rows),
                "pixel_formats": formats, "sensor": self.sensor.to_dict(), "optics": self.optics.to_dict()}

    def configure(self, settings):
        """Apply ``settings`` (a :class:`~lensmotion.camera.CameraSettings`); returns them, exposure in whole ticks."""
        if not isinstance(settings, CameraSettings):
            raise CameraError(f"settings must be a CameraSettings, got {type(settings).__name__}")
        if settings.pixel_format not in self.info()["pixel_formats"]:
            raise CameraError(f"the simulated camera ({self.sensor.bits}-bit sensor) has no {settings.pixel_format}; "
                              f"it offers {', '.join(self.info()['pixel_formats'])}")
        if settings.trigger == "free-run":
            raise CameraError("the simulated camera exposes only when triggered (software or line), not free-run")
        ticks = units.seconds_to_ticks(settings.exposure_s, strict=False)
        if ticks < 1:
            raise CameraError(f"the simulated camera exposes whole ms; {settings.exposure_s:g} s is too short")
        from dataclasses import replace

        self._settings = replace(settings, exposure_s=units.ticks_to_seconds(ticks))
        return self._settings

    def start(self):
        """Start acquisition (configure first)."""
        if self._settings is None:
            raise CameraError("configure the camera before starting it")
        self._started = True

    def software_trigger(self):
        """Note the exposure's start (the frame itself is rendered by :meth:`expose`)."""
        if not self._started:
            raise CameraError("start the camera before triggering it")
        self._triggered_at = time.monotonic()

    def expose(self, lens_path):
        """Render the frame of one exposure through ``lens_path`` and queue it for :meth:`acquire`.

        Parameters
        ----------
        lens_path : lensmotion.capture.LensPath
            The lens element's path during the exposure (:func:`lens_path_from_telemetry`).
        """
        from lensmotion.capture import capture

        if not self._started:
            raise CameraError("start the camera before exposing it")
        result = capture(self.scene, lens_path, optics=self.optics, sensor=self.sensor, rng=self._rng)
        dn = result.dn
        fmt = self._settings.pixel_format
        if fmt == "Mono8":
            image = (dn >> max(0, self.sensor.bits - 8)).astype(np.uint8)
        else:
            image = dn.astype(np.uint16)
        stamp = self._triggered_at if self._triggered_at is not None else time.monotonic()
        self._triggered_at = None
        camera = {**self.info(), "seed": self._seed, "scene": result.metadata["scene"],
                  "lens_path": result.metadata["lens_path"]}
        self._frames.append(Frame(image=image, timestamp_s=stamp, host_time_s=time.monotonic(),
                                  settings=self._settings, camera=camera))

    def acquire(self, timeout_s):
        """The next rendered frame (:meth:`expose` renders them; there is nothing to wait for)."""
        if not self._frames:
            raise CameraError("no frame: the simulated camera renders one per expose(lens_path) call")
        return self._frames.popleft()

    def stop(self):
        """Stop acquisition."""
        self._started = False
