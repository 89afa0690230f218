"""A GenICam camera (GigE Vision or USB3 Vision) through Aravis, behind the :class:`lensmotion.camera.Camera` interface.

Aravis (https://github.com/AravisProject/aravis) is reached through PyGObject (``gi.repository.Aravis``); both are
imported when an :class:`AravisCamera` is made, so the rest of the package never needs them. Missing, the error
names the packages to install (``scripts/install-camera.sh`` installs the Debian ones).

What is set on the camera, by GenICam feature (SFNC names, through Aravis's ``ArvCamera`` calls):

- ``PixelFormat``: one of the monochrome PFNC formats of :data:`lensmotion.camera.PIXEL_FORMATS`. ``Mono8``
  arrives as uint8, ``Mono10``/``Mono12``/``Mono16`` as uint16 (little-endian on the wire, as PFNC defines them).
- ``ExposureTime`` (or the older ``ExposureTimeAbs``), in microseconds on the camera, in seconds here.
- ``TriggerSelector=FrameStart``, ``TriggerMode``, ``TriggerSource`` (``Software`` or a line such as ``Line1``),
  ``TriggerActivation``; ``AcquisitionMode=Continuous``.

The image region (``Width``, ``Height``, offsets, binning) is left as the camera has it.

Two quirks, both of Aravis's GigE Vision simulator ``arv-fake-gv-camera-0.8`` (which the tests use) and handled
here only where they apply:

- A camera at a loopback address is opened by that address. Opened by its id, Aravis uses the interface the
  discovery answer came back on, and the simulator also answers the broadcast sent on another interface (eth0);
  its frames then go to that interface's address over loopback, where Aravis's packet-socket receiver (used when
  running as root) never sees them.
- The simulator sends ``Mono16`` big-endian (Aravis 0.8.26: the pixel at (row, col) is ``col + row + frame id``
  in network byte order), so its 16-bit frames are byte-swapped back; so are those of a camera whose
  ``PixelBigEndian`` feature is on.
"""

from __future__ import annotations

import contextlib
import ipaddress
import time
from dataclasses import replace

import numpy as np

from lensmotion import units
from lensmotion.camera import PIXEL_FORMATS, Camera, CameraError, CameraSettings, Frame

__all__ = ["AravisCamera", "list_devices", "INSTALL_HINT"]

#: What to install when PyGObject or Aravis's typelib is missing (Debian package names).
INSTALL_HINT = ("install Aravis and PyGObject: as root, apt-get install aravis-tools gir1.2-aravis-0.8 "
                "libgirepository1.0-dev libcairo2-dev pkg-config (scripts/install-camera.sh does it), then "
                "pip install 'pygobject<3.51' in this Python environment (3.51 and later need girepository-2.0, "
                "which Debian bookworm lacks)")
#: Buffers queued on the stream: frames the camera may deliver before :meth:`AravisCamera.acquire` takes them.
N_BUFFERS = 4
#: PFNC codes of the pixel formats (the ``ARV_PIXEL_FORMAT_MONO_*`` values), to check what a buffer holds.
_PFNC_CODES = {"Mono8": 0x01080001, "Mono10": 0x01100003, "Mono12": 0x01100005, "Mono16": 0x01100007}
#: (vendor, model) of cameras known to send 16-bit pixels big-endian whatever their features say.
_BIG_ENDIAN_16BIT_CAMERAS = frozenset({("Aravis", "Fake")})
# Aravis gives exposures in microseconds and buffer timestamps in nanoseconds: converted by lensmotion.units.

_aravis_modules = None


def _load_aravis():
    """``(Aravis, GLib)`` from PyGObject, imported once.

    Raises
    ------
    CameraError
        PyGObject or the Aravis 0.8 typelib is missing (the message says what to install).
    """
    global _aravis_modules
    if _aravis_modules is None:
        try:
            import gi
        except ImportError as error:
            raise CameraError(f"the aravis camera needs PyGObject (module gi: {error}); {INSTALL_HINT}") from None
        try:
            gi.require_version("Aravis", "0.8")
            from gi.repository import Aravis, GLib
        except (ImportError, ValueError) as error:
            raise CameraError(f"the aravis camera needs the Aravis 0.8 GObject typelib "
                              f"(gir1.2-aravis-0.8: {error}); {INSTALL_HINT}") from None
        _aravis_modules = (Aravis, GLib)
    return _aravis_modules


