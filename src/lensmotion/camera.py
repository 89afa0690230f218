"""The camera on the host: one small interface (configure, trigger, acquire a frame with its timestamp).

Two implementations stand behind it: :class:`lensmotion.camera_aravis.AravisCamera`, a GenICam camera (GigE
Vision or USB3 Vision) through Aravis, and :class:`lensmotion.camera_sim.SimulatedCamera`, which exposes a scene
through the lens path the controller reports. :func:`open_camera` makes either from a ``--camera`` string.
"""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["CameraError", "CameraSettings", "Frame", "Camera", "PIXEL_FORMATS", "TRIGGER_MODES", "open_camera"]

#: Monochrome pixel formats (GenICam PFNC names) and their significant bits.
PIXEL_FORMATS = {"Mono8": 8, "Mono10": 10, "Mono12": 12, "Mono16": 16}
#: How an exposure starts: ``software`` (the host's :meth:`Camera.software_trigger`), ``line`` (an edge at the
#: camera's trigger input: the controller triggers the camera), ``free-run`` (the camera's own frame clock).
TRIGGER_MODES = ("software", "line", "free-run")


class CameraError(RuntimeError):
    """The camera could not be found, configured or read."""


@dataclass(frozen=True)
class CameraSettings:
    """What a camera is asked to do for one frame.

    Parameters
    ----------
    exposure_s : float
        Exposure time (s), positive.
    pixel_format : str, optional
        One of :data:`PIXEL_FORMATS` (default ``"Mono16"``; a camera without it says so).
    trigger : str, optional
        One of :data:`TRIGGER_MODES` (default ``"software"``).
    trigger_line : str, optional
        GenICam ``TriggerSource`` of ``trigger="line"`` (default ``"Line1"``).
    trigger_activation : str, optional
        GenICam ``TriggerActivation`` of ``trigger="line"``: ``"RisingEdge"`` (default) or ``"FallingEdge"``.
    """

    exposure_s: float
    pixel_format: str = "Mono16"
    trigger: str = "software"
    trigger_line: str = "Line1"
    trigger_activation: str = "RisingEdge"

    def __post_init__(self):
        if not (isinstance(self.exposure_s, (int, float)) and np.isfinite(self.exposure_s) and self.exposure_s > 0):
            raise ValueError(f"exposure_s must be a positive number of seconds, got {self.exposure_s!r}")
        if self.pixel_format not in PIXEL_FORMATS:
            raise ValueError(f"pixel_format must be one of {', '.join(PIXEL_FORMATS)} (monochrome), "
                             f"got {self.pixel_format!r}")
        if self.trigger not in TRIGGER_MODES:
            raise ValueError(f"trigger must be one of {', '.join(TRIGGER_MODES)}, got {self.trigger!r}")
        if self.trigger_activation not in ("RisingEdge", "FallingEdge"):
            raise ValueError(f"trigger_activation must be 'RisingEdge' or 'FallingEdge', got "
                             f"{self.trigger_activation!r}")

    @property
    def bits(self):
        """Significant bits per pixel of the pixel format."""
        return PIXEL_FORMATS[self.pixel_format]

    def to_dict(self):
        """The settings as a JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class Frame:
    """One acquired frame.

    Parameters
    ----------
    image : numpy.ndarray, shape (rows, cols)
        Pixel values as the camera delivered them: uint8 for ``Mono8``, uint16 otherwise (the low
        ``settings.bits`` bits significant), linear.
    timestamp_s : float
        The camera's timestamp of the frame (s, on the camera's clock).
    host_time_s : float
        ``time.monotonic()`` on the host when the frame arrived (s).
    settings : CameraSettings
        The settings the camera applied (its exposure rounded to what it can do).
    camera : dict
        Who took it: ``backend``, ``vendor``, ``model``, ``serial``, ``device_id`` and the sensor size, as known.
    """

    image: np.ndarray
    timestamp_s: float
    host_time_s: float
    settings: CameraSettings
    camera: dict = field(default_factory=dict)

    def metadata(self):
        """The frame's facts for an image sidecar (no pixels), JSON-ready."""
        return {"timestamp_s": float(self.timestamp_s), "host_time_s": float(self.host_time_s),
                "settings": self.settings.to_dict(), "camera": dict(self.camera),
                "shape": list(self.image.shape), "dtype": str(self.image.dtype)}


class Camera(abc.ABC):
    """A monochrome camera: configure it, start acquisition, trigger, take frames; a context manager.

    Every method raises :class:`CameraError` with the camera's own message when the camera refuses.
    """

    @abc.abstractmethod
    def info(self):
        """Who the camera is: a dict with ``backend``, ``vendor``, ``model``, ``serial``, ``device_id``,
        ``sensor_width_px``, ``sensor_height_px``, ``pixel_formats``."""

    @abc.abstractmethod
    def configure(self, settings):
        """Apply ``settings`` (a :class:`CameraSettings`) and return the settings the camera applied.

        Parameters
        ----------
        settings : CameraSettings

        Returns
        -------
        CameraSettings
            The exposure as the camera rounded it, the rest as asked.
        """

    @abc.abstractmethod
    def start(self):
        """Start acquisition: from now on the camera exposes on each trigger (or on its own clock)."""

    @abc.abstractmethod
    def software_trigger(self):
        """Start one exposure now (``trigger="software"``)."""

    @abc.abstractmethod
    def acquire(self, timeout_s):
        """Wait for the next frame.

        Parameters
        ----------
        timeout_s : float
            Longest wait (s).

        Returns
        -------
        Frame

        Raises
        ------
        CameraError
            No complete frame within ``timeout_s``.
        """

    @abc.abstractmethod
    def stop(self):
        """Stop acquisition."""

    def close(self):
        """Stop acquisition and release the camera."""
        self.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def open_camera(spec, **options):
    """Open the camera a ``--camera`` string names.

    Parameters
    ----------
    spec : str
        ``aravis`` (the first GenICam camera Aravis finds), ``aravis:NAME`` (by Aravis device id, e.g.
        ``Aravis-Fake-GV01``, serial or address), or ``sim`` / ``sim:SCENE`` (the simulated camera, exposing a
        built-in scene, default ``bar``).
    **options
        Passed to the implementation (:class:`~lensmotion.camera_sim.SimulatedCamera` takes ``rng``,
        ``sensor``, ``optics``, ``shape``).

    Returns
    -------
    Camera
    """
    backend, _, name = str(spec).partition(":")
    if backend == "aravis":
        if options:
            raise TypeError(f"the aravis camera takes no options, got {', '.join(sorted(options))}")
        from lensmotion.camera_aravis import AravisCamera

        return AravisCamera(name or None)
    if backend == "sim":
        from lensmotion.camera_sim import SimulatedCamera

        return SimulatedCamera(scene=name or "bar", **options)
    raise ValueError(f"unknown camera {spec!r}: use aravis, aravis:NAME, sim or sim:SCENE")