def _is_ip_address(text):
    """Whether ``text`` is an IP address."""
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def _is_loopback(address):
    """Whether ``address`` (a string from Aravis) is an IP loopback address."""
    return _is_ip_address(address) and ipaddress.ip_address(address).is_loopback


def list_devices():
    """The cameras Aravis finds now (about 1 s: Aravis waits for GigE Vision discovery answers).

    Returns
    -------
    list of dict
        Per camera: ``device_id`` (what :class:`AravisCamera` takes), ``vendor``, ``model``, ``serial``,
        ``address``, ``physical_id`` (MAC address for GigE Vision), ``protocol``.

    Raises
    ------
    CameraError
        PyGObject or Aravis is missing.
    """
    Aravis, _ = _load_aravis()
    Aravis.update_device_list()
    return [{"device_id": Aravis.get_device_id(i), "vendor": Aravis.get_device_vendor(i),
             "model": Aravis.get_device_model(i), "serial": Aravis.get_device_serial_nbr(i),
             "address": Aravis.get_device_address(i), "physical_id": Aravis.get_device_physical_id(i),
             "protocol": Aravis.get_device_protocol(i)} for i in range(Aravis.get_n_devices())]


def _describe_devices(devices):
    """The cameras of :func:`list_devices` as one line of text."""
    if not devices:
        return "Aravis sees no camera (GigE Vision cameras must be on a local network; USB3 Vision ones need " \
               "access to the USB device)"
    return "Aravis sees: " + "; ".join(f"{d['device_id']} ({d['protocol']}, address {d['address']}, serial "
                                       f"{d['serial']})" for d in devices)


class AravisCamera(Camera):
    """A GenICam camera through Aravis.

    Parameters
    ----------
    name : str or None
        The camera: ``None`` for the first one Aravis finds, otherwise its Aravis device id (e.g.
        ``Aravis-Fake-GV01``), serial number, IP address or MAC address.

    Raises
    ------
    CameraError
        PyGObject/Aravis missing (the message says what to install), or no such camera (the message lists the
        cameras Aravis does see).

    Notes
    -----
    Call :meth:`configure` before :meth:`start`. Opening takes about a second (GigE Vision discovery).
    """

    def __init__(self, name=None):
        self._Aravis, self._GLib = _load_aravis()
        self._camera = None
        self._stream = None
        self._settings = None
        self._pfnc_code = None
        self._big_endian = False
        self._all_pixel_formats = []
        devices = list_devices()
        device = self._find(devices, name)
        if device is None and name is None:
            raise CameraError(f"no GenICam camera found: {_describe_devices(devices)}")
        if device is None and not _is_ip_address(name):
            raise CameraError(f"no camera {name!r} (by device id, serial, address or MAC address); "
                              f"{_describe_devices(devices)}")
        if device is None:
            target = name  # a GigE Vision camera that broadcast discovery does not reach may answer at its address
        elif device["protocol"] == "GigEVision" and _is_loopback(device["address"]):
            target = device["address"]  # see the module's notes
        else:
            target = device["device_id"]
        try:
            self._camera = self._Aravis.Camera.new(target)
        except self._GLib.Error as error:
            raise CameraError(f"cannot open camera {name or target!r}: {error.message}; "
                              f"{_describe_devices(devices)}") from None
        try:
            self._read_identity(device, name)
        except BaseException:
            self.close()
            raise

    def _read_identity(self, device, name):
        """Fill ``self._info`` from the open camera and its entry ``device`` of the device list (or None)."""
        camera = self._camera
        device = device or {}
        with self._call("reading its identity"):
            width_px, height_px = camera.get_sensor_size()
            self._all_pixel_formats = list(camera.dup_available_pixel_formats_as_strings() or [])
            protocol = device.get("protocol") or ("GigEVision" if camera.is_gv_device() else
                                                  "USB3Vision" if camera.is_uv_device() else None)
            self._info = {
                "backend": "aravis",
                "vendor": camera.get_vendor_name(),
                "model": camera.get_model_name(),
                "serial": camera.get_device_serial_number() or device.get("serial"),
                "device_id": device.get("device_id", name),
                "sensor_width_px": int(width_px),
                "sensor_height_px": int(height_px),
                "pixel_formats": [f for f in PIXEL_FORMATS if f in self._all_pixel_formats],
                "address": device.get("address", name),
                "protocol": protocol,
            }

    @staticmethod
    def _find(devices, name):
        """The device of ``devices`` that ``name`` names (the first for ``None``), or None."""
        if name is None:
            return devices[0] if devices else None
        for key in ("device_id", "serial", "address", "physical_id"):
            for device in devices:
                if device[key] and str(device[key]).lower() == str(name).lower():
                    return device
        return None

    @property
    def _label(self):
        return f"camera {self._info['device_id']}" if getattr(self, "_info", None) else "camera"

    @contextlib.contextmanager
    def _call(self, what):
        """Turn Aravis's GLib errors inside the block into :class:`CameraError` with the camera's message."""
        try:
            yield
        except self._GLib.Error as error:
            raise CameraError(f"{self._label}: {what}: {error.message}") from None

    def _open_camera(self):
        if self._camera is None:
            raise CameraError(f"{self._label} is closed")
        return self._camera

    def _enumeration(self, feature):
        """The values the camera offers for enumeration ``feature`` (empty when it lacks the feature)."""
        camera = self._open_camera()
        if not camera.is_feature_available(feature):
            return []
        with self._call(f"reading the values of {feature}"):
            return list(camera.dup_available_enumerations_as_strings(feature) or [])

    def info(self):
        """Who the camera is.

        Returns
        -------
        dict
            ``backend`` (``"aravis"``), ``vendor``, ``model``, ``serial``, ``device_id`` (Aravis's id, what
            ``open_camera("aravis:ID")`` takes), ``sensor_width_px``, ``sensor_height_px``, ``pixel_formats``
            (those of :data:`~lensmotion.camera.PIXEL_FORMATS` the camera offers), and ``address`` and
            ``protocol`` (``GigEVision`` or ``USB3Vision``).
        """
        return dict(self._info)

    def feature(self, name):
        """The current value of GenICam feature ``name`` as the camera reports it (a string).

        Parameters
        ----------
        name : str
            A GenICam feature, e.g. ``"Width"``, ``"TriggerSource"``.

        Returns
        -------
        str

        Raises
        ------
        CameraError
            The camera has no such feature (or it is not available now), or refuses to read it.
        """
        camera = self._open_camera()
        node = camera.get_device().get_feature(name)
        if node is None or not camera.is_feature_available(name):
            raise CameraError(f"{self._label} has no feature {name}")
        with self._call(f"reading {name}"):
            return node.get_value_as_string()

    def configure(self, settings):
        """Apply pixel format, exposure and trigger.

        Acquisition, if running, is stopped for the change and started again. On an error the camera is left
        stopped and unconfigured (:meth:`start` needs a successful :meth:`configure`).

        Parameters
        ----------
        settings : CameraSettings

        Returns
        -------
        CameraSettings
            ``settings`` with ``exposure_s`` as the camera reports it back (its rounding).

        Raises
        ------
        CameraError
            The camera lacks the pixel format (the message lists those it has), the exposure is outside its
            limits (given in seconds), it lacks the trigger source or activation (the message lists those it
            has), or it refuses a value (its message).
        """
        if not isinstance(settings, CameraSettings):
            raise TypeError(f"settings must be a CameraSettings, got {type(settings).__name__}")
        camera = self._open_camera()
        was_running = self._stream is not None
        self.stop()
        self._settings = None  # until this succeeds: start() needs a configuration the camera took
        Aravis = self._Aravis

        if settings.pixel_format not in self._all_pixel_formats:
            usable = [f for f in PIXEL_FORMATS if f in self._all_pixel_formats]
            raise CameraError(f"{self._label} has no pixel format {settings.pixel_format}; it offers "
                              f"{', '.join(self._all_pixel_formats) or 'none'} (monochrome ones this backend "
                              f"takes: {', '.join(usable) or 'none'})")
        with self._call(f"setting PixelFormat to {settings.pixel_format}"):
            camera.set_pixel_format_from_string(settings.pixel_format)
            code = camera.get_pixel_format()
        if code != _PFNC_CODES[settings.pixel_format]:
            raise CameraError(f"{self._label}: its {settings.pixel_format} is pixel format {code:#010x}, not the "
                              f"PFNC {settings.pixel_format} ({_PFNC_CODES[settings.pixel_format]:#010x})")

        big_endian = (self._info["vendor"], self._info["model"]) in _BIG_ENDIAN_16BIT_CAMERAS
        if not big_endian and camera.is_feature_available("PixelBigEndian"):
            with self._call("reading PixelBigEndian"):
                big_endian = bool(camera.get_boolean("PixelBigEndian"))

        with self._call("reading the exposure time limits"):
            low_us, high_us = camera.get_exposure_time_bounds()
        exposure_us = units.seconds_to_microseconds(settings.exposure_s)
        if not low_us <= exposure_us <= high_us:
            raise CameraError(f"{self._label}: exposure {settings.exposure_s:g} s is outside its limits "
                              f"{units.microseconds_to_seconds(low_us):g} .. {units.microseconds_to_seconds(high_us):g} s")
        with self._call(f"setting the exposure time to {exposure_us:g} us"):
            camera.set_exposure_time(exposure_us)
            applied_s = units.microseconds_to_seconds(camera.get_exposure_time())

        with self._call("setting AcquisitionMode to Continuous"):
            camera.set_acquisition_mode(Aravis.AcquisitionMode.CONTINUOUS)
        if settings.trigger == "free-run":
            with self._call("turning the triggers off (TriggerMode Off)"):
                camera.clear_triggers()
        else:
            source = "Software" if settings.trigger == "software" else settings.trigger_line
            sources = self._enumeration("TriggerSource")
            if source not in sources:
                raise CameraError(f"{self._label} has no trigger source {source} (trigger={settings.trigger!r}); "
                                  f"its TriggerSource values: {', '.join(sources) or 'none'}")
            with self._call(f"setting the FrameStart trigger to {source}"):
                camera.set_trigger(source)
            if settings.trigger == "line":
                activations = self._enumeration("TriggerActivation")
                if settings.trigger_activation not in activations:
                    raise CameraError(f"{self._label} has no TriggerActivation {settings.trigger_activation} "
                                      f"for {source}; it offers {', '.join(activations) or 'none'}")
                with self._call(f"setting TriggerActivation to {settings.trigger_activation}"):
                    if camera.is_feature_available("TriggerSelector"):
                        camera.set_string("TriggerSelector", "FrameStart")
                    camera.set_string("TriggerActivation", settings.trigger_activation)

        self._settings = replace(settings, exposure_s=applied_s)
        self._pfnc_code = code
        self._big_endian = big_endian
        if was_running:
            self.start()
        return self._settings

    def start(self):
        """Create the stream, queue :data:`N_BUFFERS` frame buffers and start acquisition (no-op if started).

        Raises
        ------
        CameraError
            :meth:`configure` was not called, or the camera refuses.
        """
        camera = self._open_camera()
        if self._stream is not None:
            return
        if self._settings is None:
            raise CameraError(f"{self._label}: configure(settings) before start()")
        with self._call("creating the stream"):
            stream = camera.create_stream(None, None)
        if stream is None:
            raise CameraError(f"{self._label}: Aravis could not create a stream")
        if camera.is_gv_device():
            # Kernel receive buffer sized to a frame: the default drops packets of a frame sent at wire speed.
            stream.set_property("socket-buffer", self._Aravis.GvStreamSocketBuffer.AUTO)
        with self._call("queueing frame buffers"):
            payload = camera.get_payload()
            for _ in range(N_BUFFERS):
                stream.push_buffer(self._Aravis.Buffer.new_allocate(payload))
        with self._call("starting acquisition"):
            camera.start_acquisition()
        self._stream = stream

    def software_trigger(self):
        """Start one exposure now (``trigger="software"``).

        Raises
        ------
        CameraError
            Acquisition is not started, the camera is not configured for software triggers, or it refuses.
        """
        camera = self._open_camera()
        if self._stream is None:
            raise CameraError(f"{self._label}: start() before software_trigger()")
        if self._settings.trigger != "software":
            raise CameraError(f"{self._label} is configured for trigger={self._settings.trigger!r}; "
                              f"software_trigger() needs trigger='software'")
        with self._call("sending the software trigger"):
            camera.software_trigger()

    def acquire(self, timeout_s):
        """Wait for the next frame.

        Parameters
        ----------
        timeout_s : float
            Longest wait (s).

        Returns
        -------
        Frame
            ``image`` (rows, cols), uint8 for ``Mono8``, uint16 otherwise; ``timestamp_s`` the buffer's
            timestamp (s; the camera's clock as Aravis reports it, 0 if the camera gives none);
            ``host_time_s`` ``time.monotonic()`` when the buffer arrived.

        Raises
        ------
        CameraError
            Acquisition is not started, no frame within ``timeout_s``, an incomplete frame (its Aravis status,
            e.g. ``missing-packets``), or a buffer whose pixel format or size is not what was configured.
        """
        self._open_camera()
        if self._stream is None:
            raise CameraError(f"{self._label}: start() before acquire()")
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s!r}")
        buffer = self._stream.timeout_pop_buffer(max(1, int(round(units.seconds_to_microseconds(timeout_s)))))
        host_time_s = time.monotonic()
        if buffer is None:
            hint = {"software": "was software_trigger() called?", "line": f"no edge on {self._settings.trigger_line}?",
                    "free-run": "is the frame rate that low?"}[self._settings.trigger]
            raise CameraError(f"{self._label}: no frame within {timeout_s:g} s (trigger={self._settings.trigger!r}; "
                              f"{hint})")
        try:
            return Frame(image=self._image(buffer), timestamp_s=units.nanoseconds_to_seconds(buffer.get_timestamp()),
                         host_time_s=host_time_s, settings=self._settings,
                         camera={key: self._info[key] for key in ("backend", "vendor", "model", "serial", "device_id",
                                                                  "sensor_width_px", "sensor_height_px")})
        finally:
            self._stream.push_buffer(buffer)

    def _image(self, buffer):
        """The pixels of a popped ``buffer`` as a new (rows, cols) array, after checking status, format, size."""
        status = buffer.get_status()
        if status != self._Aravis.BufferStatus.SUCCESS:
            raise CameraError(f"{self._label}: frame {buffer.get_frame_id()} incomplete: buffer status "
                              f"{status.value_nick} ({status.value_name})")
        pixel_format = buffer.get_image_pixel_format()
        if pixel_format != self._pfnc_code:
            raise CameraError(f"{self._label}: frame in pixel format {pixel_format:#010x}, configured "
                              f"{self._settings.pixel_format} ({self._pfnc_code:#010x})")
        rows, cols = buffer.get_image_height(), buffer.get_image_width()
        bytes_per_px = 1 if self._settings.bits == 8 else 2
        data = buffer.get_image_data()
        if rows <= 0 or cols <= 0 or len(data) != rows * cols * bytes_per_px:
            raise CameraError(f"{self._label}: frame of {len(data)} bytes ({buffer.get_payload_type().value_nick}"
                              f" payload) is not {rows} x {cols} px x {bytes_per_px} bytes of "
                              f"{self._settings.pixel_format}")
        wire = "u1" if bytes_per_px == 1 else (">u2" if self._big_endian else "<u2")
        return np.frombuffer(data, dtype=wire).reshape(rows, cols).astype(np.uint8 if bytes_per_px == 1 else np.uint16)

    def stop(self):
        """Stop acquisition and release the stream and its buffers (no-op if stopped)."""
        stream, self._stream = self._stream, None
        if stream is None or self._camera is None:
            return
        with self._call("stopping acquisition"):
            self._camera.stop_acquisition()

    def close(self):
        """Stop acquisition and release the camera (no-op if closed).

        A GigE Vision camera's control is given up at once (``leave_control``), so another program, or another
        :class:`AravisCamera`, can configure it while this object still exists.
        """
        try:
            self.stop()
        finally:
            camera, self._camera = self._camera, None
            if camera is not None and camera.is_gv_device():
                with self._call("giving up control"):
                    camera.get_device().leave_control()
